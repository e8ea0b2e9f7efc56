"""Team messages (protocol/team.py) carry the same facts as their per-robot messages, and every
reader sees those: the trace reader gives a team record as the per-robot records it stands for
(with or without a `wanted` filter), refusing a malformed one; the recorder's resume point and
the scene channels are the same whichever form a tick's states came in."""

from __future__ import annotations

from pathlib import Path

import msgpack
import pytest

from distrecon.analysis.scene import SceneDeriver
from distrecon.nodes.base import Clock
from distrecon.nodes.recorder import RecorderNode
from distrecon.protocol import keys, processes, schemas, team
from distrecon.protocol.trace import TraceWriter, meta_message, open_trace
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

WORLD = Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml"
TICKS = 4
COMMANDED = ((0, [0, 2, 4]), (1, [1, 3]))  # (shard, robots by index): two coordinator shards


@pytest.fixture(scope="module")
def world():
    return load_world(WORLD)


def _columns(world, k: int) -> dict:
    """Tick k's facts, per robot i (world order): poses (N, 3), twists (N, 3), applied and heard
    (N, 2) [tick or -1, s], local (N,), and the nominals' seq, stamp, u, target."""
    n, t = world.n, 0.05 * k
    return {"t": t,
            "pose": [[0.5 + 0.1 * i + 0.01 * k, 1.25 - 0.2 * i, 0.3 * i - 0.1 * k] for i in range(n)],
            "twist": [[0.01 * i, -0.02 * k, 0.125] for i in range(n)],
            # robot 3 stops being commanded at tick 2 (a watchdog stop for the scene)
            "applied": [[k - 1 if (k > 0 and not (i == 3 and k >= 2)) else -1, max(t - 0.05, 0.0)] for i in range(n)],
            "heard": [[k - 1 if k > 0 else -1, max(t - 0.04, 0.0)] for i in range(n)],
            "local": [k == 2 and i == 1 for i in range(n)],
            "seq": [max(k - (i % 2), 0) for i in range(n)], "stamp": [max(t - 0.05 * (i % 2), 0.0) for i in range(n)],
            "u": [[0.1 * i, -0.05 * k] for i in range(n)], "target": [[2.0 + i, 3.5 - k] for i in range(n)]}


def _states(world, k: int, as_team: bool) -> list[tuple[str, dict]]:
    c = _columns(world, k)
    if as_team:
        return [(keys.team_state(), team.team_state(k, c["t"], c["pose"], c["twist"], c["applied"], c["heard"],
                                                    c["local"]))]
    return [(keys.state(r), schemas.robot_state(r, k, c["t"], c["pose"][i], c["twist"][i], c["applied"][i],
                                                c["heard"][i], c["local"][i])) for i, r in enumerate(world.ids)]


def _tick(world, k: int, as_team: bool) -> list[tuple[str, dict]]:
    """Tick k's messages, as per-robot ones or as team ones: states, both shards' commands,
    a status between, the nominals."""
    c, ids = _columns(world, k), world.ids
    out = _states(world, k, as_team)
    for shard, robots in COMMANDED:
        modes = ["single_integrator"] * len(robots)
        v = [[0.2 * i - 0.1, 0.05 * k] for i in robots]
        until = [c["t"] + 0.5 + 0.01 * i for i in robots]
        if as_team:
            out.append((keys.team_cmd(shard), team.team_command(processes.COORDINATOR, k, c["t"], robots, modes, v,
                                                                until, instance=1.5e9, shard=shard)))
        else:
            out += [(keys.cmd(ids[i]), schemas.command(ids[i], k, c["t"], m, vi, k, valid_until=u, instance=1.5e9,
                                                       shard=shard)) for i, m, vi, u in zip(robots, modes, v, until)]
    out.append((keys.node_status(processes.WORLD), schemas.node_status(processes.WORLD, processes.WORLD, k, c["t"], {})))
    robots = list(range(world.n))
    if as_team:
        out.append((keys.team_nominal(ids[0]), team.team_nominal(robots, ids, c["seq"], c["stamp"], c["u"], c["target"])))
    else:
        out += [(keys.nominal(ids[i]), schemas.nominal(ids[i], c["seq"][i], c["stamp"][i], c["u"][i], c["target"][i]))
                for i in robots]
    return out


def _write(world, path: Path, messages, unchecked=()) -> Path:
    """A trace of `messages` (as wire bytes, validated by the writer as the recorder's are) and
    `unchecked` (written as they are, as a broken writer might have)."""
    with TraceWriter(path, world.ids, limits=schemas.Limits.for_world(world)) as tw:
        tw.write("meta", meta_message(world, WORLD.read_text()))
        for topic, msg in messages:
            assert tw.write_raw(topic, schemas.encode(msg)) is not None, topic
        for topic, msg in unchecked:
            tw.write(topic, msg)
    return path


def _run(world, as_team: bool) -> list[tuple[str, dict]]:
    out = [m for k in range(TICKS) for m in _tick(world, k, as_team)]
    return out + [(keys.run_end(), schemas.run_end(0, 0.05 * TICKS, TICKS))]


def test_team_records_read_as_their_per_robot_records(world, tmp_path):
    per_robot = open_trace(_write(world, tmp_path / "per_robot.mcap", _run(world, False)))
    teamed = open_trace(_write(world, tmp_path / "team.mcap", _run(world, True)))
    want = list(per_robot.records())
    assert len(want) == TICKS * (3 * world.n + 1) + 1
    assert list(teamed.records()) == want
    assert dict(teamed.rejected) == dict(per_robot.rejected) == {}

    def some(topic: str, kind: str) -> bool:  # filters by robot: no probe of one robot stands for the team
        return (kind in ("state", "nominal") and keys.kind(topic)[1] != "r1") or topic == keys.cmd("r4")

    picked = list(per_robot.records(some))
    assert picked and {keys.kind(t)[1] for t, _ in picked} == {"r2", "r3", "r4", "r5"}
    assert list(teamed.records(some)) == picked
    ends = list(teamed.records(lambda topic, kind: kind == "end"))  # no team record decoded
    assert [t for t, _ in ends] == [keys.run_end()] and dict(teamed.rejected) == {}


def test_a_malformed_team_record_is_refused_the_rest_read(world, tmp_path):
    ids = world.ids
    uneven = team.team_command(processes.COORDINATOR, 1, 0.05, [0, 1], ["single_integrator"], [[0, 0], [0, 0]],
                               [0.5, 0.5])
    beyond = team.team_command(processes.COORDINATOR, 1, 0.05, [0, 7], ["single_integrator"] * 2,
                               [[0, 0], [0, 0]], [0.5, 0.5])
    c = _columns(world, 1)
    short = team.team_state(1, 0.05, c["pose"][:4], c["twist"][:4], c["applied"][:4], c["heard"][:4])
    with TraceWriter(tmp_path / "trace.mcap", ids, limits=schemas.Limits.for_world(world)) as tw:
        tw.write("meta", meta_message(world, WORLD.read_text()))
        assert tw.write_raw(keys.team_cmd(), schemas.encode(uneven)) is None  # refused as recorded
        for topic, msg in _tick(world, 0, True):
            tw.write_raw(topic, schemas.encode(msg))
        for topic, msg in [(keys.team_cmd(), uneven), (keys.team_cmd(), beyond), (keys.team_state(), short)]:
            tw.write(topic, msg)  # recorded unchecked: the reader judges them
        for topic, msg in _tick(world, 1, True):
            tw.write_raw(topic, schemas.encode(msg))
    opened = open_trace(tmp_path)
    got = list(opened.records())
    assert got == [m for k in range(2) for m in _tick(world, k, False)]
    assert sum(opened.rejected.values()) == 4 and opened.rejected["team_shape"] >= 2


def _recorder(world, tmp_path, messages) -> RecorderNode:
    recorder = RecorderNode(world, MemoryBus(MemoryHub()), tmp_path, WORLD.read_text(), Clock("lockstep"))
    for topic, msg in messages:
        recorder.record(topic, schemas.encode(msg))
    return recorder


def _resume(recorder) -> dict:
    last = msgpack.unpackb(recorder._last(), raw=False)
    return {"status": last["status"], "states": {r: msgpack.unpackb(p, raw=False) for r, p in last["states"].items()}}


@pytest.mark.parametrize("ahead", [False, True])
def test_the_resume_point_is_the_same_from_a_team_state(world, tmp_path, ahead):
    """States of ticks 0..3 (and, `ahead`, one of a tick beyond the run's clock, refused), and a
    late one of tick 1 (old: not taken)."""
    runs = {}
    for as_team in (False, True):
        messages = [m for k in range(TICKS) for m in _states(world, k, as_team)]
        messages += _states(world, 40, as_team) if ahead else []
        messages += _states(world, 1, as_team)
        recorder = _recorder(world, tmp_path / str(as_team), messages)
        try:
            runs[as_team] = (_resume(recorder), recorder.counters["resume_refused.state"])
        finally:
            recorder.writer.close()
    assert runs[True] == runs[False]
    resume, refused = runs[True]
    assert {r: s["header"]["seq"] for r, s in resume["states"].items()} == {r: TICKS - 1 for r in world.ids}
    assert refused == (world.n if ahead else 0)


def test_the_resume_point_takes_each_robots_newest_of_either_form(world, tmp_path):
    ids = world.ids
    messages = _states(world, 0, True) + [m for m in _states(world, 2, False) if m[0] == keys.state(ids[1])]
    messages += _states(world, 1, True) + [m for m in _states(world, 1, False) if m[0] == keys.state(ids[2])]
    recorder = _recorder(world, tmp_path, messages)
    try:
        states = _resume(recorder)["states"]
    finally:
        recorder.writer.close()
    assert {r: s["header"]["seq"] for r, s in states.items()} == {r: 2 if r == ids[1] else 1 for r in ids}
    want = dict(team.rows("team_state", _states(world, 1, True)[0][1], ids))
    assert states[ids[0]] == want[keys.state(ids[0])]


def test_the_scene_is_the_same_from_a_team_state(world):
    ids = world.ids
    status = {"schema": schemas.COORD_STATUS, "events": []}  # what the scene reads of one: its stamp
    scenes = {}
    for as_team in (False, True):
        deriver = SceneDeriver(world)
        records = deriver.on("meta", meta_message(world, WORLD.read_text(), created=1.7e9))
        assert deriver.wants(keys.team_state()) and not deriver.wants(keys.delivered(keys.team_state()))
        for k in range(TICKS):
            for topic, msg in _states(world, k, as_team):
                records += deriver.on(topic, msg)
            status["header"] = schemas.header(processes.COORDINATOR, k, 0.05 * k)
            records += deriver.on(keys.status(), status)
        scenes[as_team] = (records, deriver.poses, deriver.commanded, deriver.stopped)
    assert scenes[True] == scenes[False]
    assert scenes[True][3] == [i == 3 for i in range(len(ids))]  # robot 3's watchdog stop
