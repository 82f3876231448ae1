"""Errors meant for the user: the CLI prints them as one line instead of a traceback."""


class UserError(Exception):
    """Bad input from the user (a file, a flag, a value). The message names what and where."""
