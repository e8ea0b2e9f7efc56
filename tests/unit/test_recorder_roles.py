"""What the recorder does with a key's messages is worked out once per key (RecorderNode._role);
the same key's next messages are judged one by one as before: a run/end ends the run only when
valid and from its owner (a delivered one too), a delivered state never feeds the resume point,
and the counts of what was recorded reach the status."""

from __future__ import annotations

from pathlib import Path

from distrecon.nodes.base import Clock
from distrecon.nodes.recorder import RecorderNode
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

WORLD = Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml"


def _state(rid: str, k: int) -> bytes:
    return schemas.encode(schemas.robot_state(rid, k, 0.05 * k, [0.5, 0.5, 0.0], [0, 0, 0]))


def test_a_keys_messages_are_judged_one_by_one(tmp_path):
    world = load_world(WORLD)
    recorder = RecorderNode(world, MemoryBus(MemoryHub()), tmp_path, WORLD.read_text(), Clock("lockstep"))
    try:
        end = schemas.run_end(0, 1.0, world.ticks)
        assert not recorder.record(keys.run_end(), schemas.encode(schemas.run_end(0, 1.0, world.ticks, sender="r1")))
        assert recorder.counters["rejected.not_owner"] == 1  # judged by the node's rule, once its key is known
        assert not recorder.record(keys.run_end(), b"\x93garbage")
        assert recorder.record(keys.run_end(), schemas.encode(end))
        assert recorder.record(keys.delivered(keys.run_end()), schemas.encode(end))  # a delivered run/end ends it too

        recorder.record(keys.state("r1"), _state("r1", 0))
        recorder.record(keys.delivered(keys.state("r1")), _state("r1", 1))  # a delivery: the trace's, not the resume point's
        recorder.record(keys.state("r1"), b"\x93garbage")
        assert recorder.last_seq == {"r1": 0}
        recorder.record(keys.state("r1"), _state("r1", 1))
        assert recorder.last_seq == {"r1": 1}

        recorder._count_recorded()
        assert recorder.counters["recorded"] == 8
        assert recorder.counters["recorded.end"] == 4 and recorder.counters["recorded.state"] == 4
    finally:
        recorder.writer.close()
