"""The one error type whose message the studio shows in the page (never a traceback), and the guard that turns
Gradio's own preprocessing failures into such a message."""

from typing import Any


class StudioInputError(ValueError):
    """Bad input from the page (empty canvas, unreadable upload, bad setting); the message is for the user."""


def answer_refused_requests(demo: Any) -> None:
    """Make `demo` (a `gr.Blocks`) answer a request that Gradio itself refuses before our handlers run (a payload
    a component's preprocessing rejects, too few values, a path that was never uploaded: nothing the page sends)
    with one `gr.Error` naming what failed, instead of Gradio's traceback on the studio's terminal."""
    import gradio as gr

    process_api = demo.process_api

    async def quiet_process_api(*args: Any, **kwargs: Any) -> Any:
        try:
            return await process_api(*args, **kwargs)
        except gr.Error as err:
            err.print_exception = False  # its message is the page's; the terminal needs no traceback
            raise
        except Exception as err:
            reason = " ".join(str(err).split())[:200] or type(err).__name__
            raise gr.Error(
                f"request: expected values the page sends, got one that fails ({type(err).__name__}: {reason})",
                print_exception=False,
            ) from None

    demo.process_api = quiet_process_api
