"""Errors that mean "the input is wrong", as opposed to a failure inside vcskill.

The command line prints these as one line with exit code 2; anything else keeps its traceback.
"""


class UsageError(ValueError):
    """Bad input from the user: a command-line option, a config field, a run folder."""
