"""The two kinds of failure the command line reports in one line instead of a traceback."""


class UsageError(Exception):
    """Bad input from the user (a flag, a file, a combination): one line, exit code 2."""


class RunFailure(Exception):
    """Good input that could not be carried out (no router answering, a port taken, a run that
    crashed): one line, exit code 1."""
