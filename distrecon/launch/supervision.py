"""Children that cannot outlive their supervisor.

`up` starts every process of a run with DISTRECON_SUPERVISOR=<its pid>. A process so started
asks the kernel (Linux prctl PR_SET_PDEATHSIG) to send it SIGTERM the moment `up` dies, however
it dies (SIGKILL included), and exits at once if `up` is already gone; SIGTERM stops a node's
loop like Ctrl-C does, so within about a second no process of the run is left driving robots.
Elsewhere than Linux the call does nothing (documented: stop a run's processes by the PIDs in
processes.json).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys

log = logging.getLogger(__name__)

ENV = "DISTRECON_SUPERVISOR"
PR_SET_PDEATHSIG = 1


def supervised_env(env: dict) -> dict:
    """The environment of a child of this process: its pid as the supervisor."""
    return dict(env, **{ENV: str(os.getpid())})


def follow_supervisor() -> None:
    """Called first thing in a process `up` started: die with the supervisor."""
    parent = os.environ.get(ENV)
    if not parent or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            log.warning("prctl(PR_SET_PDEATHSIG) failed (errno %d): this process may outlive up", ctypes.get_errno())
    except (OSError, AttributeError) as exc:
        log.warning("no prctl (%s): this process may outlive up", exc)
        return
    if str(os.getppid()) != parent:  # up died before we asked
        log.error("the supervisor (pid %s) is gone; exiting", parent)
        sys.exit(1)
