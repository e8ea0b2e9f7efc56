"""In real time `up` lowers the CPU priority of the processes off the loop's path (the agents,
Process.off_path): on a loaded two-core host the world -> coordinator -> world path goes first."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from distrecon.launch.up import OFF_PATH_NICE, Child, child_specs
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]


def _specs(clock: str):
    world = load_world(ROOT / "worlds" / "patrol5.toml")
    return {c.name: c for c in child_specs(world, "patrol5.toml", "run", lambda name: [], Path("/tmp/x"), clock, {})}


def test_in_real_time_the_agents_run_niced_and_the_loop_and_the_recorder_do_not():
    specs = _specs("realtime")
    assert {name: c.nice for name, c in specs.items()} == {
        "recorder": 0, "coordinator": 0, "channel": 0, "agents/r1.r5": OFF_PATH_NICE, "world": 0}
    assert all(c.nice == 0 for c in _specs("lockstep").values())  # lockstep: order, not priority


def test_a_child_starts_with_its_niceness(tmp_path):
    child = Child("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"], tmp_path / "sleeper.log", nice=5)
    child.start(dict(os.environ))
    try:
        assert os.getpriority(os.PRIO_PROCESS, child.proc.pid) == os.getpriority(os.PRIO_PROCESS, 0) + 5
    finally:
        child.proc.kill()
        child.proc.wait(10)
