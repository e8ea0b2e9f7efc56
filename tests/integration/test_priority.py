"""In real time `up` lowers the CPU priority of the processes off the loop's path (the agents,
Process.off_path): on a loaded two-core host the world -> coordinator -> world path goes first."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from distrecon.launch.plan import AGENT_GULP, GULP_CAP, OFF_PATH_NICE, RECORDER_GULP, ProcessSpec, plan
from distrecon.launch.up import Child
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]


def _specs(clock: str):
    world = load_world(ROOT / "worlds" / "patrol5.toml")
    return {c.name: c for c in plan(world, "patrol5.toml", "run", lambda name: [], Path("/tmp/x"), clock, {})}


def test_in_real_time_the_agents_run_niced_and_the_loop_and_the_recorder_do_not():
    specs = _specs("realtime")
    assert {name: c.nice for name, c in specs.items()} == {
        "recorder": 0, "coordinator": 0, "channel": 0, "agents/r1.r5": OFF_PATH_NICE, "world": 0}
    assert all(c.nice == 0 for c in _specs("lockstep").values())  # lockstep: order, not priority


def test_a_child_starts_with_its_niceness(tmp_path):
    child = Child(ProcessSpec("sleeper", (sys.executable, "-c", "import time; time.sleep(60)"), tmp_path / "s.log", nice=5))
    child.start(dict(os.environ))
    try:
        assert os.getpriority(os.PRIO_PROCESS, child.proc.pid) == os.getpriority(os.PRIO_PROCESS, 0) + 5
    finally:
        child.proc.kill()
        child.proc.wait(10)


def _gulps(world, clock: str, deployed: bool = False) -> dict[str, float]:
    """--gulp of each process `up` starts (0: none)."""
    out = {}
    for c in plan(world, "w.toml", "run", lambda name: [], Path("/tmp/x"), clock, {}, deployed=deployed):
        out[c.name] = float(c.argv[c.argv.index("--gulp") + 1]) if "--gulp" in c.argv else 0.0
    return out


def test_the_processes_off_the_loops_path_gather_their_bursts():
    world = load_world(ROOT / "worlds" / "patrol5.toml")
    dt = world.control.dt
    assert _gulps(world, "realtime") == {"recorder": RECORDER_GULP * dt, "coordinator": 0.0, "channel": 0.0,
                                         "agents/r1.r5": AGENT_GULP * dt, "world": 0.0}
    # in lockstep the agents are links of the tick's chain: only the recorder waits
    assert _gulps(world, "lockstep") == {"recorder": RECORDER_GULP * dt, "coordinator": 0.0, "channel": 0.0,
                                         "agents/r1.r5": 0.0, "world": 0.0}
    # a tick that waits for the nominals, or a local layer acting on the agents' commands: on the path
    path = ROOT / "worlds" / "patrol5.toml"
    for changed in ({"runtime.nominal_grace": 0.01}, {"local.enabled": True}):
        assert _gulps(load_world(path, overrides=changed), "realtime")["agents/r1.r5"] == 0.0
    deployed = _gulps(world, "realtime", deployed=True)  # robots of their own
    assert deployed["agent/r1"] == 0.0 and deployed["recorder"] == RECORDER_GULP * dt
    slow = load_world(path, overrides={"control.rate": 5.0})  # a burst lasts milliseconds at any rate
    assert _gulps(slow, "realtime")["recorder"] == GULP_CAP


def test_a_gulp_out_of_range_is_refused(capsys):
    from distrecon.cli import main

    for bad in ("nan", "-0.01", "2", "inf", "soon"):
        with pytest.raises(SystemExit) as exc:
            main(["recorder", str(ROOT / "worlds" / "patrol5.toml"), "--out", "/tmp/x", "--gulp", bad])
        assert exc.value.code == 2
        assert "--gulp" in capsys.readouterr().err
