"""The one error type whose message the studio shows in the page (never a traceback)."""


class StudioInputError(ValueError):
    """Bad input from the page (empty canvas, unreadable upload, bad setting); the message is for the user."""
