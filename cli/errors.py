"""The one error type the CLI turns into a one-line message (never a traceback)."""


class CLIError(Exception):
    """Bad user input at the command-line boundary; the message names the argument."""
