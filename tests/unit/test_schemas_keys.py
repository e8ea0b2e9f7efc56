"""Wire format: decoders refuse bad input by reason; keys stay under their run."""

import math

import msgpack
import pytest

from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub, matches

IDS = ("r1", "r2")


def test_valid_messages_round_trip():
    d = schemas.Decoder(IDS)
    msg = schemas.robot_state("r1", 3, 0.15, [1.0, 2.0, 0.5], [0.1, 0.0, 0.0])
    assert d.decode(schemas.encode(msg), schemas.ROBOT_STATE) == msg
    cmd = schemas.command("r2", 1, 0.0, "unicycle", [0.2, 0.1], 1)
    assert d.decode(schemas.encode(cmd))["v"] == [0.2, 0.1]


@pytest.mark.parametrize("payload,reason", [
    (b"\x00\x01garbage", "malformed"),
    (msgpack.packb([1, 2]), "malformed"),
    (msgpack.packb({"schema": "distrecon.RobotState/2", "header": {}}), "wrong_version"),
    (msgpack.packb({"schema": "other.Thing/1"}), "wrong_schema"),
    (msgpack.packb({"header": {}}), "wrong_schema"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r1", "seq": "1", "stamp": 0.0}}), "bad_header"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r9", "seq": 1, "stamp": 0.0},
                    "pose": [0, 0, 0], "twist": [0, 0, 0]}), "unknown_robot"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r1", "seq": 1, "stamp": 0.0},
                    "pose": [0, math.nan, 0], "twist": [0, 0, 0]}), "bad_field"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r1", "seq": 1, "stamp": math.inf},
                    "pose": [0, 0, 0], "twist": [0, 0, 0]}), "bad_header"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r1", "seq": 1, "stamp": 0.0},
                    "pose": [0, 0, 0]}), "missing_field"),
    (msgpack.packb({"schema": schemas.COMMAND, "header": {"robot": "r1", "seq": 1, "stamp": 0.0},
                    "mode": "hover", "v": [0, 0], "tick": 0}), "bad_field"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r1", "seq": 1, "stamp": 0.0},
                    "pose": [0, 0, 0], "twist": [0, 0, 0], "speed": 1.0}), "unknown_field"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r1", "seq": 1, "stamp": 0.0, "x": 0},
                    "pose": [0, 0, 0], "twist": [0, 0, 0]}), "bad_header"),
    (msgpack.packb({"schema": schemas.ROBOT_STATE, "header": {"robot": "r1", "seq": 1, "stamp": 0.0},
                    "pose": [0, 0, 0], "twist": [0, 0, 0], "pad": "x" * 1000}), "oversized"),
])
def test_rejections_by_reason(payload, reason):
    d = schemas.Decoder(IDS)
    with pytest.raises(schemas.Rejected) as info:
        d.decode(payload)
    assert info.value.reason == reason
    d.reject(info.value)
    assert d.counts[reason] == 1


def test_oversized_and_wrong_expected_schema():
    d = schemas.Decoder(IDS, max_payload=100)
    with pytest.raises(schemas.Rejected, match="oversized"):
        d.decode(b"x" * 101)
    msg = schemas.encode(schemas.nominal("r1", 0, 0.0, [0, 0], [0, 0]))
    with pytest.raises(schemas.Rejected) as info:
        schemas.Decoder(IDS).decode(msg, schemas.ROBOT_STATE)
    assert info.value.reason == "wrong_schema"


def test_keys_are_under_their_run():
    assert keys.absolute("run7", keys.state("r1")) == "distrecon/run7/robot/r1/state"
    assert keys.relative("run7", "distrecon/run7/coord/status") == "coord/status"
    with pytest.raises(ValueError):
        keys.relative("run7", "distrecon/run8/coord/status")
    assert keys.kind("robot/r2/cmd") == ("cmd", "r2")
    assert keys.kind(keys.node_status("agent/r1")) == ("node_status", "agent/r1")


def test_key_expression_matching_and_memory_bus():
    assert matches("robot/*/state", "robot/r1/state") and not matches("robot/*/state", "robot/r1/cmd")
    assert matches("**", "a/b/c") and matches("alive/**", "alive/agent/r1") and not matches("alive/*", "alive/agent/r1")
    hub = MemoryHub()
    a, b = MemoryBus(hub), MemoryBus(hub)
    got, seen = [], []
    b.subscribe("robot/*/state", lambda k, p: got.append((k, p)))
    b.watch("alive/**", lambda k, alive: seen.append((k, alive)))
    a.token("alive/world")
    a.publish("robot/r1/state", b"x")
    a.close()
    assert got == [("robot/r1/state", b"x")]
    assert seen == [("alive/world", True), ("alive/world", False)]


# --- batch groups: a session listens only to the batches its subscriptions can use -----------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_ids = st.sampled_from(["r1", "r2", "r10", "base", "to", "tick"])
_real_keys = st.one_of(
    st.builds(keys.state, _ids), st.builds(keys.cmd, _ids), st.builds(keys.nominal, _ids),
    st.builds(keys.plan, _ids), st.builds(keys.local_cmd, _ids), st.builds(keys.exchange, _ids),
    st.builds(keys.inventory, _ids), st.builds(keys.beacon, _ids), st.builds(keys.bundle, _ids, _ids),
    st.builds(lambda k: keys.delivered(k), st.one_of(st.builds(keys.state, _ids), st.builds(keys.cmd, _ids),
                                                     st.builds(keys.plan, _ids), st.builds(keys.nominal, _ids))),
    st.builds(keys.mesh_inbox, _ids, _ids), st.sampled_from([keys.aux_tick(d) for d in (keys.BASE, keys.WORLD)]),
    st.builds(lambda r: keys.aux_tick(keys.agent_dest(r)), _ids),
    st.sampled_from([keys.status(), keys.run_end(), keys.run_start(), keys.node_status("world"), "alive/world"]))
_made_up = st.lists(st.sampled_from(["aux", "robot", "mesh", "coord", "agent", "base", "world", "r1", "to", "x"]),
                    min_size=1, max_size=5).map("/".join)


@st.composite
def _pattern_of(draw, key: str) -> str:
    """A subscription pattern matching `key`: some chunks made `*`, maybe the tail made `**`."""
    parts = key.split("/")
    parts = [("*" if draw(st.booleans()) and draw(st.booleans()) else p) for p in parts]
    if draw(st.booleans()):
        cut = draw(st.integers(0, len(parts)))
        parts = parts[:cut] + ["**"]
    return "/".join(parts)


@settings(max_examples=600, deadline=None)
@given(st.data(), st.one_of(_real_keys, _made_up))
def test_every_subscription_that_matches_a_batched_key_listens_to_its_batch(data, key):
    pattern = data.draw(_pattern_of(key))
    assert matches(pattern, key)
    group = keys.batch_group(key)
    if group is None:
        return  # never batched: published as it is
    assert any(matches(q, keys.aux_batch(group)) for q in keys.batch_patterns(pattern)), (pattern, key, group)


def test_the_nodes_subscriptions_listen_to_few_batches():
    assert keys.batch_patterns(keys.aux_inbox(keys.BASE)) == (keys.aux_batch("to/base"),)
    assert keys.batch_patterns(keys.aux_inbox(keys.agent_dest("r3"))) == (keys.aux_batch("to/agent/r3"),)
    assert keys.batch_patterns("robot/*/state") == (keys.aux_batch("state"),)
    assert keys.batch_patterns(keys.run_end()) == () == keys.batch_patterns("node/**")
    assert keys.batch_patterns("**") == (keys.aux_batch() + "/**",)
    assert keys.batch_group(keys.node_status("world")) is None and keys.batch_group(keys.run_end()) is None
    assert keys.batch_group(keys.aux_batch("state")) is None  # an envelope is never an item


def test_the_coordinators_status_travels_with_its_commands():
    """One message a tick instead of two: whoever listens to the status listens to the commands'
    batch; coord/ keys other than the status (a sharded run's) are never batched."""
    assert keys.batch_group(keys.status()) == keys.batch_group(keys.cmd("r1")) == "cmd"
    assert keys.batch_patterns(keys.status()) == (keys.aux_batch("cmd"),) == keys.batch_patterns("coord/*")
    assert keys.batch_patterns("coord/shard/*/status") == () == keys.batch_patterns("coord/schedule")


_process_names = st.one_of(st.just(keys.CHANNEL), st.builds(keys.agent_dest, _ids),
                           st.builds(lambda a, b: f"{keys.HOSTS}/{a}.{b}", _ids, _ids))


@settings(max_examples=200, deadline=None)
@given(_process_names)
def test_a_receiving_process_listens_to_its_own_batches(process):
    """What a sender regroups for one process (keys.receiver_group) reaches that process's
    subscription keys.aux_inbox(process), and no other receiver's inbox."""
    group = keys.aux_batch(keys.receiver_group(process))
    assert any(matches(q, group) for q in keys.batch_patterns(keys.aux_inbox(process)))
    for other in (keys.BASE, keys.WORLD, keys.agent_dest("x9"), f"{keys.HOSTS}/x8.x9"):
        assert not any(matches(q, group) for q in keys.batch_patterns(keys.aux_inbox(other)))


@pytest.mark.parametrize("name", ["world", "agents", "agents/*", "agents/a/b", "agent/", "coordinator", "channel/x"])
def test_only_receiving_processes_have_a_group(name):
    with pytest.raises(ValueError):
        keys.receiver_group(name)
