"""The base of every error that a user's input can cause (a file, a flag, a config value).

The CLI prints these as one line and exits with status 2; anything else is a bug and keeps its
traceback. This module imports nothing heavy, so the CLI can catch it without loading torch.
"""

__all__ = ["UserError"]


class UserError(Exception):
    """Raised for bad user input: the message names the file or field and what is wrong."""
