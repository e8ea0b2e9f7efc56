"""Children that cannot outlive their supervisor, and what `up` decides when one exits.

`exit_verdict` and `restart_decision` are the supervision loop's decisions as pure functions
(time passed in, nothing started or read): whether a child's exit fails the run, and whether a
failed child is restarted, when, and as which restart (runtime.restart, max_restarts,
restart_delay). `launch.up` acts on what they answer.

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
from dataclasses import dataclass
from typing import TYPE_CHECKING

from distrecon.errors import EXIT_FAIL

if TYPE_CHECKING:
    from distrecon.world.model import Runtime

log = logging.getLogger(__name__)

ENV = "DISTRECON_SUPERVISOR"
PR_SET_PDEATHSIG = 1
EARLY_EXIT_GRACE = 2.0  # s a clean exit may precede our copy of run/end


def exit_verdict(returncode: int, ended: bool, first_seen: float, now: float) -> str:
    """What a required child's exit means: "expected" (exit 0 once the run ended), "wait" (exit 0
    seen first at `first_seen` less than EARLY_EXIT_GRACE s before `now`, monotonic s: the run's
    end may reach `up` a moment after the exit it caused), else "failed"."""
    if returncode == 0:
        if ended:
            return "expected"
        if now - first_seen < EARLY_EXIT_GRACE:
            return "wait"
    return "failed"


@dataclass(frozen=True)
class Restart:
    """Start the child again at `at` (monotonic s; `now` when runtime.restart_delay is 0), as its
    `count`-th restart."""

    at: float
    count: int


@dataclass(frozen=True)
class GiveUp:
    """The child stays dead and the run fails; `reason` says why no restart."""

    reason: str


def restart_decision(runtime: "Runtime", restartable: bool, restarts: int, ended: bool,
                     now: float) -> Restart | GiveUp:
    """Whether a child that failed is restarted: only under runtime.restart = "on-failure", a
    restartable process (protocol.processes.Process.restartable), fewer than
    runtime.max_restarts restarts so far (`restarts`) and a run that has not ended; then after
    runtime.restart_delay s from `now` (monotonic s)."""
    if runtime.restart != "on-failure":
        return GiveUp(f"runtime.restart is {runtime.restart!r}")
    if not restartable:
        return GiveUp("not a restartable process")
    if restarts >= runtime.max_restarts:
        return GiveUp(f"restarted {restarts} times already (runtime.max_restarts)")
    if ended:
        return GiveUp("the run has ended")
    return Restart(at=now + runtime.restart_delay, count=restarts + 1)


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
        sys.exit(EXIT_FAIL)
