"""Every error distrecon raises on purpose, under one base, and the command line's exit code of each.

    DistreconError          anything distrecon refuses or cannot do, with a one-line message: exit 1
      UsageError            bad input from the user (a flag, a file, a combination): exit 2
        WorldError          (world.reader) a world, faults or override value
        SessionConfigError  (transport.zenoh_bus) a Zenoh config, endpoint or mode
        PolicyError         (world.policy) a policy name
        AnimationError      (analysis.animate) an animation's format, rate or trace
        Ros2Unavailable     (bridges.ros2.codec) the `ros2` extra missing
      RunFailure            good input that could not be carried out (no router answering, a
                            port taken, a run that crashed): exit 1
        SessionOpenError    (transport.zenoh_bus) a Zenoh session that would not open
      QPError               (control.qp) a QP refused before the solver (it carries the problem)
      TraceError            (protocol.trace) a file or directory that is no readable trace
      TraceWriteError       (protocol.trace) a trace write the system refused (also an OSError)
      Rejected              (protocol.schemas) a message refused on the wire, counted by its reason

Each keeps its older second base (ValueError, RuntimeError, OSError), so `except ValueError`
still catches a WorldError. A class's `exit_code` is what the command line exits with when the
error ends a verb (`exit_code(exc)`, used by `distrecon.cli.main`): this table is the one place
they are written. A run that ended but broke a promise (unsafe, a window missed, behind real
time) is an outcome, not an error: exit 3 (EXIT_BROKEN_PROMISE, which analysis.metrics.outcome
answers).
"""

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_BROKEN_PROMISE = 3  # a run that finished but was not safe, missed a window, ended early or fell behind real time


class DistreconError(Exception):
    """Base of every error distrecon raises on purpose; `str()` is the message shown."""

    exit_code = EXIT_FAIL


class UsageError(DistreconError):
    """Bad input from the user (a flag, a file, a combination): one line, exit code 2."""

    exit_code = EXIT_USAGE


class RunFailure(DistreconError):
    """Good input that could not be carried out (no router answering, a port taken, a run that
    crashed): one line, exit code 1."""

    exit_code = EXIT_FAIL


def exit_code(exc: BaseException) -> int:
    """The command line's exit code for `exc`, which ended a verb: its class's `exit_code` for a
    DistreconError, 130 for an interrupt (Ctrl-C), 1 for anything else (a file the system
    refused, an OSError)."""
    if isinstance(exc, DistreconError):
        return exc.exit_code
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    return EXIT_FAIL
