"""The failures the command line reports in one line instead of a traceback, under one base.

    DistreconError          anything distrecon refuses or cannot do, with a one-line message
      UsageError            bad input from the user (a flag, a file, a combination): exit code 2
        WorldError          (world.reader) a world, faults or override value: exit code 2
      RunFailure            good input that could not be carried out (no router answering, a
                            port taken, a run that crashed): exit code 1
"""


class DistreconError(Exception):
    """Base of every error distrecon raises on purpose; `str()` is the message shown."""


class UsageError(DistreconError):
    """Bad input from the user (a flag, a file, a combination): one line, exit code 2."""


class RunFailure(DistreconError):
    """Good input that could not be carried out (no router answering, a port taken, a run that
    crashed): one line, exit code 1."""
