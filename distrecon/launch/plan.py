"""`up`'s process plan, decided without starting anything: which processes, their command lines,
logs, liveliness names, CPU priority and burst gathering (`plan(...) -> [ProcessSpec]`).

Rules of this module: no I/O (nothing is started, read or written; paths are only joined), no
clock; the same arguments give the same plan. `launch.up` starts what it says and supervises it
(restarts decided by `launch.supervision.restart_decision`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from distrecon.protocol import processes
from distrecon.protocol.processes import user_of
from distrecon.world.model import World
from distrecon.world.overrides import to_args

# niceness added in real time to the processes off the loop's path (the agents): with two cores
# a tick's burst of work otherwise shares the cores evenly, and the world -> coordinator ->
# world path waits behind the nominals of the tick that a plan no longer needs
OFF_PATH_NICE = 10
# fractions of dt the processes off the loop's path wait after the first message of a quiet inbox
# before they handle what has arrived (Node.next_burst): the tick's burst (states, plan, commands:
# ~5-15 ms at 20 Hz here) runs first, and they wake once per burst instead of once per message.
# The recorder in both clocks (it records; nothing waits for it); the agents in real time when a
# tick plans from their newest nominal (nominal_grace 0) and no local layer takes their commands
RECORDER_GULP = 0.6
AGENT_GULP = 0.3
GULP_CAP = 0.05  # s: a burst lasts milliseconds whatever the control rate


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the plan: its command line (argv), its log file, whether a restart is
    allowed (restartable) and passes --resume (resumes), the liveliness names it declares
    (announces; none for the router) and the niceness added once it is started."""

    name: str
    argv: tuple[str, ...]
    log_path: Path
    restartable: bool = False
    resumes: bool = False
    announces: tuple[str, ...] = ()
    nice: int = 0


def gulp_of(p: processes.Process, world: World, clock: str, deployed: bool) -> float:
    """Seconds process p gathers a burst of messages for (`--gulp`, Node.next_burst): the recorder
    always, an agent process only in real time on `up`'s shared host, when a tick plans from the
    newest nominal (runtime.nominal_grace 0: the agents are off the loop's path) and no local
    layer acts on its commands (they are the robot's own safety path); else 0."""
    dt = world.control.dt
    if p.name == processes.RECORDER:
        return min(GULP_CAP, RECORDER_GULP * dt)
    if (p.verb == "agent" and clock == "realtime" and not deployed and not world.local.enabled
            and world.runtime.nominal_grace == 0):
        return min(GULP_CAP, AGENT_GULP * dt)
    return 0.0


def plan(world: World, world_path: str, run: str, session: Callable[[str], list[str]], out: Path,
         clock: str, overrides: dict, without: frozenset[str] = frozenset(), faults: str | None = None,
         deployed: bool = False, router: list[str] | None = None, shards: int = 1) -> list[ProcessSpec]:
    """The processes of a run (`processes.run_processes`), in the order `up` starts them, as
    commands: session(name) gives each its Zenoh session flags; the faults file (an absolute
    path) and `overrides` (dotted keys, as --set arguments) go to each, so that every process
    loads the same world; logs in out/logs. deployed: the processes of a deployment's configs
    (`distrecon deploy`: one agent per robot unless the world says). router: the flags of a
    Zenoh router to start first (`distrecon router ...`, no liveliness), or None. shards: the
    coordinator's M (checked by the caller: launch.run.check_sharded), each shard a process of
    its own, coordinator/<i> logging to coordinator-<i>.log."""
    base = [sys.executable, "-m", "distrecon"]
    specs = []
    if router is not None:
        specs.append(ProcessSpec(processes.ROUTER, tuple(base + ["router", *router]), out / "logs" / "router.log"))
    out_args = {processes.RECORDER: ("--out", str(out))}
    for p in processes.run_processes(world, without, deployed, shards):
        after = [a for name in p.announce_after for a in ("--announce-after", name)]
        argv = (base + [p.verb, world_path, *p.args, *out_args.get(p.name, ()), "--clock", clock, *after,
                        "--run", run] + session(p.name) + (["--faults", faults] if faults else []) + to_args(overrides))
        gulp = gulp_of(p, world, clock, deployed)
        if gulp:
            argv += ["--gulp", f"{gulp:g}"]
        specs.append(ProcessSpec(p.name, tuple(argv), out / "logs" / f"{user_of(p.name)}.log",
                                 restartable=p.restartable, resumes=p.resumes, announces=p.liveliness,
                                 nice=OFF_PATH_NICE if p.off_path and clock == "realtime" else 0))
    return specs
