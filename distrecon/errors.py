"""The two kinds of failure the command line reports in one line instead of a traceback."""


class UsageError(Exception):
    """Bad input from the user (a flag, a file, a combination): one line, exit code 2."""


class EnvironmentFailure(Exception):
    """Good input that the environment could not serve (no router answering, a port taken):
    one line, exit code 1."""
