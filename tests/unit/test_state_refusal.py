"""One rule takes or refuses a robot's state (cores.ticks.refusal): the coordinator, the
recorder's resume point and the trace's reader (analysis.series, whose states the metrics use)
all ask it. Known answers of the rule, then each of its users driven through its real handler
with a state far ahead and one stamped far behind (issue 36: one state stamped 500 s ahead,
refused by the coordinator, made metrics.json report a 502 s run and exit 3)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest

from distrecon.cores.ticks import newest_possible, refusal
from distrecon.nodes.base import Clock, Node
from distrecon.nodes.coordinator import CoordinatorNode
from distrecon.nodes.recorder import RecorderNode
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
WORLD = ROOT / "worlds" / "patrol5.toml"
DT, LEAD = 0.05, 0.5  # s: a 20 Hz tick, runtime.state_timeout


@pytest.mark.parametrize("seq, stamp, kw, expected", [
    (200, 10.0, dict(run_time=10.0), None),
    (210, 10.5, dict(run_time=10.0), None),  # lead s ahead: a clock offset, taken
    (211, 10.0, dict(run_time=10.0), "seq_ahead"),
    (201, 510.0, dict(run_time=10.0), "stamp_ahead"),
    (201, 10.0, dict(run_time=10.0, last_seq=202, last_stamp=9.9), "old_state"),
    (201, -490.0, dict(run_time=10.0, last_seq=200, last_stamp=10.0), "stamp_behind"),
    (200, 10.0, dict(run_time=10.0, last_seq=200, last_stamp=10.0), None),  # a repeat is not older
    # a world resumed on a new epoch stamps its resume tick again at k dt, just before its
    # predecessor's measured stamp of it (seen: 2.0001 s after 2.0003 s): within a tick, taken
    (40, 2.0001, dict(run_time=2.0, last_seq=40, last_stamp=2.0003), None),
    (41, 2.0 - DT, dict(run_time=2.0, last_seq=40, last_stamp=2.0003), "stamp_behind"),
    (201, 510.0, dict(), None),  # no clock: a stamp cannot be judged ahead
    (999_999, 10.0, dict(others=[200, 200, -1, 199]), "seq_ahead"),
    (999_999, 10.0, dict(others=[-1, -1]), None),  # nothing to judge by
    (1, 0.01, dict(run_time=0.0, last_seq=-1, last_stamp=0.0), None),  # the first state: nothing behind
])
def test_the_rule_refuses_what_is_ahead_or_behind(seq, stamp, kw, expected):
    assert refusal(seq, stamp, DT, LEAD, **kw) == expected


def test_a_tick_the_rule_takes_is_one_newest_possible_allows():
    bound = newest_possible(DT, LEAD, run_time=10.0)
    assert refusal(bound, 10.0, DT, LEAD, run_time=10.0) is None
    assert refusal(bound + 1, 10.0, DT, LEAD, run_time=10.0) == "seq_ahead"


def _state(rid: str, k: int, t: float) -> tuple[str, bytes]:
    return keys.state(rid), schemas.encode(schemas.robot_state(rid, k, t, [0.5, 0.5, 0.0], [0, 0, 0]))


def _coordinator() -> CoordinatorNode:
    world = load_world(WORLD)
    world = dataclasses.replace(world, runtime=dataclasses.replace(world.runtime, aux="direct"))
    node = CoordinatorNode(world, MemoryBus(MemoryHub()), Clock("realtime"))
    node.on_message(keys.run_start(), schemas.encode(schemas.run_start(1, time.time() - 10.0, world.ticks,
                                                                       world.control.dt)))
    return node


def test_the_coordinator_refuses_and_counts_a_state_stamped_far_behind():
    node = _coordinator()
    t = time.time() - node.epoch
    for rid in node.world.ids:
        node.on_message(*_state(rid, 200, t))
    node.on_message(*_state("r3", 201, t - 500.0))  # a plausible tick, a time long gone
    assert node.counters["rejected.stamp_behind"] == 1
    assert node.core.state_seq[node.core.index["r3"]] == 200
    assert node.core.state_stamp[node.core.index["r3"]] == pytest.approx(t)
    node.on_message(*_state("r3", 201, t + 0.05))  # its next true state is taken
    assert node.core.state_seq[node.core.index["r3"]] == 201


def _resume_seqs(hub: MemoryHub, world) -> dict[str, float]:
    states, _ = Node(world, MemoryBus(hub), "world").resume_point(timeout=1.0)
    return {rid: m["header"]["stamp"] for rid, m in states.items()}


def test_the_resume_point_holds_no_state_stamped_far_ahead_or_behind(tmp_path):
    world = load_world(WORLD)
    hub = MemoryHub()
    recorder = RecorderNode(world, MemoryBus(hub), tmp_path, WORLD.read_text(), Clock("realtime"))
    try:
        epoch = time.time() - 10.0
        recorder.record(keys.run_start(), schemas.encode(schemas.run_start(1, epoch, world.ticks, world.control.dt)))
        for rid in world.ids:
            recorder.record(*_state(rid, 196, 9.8))
        recorder.record(*_state("r3", 197, 509.8))  # a plausible tick, a time 500 s ahead
        recorder.record(*_state("r4", 197, -490.2))  # and one 500 s behind
        assert _resume_seqs(hub, world) == {rid: 9.8 for rid in world.ids}
        assert recorder.counters["resume_refused.state"] == 2
    finally:
        recorder.writer.close()


@pytest.mark.parametrize("last_seq, last_stamp", [(10**6, 10.0), (200, 1e7), (10**6, 1e7)])
def test_a_last_state_the_clock_now_refuses_does_not_stand_against_the_next(last_seq, last_stamp):
    # taken when nothing could judge it (a robot's first state before any clock): once the
    # clock shows it was ahead, the robot's true states are taken again
    assert refusal(201, 10.05, DT, LEAD, run_time=10.0, last_seq=last_seq, last_stamp=last_stamp) is None
    assert refusal(201, 10.05, DT, LEAD, others=[200, 199], last_seq=10**6, last_stamp=10.0) is None
    assert refusal(199, 9.95, DT, LEAD, run_time=10.0, last_seq=200, last_stamp=10.0) == "old_state"  # a true last stands


def test_one_bad_first_state_does_not_lose_a_robot_for_the_run():
    world = load_world(WORLD)
    world = dataclasses.replace(world, runtime=dataclasses.replace(world.runtime, aux="direct"))
    node = CoordinatorNode(world, MemoryBus(MemoryHub()), Clock("realtime"))  # no run clock yet
    node.on_message(*_state("r1", 10**6, 9e4))  # the run's first state: nothing can judge it
    i = node.core.index["r1"]
    assert node.core.state_seq[i] == 10**6
    node.on_message(keys.run_start(), schemas.encode(schemas.run_start(1, time.time() - 10.0, world.ticks,
                                                                       world.control.dt)))
    t = time.time() - node.epoch
    for rid in world.ids:
        node.on_message(*_state(rid, int(t / world.control.dt), t))
    assert node.core.state_seq[i] == int(t / world.control.dt) and node.core.state_stamp[i] == pytest.approx(t)


def test_the_trace_reader_takes_a_robot_back_after_a_bad_first_state():
    from distrecon.analysis.series import _Taken

    taken = _Taken(3, DT, LEAD)
    assert taken.judge(0, 10_000, 500.0) is None  # first of all: nothing to judge by
    assert taken.judge(1, 1, 0.05) is None and taken.judge(2, 1, 0.05) is None
    assert [taken.judge(0, k, k * DT) for k in (2, 3)] == [None, None]  # its true states count
    assert taken.seq[0] == 3 and taken.judge(0, 2, 0.10) == "old_state"
