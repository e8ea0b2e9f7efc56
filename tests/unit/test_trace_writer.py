"""The trace writer's per-topic routes (TraceWriter._route: a topic's key checks, channels and
whether the scene wants it, made once per topic) change what it costs, not what it writes: every
refusal keeps its reason on a topic seen before (and the decoder's pass for a key's one schema,
`Decoder.decode_of`, is `decode` to the message and the reason), made-up keys keep the writer's memory bounded,
and the scene deriver is given only the messages that can change the scene, which draw the same
scene as every message would."""

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from distrecon.analysis.scene import SceneDeriver
from distrecon.launch.run import run
from distrecon.protocol import keys, schemas, trace
from distrecon.protocol.trace import TraceWriter, meta_message, open_trace, raw_records
from distrecon.world.load import load_world
from test_properties import MESSAGES, VALID, WORLD, encode

WORLDS = Path(__file__).resolve().parents[2] / "worlds"
CARRIED = sorted(set(schemas.SCHEMA_OF_KIND.values()))  # what each kind of key carries


def _state(robot: str, k: int) -> bytes:
    return schemas.encode(schemas.robot_state(robot, k, 0.05 * k, [0, 0, 0], [0, 0, 0]))


def test_every_refusal_keeps_its_reason_on_a_topic_seen_before(tmp_path):
    world = load_world(WORLDS / "reconnect2.toml")
    r1, r2 = world.ids[:2]
    command = schemas.encode(schemas.command(r1, 0, 0.0, "single_integrator", [0.0, 0.0], 0))
    sent = [(keys.state(r1), _state(r1, 0), None),  # the topic's route is made here
            (keys.state(r1), _state(r2, 1), "wrong_robot"),
            (keys.state(r1), command, "wrong_schema"),
            (keys.state(r1), b"\x93garbage", "malformed"),
            (keys.state("r999"), _state(r1, 2), "unknown_robot"),
            (keys.state("r999"), _state(r1, 3), "unknown_robot"),  # its route, again
            (keys.node_status("bogus"), schemas.encode(schemas.node_status("world", "bogus", 0, 0.0, {})),
             "unknown_process"),
            (keys.state(r1), _state(r1, 4), None)]
    with TraceWriter(tmp_path / "trace.mcap", world.ids, limits=schemas.Limits.for_world(world)) as tw:
        tw.write("meta", meta_message(world, (WORLDS / "reconnect2.toml").read_text()))
        got = [tw.write_raw(topic, payload) for topic, payload, _ in sent]
    assert [g is None for g in got] == [reason is not None for _, _, reason in sent]
    opened = open_trace(tmp_path)
    records = list(opened.records())
    assert [(t, m["header"]["seq"]) for t, m in records] == [(keys.state(r1), 0), (keys.state(r1), 4)]
    want: dict[str, int] = {}
    for _, _, reason in sent:
        if reason is not None:
            want[reason] = want.get(reason, 0) + 1
    assert dict(opened.rejected) == want


def test_made_up_keys_keep_the_writers_memory_bounded(tmp_path, monkeypatch):
    monkeypatch.setattr(trace, "ROUTES_MAX", 8)
    world = load_world(WORLDS / "reconnect2.toml")
    with TraceWriter(tmp_path / "trace.mcap", world.ids) as tw:
        tw.write("meta", meta_message(world, (WORLDS / "reconnect2.toml").read_text()))
        for i in range(100):
            assert tw.write_raw(keys.state(f"made-up-{i}"), _state(world.ids[0], i)) is None
            assert len(tw._routes) <= 8
        assert tw.write_raw(keys.state(world.ids[0]), _state(world.ids[0], 0)) is not None
    opened = open_trace(tmp_path)
    assert len(list(opened.records())) == 1 and dict(opened.rejected) == {"unknown_robot": 100}


class Counting(SceneDeriver):
    """A scene deriver that notes every topic it is given."""

    def __init__(self, world):
        super().__init__(world)
        self.given: list[str] = []

    def on(self, topic, msg):
        self.given.append(topic)
        return super().on(topic, msg)


@pytest.fixture(scope="module")
def patrol(tmp_path_factory):
    """A 2 s in-process run of patrol5 (the channel's deliveries, the mesh, every kind of key)."""
    out = tmp_path_factory.mktemp("patrol")
    world = load_world(WORLDS / "patrol5.toml", overrides={"duration": 2.0})
    run(world, out, world_text=(WORLDS / "patrol5.toml").read_text(), overrides={"duration": 2.0})
    return world, [(t, json.loads(p)) for t, p in raw_records(out / "trace.mcap")]


def test_the_scene_is_given_only_what_can_change_it_and_draws_the_same(patrol, tmp_path):
    world, records = patrol
    deriver = Counting(world)
    with TraceWriter(tmp_path / "trace.mcap", world.ids, flush_period=None, derive=deriver) as tw:
        for topic, msg in records:
            tw.write(topic, msg)
    assert tw.derive_errors == 0 and tw.records == len(records)
    given = set(deriver.given)
    assert not any(t.startswith(keys.AUX + "/") for t in given)  # deliveries: the ground truth is what was published
    assert {keys.kind(t)[0] for t in given} == {"meta", "state", "status"}
    assert len(deriver.given) < len(records) / 3

    every = SceneDeriver(world)  # given every message, as a live view may be
    drawn = [(t, d, ns) for topic, msg in records for t, _, d, ns in every.on(topic, msg)]
    from mcap.reader import make_reader

    with open(tmp_path / "trace.mcap", "rb") as f:
        written = [(c.topic.lstrip("/"), m.data, m.log_time) for _, c, m in make_reader(f).iter_messages(
            log_time_order=False) if c.topic.startswith("/foxglove/")]
    assert written == drawn and len(drawn) > 0


def test_what_the_scene_does_not_want_never_changes_it(patrol):
    world, records = patrol
    deriver = SceneDeriver(world)

    def state():
        return (list(deriver.poses), list(deriver.stopped), list(deriver.commanded), deriver.last_t,
                deriver.last_tf, deriver.last_scene, deriver.epoch)

    skipped = 0
    for topic, msg in records:
        if deriver.wants(topic):
            deriver.on(topic, msg)
            continue
        before = state()
        assert deriver.on(topic, msg) == []
        assert state() == before
        skipped += 1
    assert skipped > len(records) / 2


def _outcome(decode, raw):
    try:
        return decode(raw)
    except schemas.Rejected as exc:
        return exc.reason


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(encode(VALID[schemas.ROBOT_STATE]), (schemas.ROBOT_STATE,))
@example(encode(VALID[schemas.ROBOT_STATE]), (schemas.COMMAND,))
@example(b"\x81\xa6schema\xa6other!", (schemas.NOMINAL,))
@given(st.one_of(st.one_of(*MESSAGES.values()).map(encode), st.binary(max_size=64),
                 st.sampled_from(list(VALID.values())).map(encode).map(lambda b: b[:-1])),
       st.sampled_from(CARRIED))
def test_decoding_for_a_key_gives_what_decode_gives(raw, carried):
    decoder = schemas.Decoder.for_world(WORLD)
    if raw is not None:
        assert _outcome(lambda r: decoder.decode_of(r, carried), raw) == _outcome(decoder.decode, raw)


def test_decoding_every_valid_message_from_anyone_for_any_key_gives_what_decode_gives():
    decoder = schemas.Decoder.for_world(WORLD)
    for msg in VALID.values():
        for sender in [*WORLD.ids, "coordinator", "r0", ""]:
            raw = encode({**msg, "header": {**msg["header"], "robot": sender}})
            for carried in CARRIED:
                assert _outcome(lambda r: decoder.decode_of(r, carried), raw) == _outcome(decoder.decode, raw), \
                    (msg["schema"], sender, carried)
