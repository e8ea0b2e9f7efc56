"""The resume point the recorder serves (recorder/last) comes from states the run accepted:
garbage that crossed the wire on a robot's state key (a seq far ahead, undecodable bytes) is
recorded, never offered to a restarted world. It once was, and the world refused to resume
("cannot resume: the recorder has states of 4 of 5 robots") until `up` gave up."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from distrecon.cores.coordinator import CoordinatorCore
from distrecon.nodes.base import Clock, Node
from distrecon.nodes.recorder import RecorderNode
from distrecon.nodes.world import RESUME_SPREAD
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

WORLD = Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml"


def _state(rid: str, k: int, t: float) -> bytes:
    return schemas.encode(schemas.robot_state(rid, k, t, [0.5, 0.5, 0.0], [0, 0, 0]))


def _resume_point(hub: MemoryHub, world) -> dict[str, int]:
    """{robot: seq} as a restarting process is offered them."""
    states, _ = Node(world, MemoryBus(hub), "world").resume_point(timeout=1.0)
    return {rid: m["header"]["seq"] for rid, m in states.items()}


def test_a_realtime_resume_point_holds_no_state_the_run_would_refuse(tmp_path):
    world = load_world(WORLD)
    hub = MemoryHub()
    recorder = RecorderNode(world, MemoryBus(hub), tmp_path, WORLD.read_text(), Clock("realtime"))
    try:
        epoch = time.time() - 10.0  # the world's clock: the run is at tick 200
        recorder.record(keys.run_start(), schemas.encode(schemas.run_start(1, epoch, world.ticks, world.control.dt)))
        for k in (195, 196):
            for rid in world.ids:
                recorder.record(keys.state(rid), _state(rid, k, k * world.control.dt))
        recorder.record(keys.state("r1"), _state("r1", 999_999, 9.9))  # inside the decoder's bound
        recorder.record(keys.state("r2"), b"\x93garbage")
        recorder.record(keys.state("r3"), _state("r3", 190, 9.5))  # late, older than the one kept
        seqs = _resume_point(hub, world)
        assert seqs == {rid: 196 for rid in world.ids}
        assert max(seqs.values()) - min(seqs.values()) <= RESUME_SPREAD  # the world resumes from it
        assert recorder.counters["resume_refused.state"] == 1
    finally:
        recorder.writer.close()


def test_a_lockstep_resume_point_is_judged_by_the_coordinators_newest_status(tmp_path):
    world = load_world(WORLD)
    hub = MemoryHub()
    recorder = RecorderNode(world, MemoryBus(hub), tmp_path, WORLD.read_text(), Clock("lockstep"))
    core = CoordinatorCore(world)
    try:
        for k in range(3):
            for rid in world.ids:
                recorder.record(keys.state(rid), _state(rid, k, k * world.control.dt))
            status = core.step(k, k * world.control.dt, np.zeros(world.n), np.zeros(world.n, bool))[-1]
            recorder.record(status[0], schemas.encode(status[1]))
        recorder.record(keys.state("r4"), _state("r4", 500, 25.0))  # tick 500 while the run is at 3
        assert _resume_point(hub, world) == {rid: 2 for rid in world.ids}
        assert recorder.counters["resume_refused.state"] == 1
    finally:
        recorder.writer.close()
