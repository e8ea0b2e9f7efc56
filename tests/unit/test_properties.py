"""Extreme but valid input is input: property-based tests (Hypothesis) over every decoder and
every pure core.

Messages are drawn with the right field names and types but any values: integers up to 2^64,
floats up to 1e308 (and inf, nan), lists of any length, role names and strangers as senders.
The properties: a decoder either accepts or raises Rejected, nothing else; whatever it accepts
is within the world's bounds (int64-safe, finite); every core fed what the decoders accept
(after the nodes' key check: a robot key's sender is that robot) raises nothing and keeps its
invariants: commands finite and within the robots' limits, ticks monotone, counters bounded,
metrics computable from a trace of such messages.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from distrecon.cores.agent import AgentCore
from distrecon.cores.channel import LockstepChannel
from distrecon.cores.coordinator import CoordinatorCore
from distrecon.cores.world import CommandGate
from distrecon.engines.kinematic import KinematicWorld
from distrecon.protocol import keys, schemas
from distrecon.protocol.processes import ROLES
from distrecon.world.load import load_world

WORLD = load_world(Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml", overrides={"engine": "kinematic"})
IDS = WORLD.ids
EXAMPLES = 300  # per schema and per core: the note of issue 13 reports these counts
CASES = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])

ints = st.one_of(st.integers(-2**63, 2**64 - 1), st.sampled_from([0, 1, -1, 2**31, 2**62, 2**63 - 1, 2**63]))
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1e155, -1e155, 1e300, 2e10]))
numbers = st.one_of(ints, floats)
senders = st.one_of(st.sampled_from(IDS + ROLES), st.text(max_size=8))


def vec(n=None, elements=numbers):
    return st.lists(elements, min_size=0 if n is None else n, max_size=12 if n is None else n)


def header(robot=senders):
    return st.fixed_dictionaries({"robot": robot, "seq": ints, "stamp": numbers})


def message(schema: str, fields: dict, robot=senders):
    return st.fixed_dictionaries({"schema": st.just(schema), "header": header(robot), **fields})


MESSAGES = {
    schemas.ROBOT_STATE: st.one_of(message(schemas.ROBOT_STATE, {"pose": vec(3), "twist": vec(3)}),
                                   message(schemas.ROBOT_STATE, {"pose": vec(3), "twist": vec(3),
                                                                 "applied": st.tuples(ints, numbers).map(list),
                                                                 "local": st.booleans()})),
    schemas.NOMINAL: message(schemas.NOMINAL, {"u": vec(2), "target": vec(2)}),
    schemas.COMMAND: message(schemas.COMMAND, {"mode": st.sampled_from(["unicycle", "single_integrator"]),
                                               "v": vec(2), "tick": ints}),
    schemas.BEACON: st.one_of(message(schemas.BEACON, {"counts": vec(elements=ints)}),
                              message(schemas.BEACON, {"counts": vec(elements=ints), "pose": vec(3), "twist": vec(3),
                                                       "local": st.booleans()})),
    schemas.LOCAL_COMMAND: message(schemas.LOCAL_COMMAND, {
        "mode": st.sampled_from(["unicycle", "single_integrator"]), "v": vec(2), "tick": ints, "valid_until": numbers,
        "status": st.text(max_size=8), "fallback": st.booleans()}),
    schemas.PLAN: message(schemas.PLAN, {"edges": st.lists(st.fixed_dictionaries(
        {"partner": senders, "tau": numbers, "tp": numbers, "point": vec(2)}), max_size=4)}),
    schemas.BUNDLE: message(schemas.BUNDLE, {"peer": senders, "size": ints,
                                             "items": st.lists(st.tuples(ints, ints, numbers).map(list), max_size=6)}),
    schemas.EXCHANGE: message(schemas.EXCHANGE, {"peers": st.lists(st.fixed_dictionaries(
        {"peer": senders, "in_sync": st.booleans()}), max_size=8)}),
    schemas.INVENTORY: message(schemas.INVENTORY, {"counts": vec(elements=ints), "newest": vec()}),
    schemas.NODE_STATUS: message(schemas.NODE_STATUS, {"node": senders, "final": st.booleans(),
                                                       "counters": st.dictionaries(st.text(max_size=6), numbers,
                                                                                   max_size=6)}),
    schemas.RUN_END: message(schemas.RUN_END, {"ticks": ints, "reason": st.text(max_size=8)}),
    schemas.RUN_START: message(schemas.RUN_START, {"epoch": numbers, "ticks": ints, "dt": numbers}),
    schemas.CHANNEL_TICK: message(schemas.CHANNEL_TICK, {"tick": ints, "direction": st.sampled_from(["up", "down"]),
                                                         "delivered": ints, "dropped": ints}),
    schemas.COORD_STATUS: message(schemas.COORD_STATUS, {
        "tick": ints, "policy": st.text(max_size=8), "u_nom": st.lists(vec(2), max_size=6),
        "u": st.lists(vec(2), max_size=6), "events": st.lists(st.dictionaries(st.text(max_size=4), numbers), max_size=3),
        "edges": st.lists(st.fixed_dictionaries({"edge": st.lists(senders, min_size=2, max_size=2), "state": st.text(),
                                                 "h": numbers, "slack": numbers}), max_size=3),
        "window": st.one_of(st.none(), st.fixed_dictionaries({"index": ints, "start": numbers, "deadline": numbers})),
        "qp": st.one_of(st.just({}), st.fixed_dictionaries({"status": st.text(max_size=8), "fallback": st.booleans(),
                                                            "solve_ms": numbers}))}),
}


Z2, N = [0.0, 0.0], WORLD.n
VALID = {  # one message of each schema that a decoder must take: the property test is not vacuous
    schemas.ROBOT_STATE: schemas.robot_state("r1", 1, 0.05, [1.0, 2.0, 0.5], [0.1, 0.0, 0.0], (0, 0.05), (0, 0.04)),
    schemas.NOMINAL: schemas.nominal("r1", 1, 0.05, [0.1, 0.2], [1.0, 2.0]),
    schemas.COMMAND: schemas.command("r1", 1, 0.05, "unicycle", [0.1, 0.2], 1, valid_until=0.3, instance=1.7e9),
    schemas.BEACON: schemas.beacon("r1", 1, 0.05, [0] * N, [1.0, 2.0, 0.5], [0.1, 0.0, 0.0], local=True),
    schemas.LOCAL_COMMAND: schemas.local_command("r1", 1, 0.05, "unicycle", Z2, 0.3, "solved", False),
    schemas.PLAN: schemas.plan("r1", 1, 0.05, [("r2", 0.0, 5.0, [1.0, 1.0])]),
    schemas.BUNDLE: schemas.bundle("r1", 1, 0.05, "r2", [(0, 1, 0.0)], 100),
    schemas.EXCHANGE: schemas.exchange("r1", 1, 0.05, {"r2": True}),
    schemas.INVENTORY: schemas.inventory("r1", 1, 0.05, [1] * N, [0.0] + [None] * (N - 1)),
    schemas.NODE_STATUS: schemas.node_status("world", "world", 1, 0.05, {"ticks": 3, "cpu_s": 0.1}),
    schemas.RUN_END: schemas.run_end(1, 10.0, 200),
    schemas.RUN_START: schemas.run_start(1, 1.7e9, 200, 0.05),
    schemas.CHANNEL_TICK: schemas.channel_tick(1, 0.05, 1, "up", 5, 0),
    schemas.COORD_STATUS: {"schema": schemas.COORD_STATUS, "header": schemas.header("coordinator", 1, 0.05),
                           "tick": 1, "policy": "adaptive_ptcbf", "window": None, "u_nom": [Z2] * N, "u": [Z2] * N,
                           "qp": {"status": "solved", "fallback": False, "solve_ms": 0.1}, "edges": [],
                           "events": [{"kind": "done", "window": 0, "edge": ["r1", "r2"], "t": 1.0, "by": "dwell"}]},
}


def encode(msg) -> bytes | None:
    try:
        return msgpack.packb(msg, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return None


def accepted(decoder, msg, expect) -> dict | None:
    """What a node takes: decoded and validated, a robot key's sender being that robot."""
    payload = encode(msg)
    if payload is None:
        return None
    try:
        out = decoder.decode(payload, expect)
    except schemas.Rejected:
        return None
    robot_keyed = expect in (schemas.ROBOT_STATE, schemas.NOMINAL, schemas.COMMAND, schemas.BEACON, schemas.BUNDLE,
                             schemas.EXCHANGE, schemas.INVENTORY, schemas.LOCAL_COMMAND, schemas.PLAN)
    if robot_keyed and out["header"]["robot"] not in IDS:
        return None  # the node refuses it on its key (unknown_robot / wrong_robot)
    return out


def in_bounds(msg: dict, lim: schemas.Limits) -> None:
    """Every number of an accepted message is finite and within the world's bounds."""
    def walk(x):
        if isinstance(x, bool) or x is None or isinstance(x, str):
            return
        if isinstance(x, int):
            assert -2**63 <= x < 2**63 and abs(x) <= max(lim.max_seq, lim.max_count, 2**40, 1e15)
        elif isinstance(x, float):
            assert math.isfinite(x)
        elif isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
    walk(msg)
    assert 0 <= msg["header"]["seq"] <= lim.max_seq and abs(msg["header"]["stamp"]) <= lim.max_time


@pytest.mark.parametrize("schema", sorted(MESSAGES))
def test_a_decoder_accepts_only_what_is_bounded_and_never_raises_anything_else(schema):
    decoder = schemas.Decoder.for_world(WORLD)
    accepted = []

    @CASES
    @example(VALID[schema])
    @given(MESSAGES[schema])
    def check(msg):
        payload = encode(msg)
        if payload is None:
            return
        try:
            out = decoder.decode(payload, schema)
        except schemas.Rejected:
            return
        in_bounds(out, decoder.limits)
        np.array([out["header"]["seq"]], dtype=np.int64)  # what the cores store it in
        assert out == msgpack.unpackb(payload)  # as it came
        accepted.append(out)

    check()
    assert VALID[schema] in accepted  # a decoder that refuses everything fails here


@CASES
@given(st.lists(st.one_of(MESSAGES[schemas.ROBOT_STATE], MESSAGES[schemas.NOMINAL], MESSAGES[schemas.EXCHANGE]),
                min_size=1, max_size=8), st.floats(0, 100), st.booleans())
def test_the_coordinator_core_takes_any_accepted_input_and_commands_within_limits(msgs, now, realtime):
    decoder = schemas.Decoder.for_world(WORLD)
    core = CoordinatorCore(WORLD)
    for msg in msgs:
        out = accepted(decoder, msg, msg["schema"])
        if out is None:
            continue
        {schemas.ROBOT_STATE: lambda m: core.on_state(m, now), schemas.NOMINAL: lambda m: core.on_nominal(m, now),
         schemas.EXCHANGE: core.on_exchange}[out["schema"]](out)
    ages = core.ages_by_stamp(now)
    stale, missing = core.stale_and_missing(np.maximum(ages[0], 0), ages[1])
    plan = core.plan_realtime(now) if realtime else None
    out = core.step(int(now * 20), now, stale, missing, core.predict(int(now * 20)) if not realtime else None, plan=plan)
    gate = CommandGate(WORLD)
    for key, msg in out[:-1]:
        assert np.all(np.isfinite(msg["v"]))
        assert np.allclose(gate.limited(WORLD.index(msg["header"]["robot"]), msg["v"]), msg["v"], atol=1e-6)
    assert out[-1][0] == keys.status()
    schemas.Decoder.for_world(WORLD).decode(schemas.encode(out[-1][1]), schemas.COORD_STATUS)  # its own status passes


@CASES
@given(st.lists(MESSAGES[schemas.COMMAND], min_size=1, max_size=10), st.lists(st.floats(0, 1e4), min_size=1))
def test_the_world_gate_and_engine_take_any_accepted_command(cmds, times):
    decoder = schemas.Decoder.for_world(WORLD)
    gate, engine = CommandGate(WORLD), KinematicWorld(WORLD)
    last_tick = np.full(WORLD.n, -1)
    for msg, now in zip(cmds, sorted(times * len(cmds))):
        out = accepted(decoder, msg, schemas.COMMAND)
        if out is None:
            continue
        i = gate.offer(out, now)
        if i is not None:
            assert gate.last_tick[i] >= last_tick[i]  # ticks monotone
            last_tick[i] = gate.last_tick[i]
        engine.step(gate.commands(now), 0.05)
        assert np.all(np.isfinite(engine.poses))
        v = np.linalg.norm(engine.velocities[:, :2], axis=1)
        assert np.all(v <= WORLD.unicycle.wheel_speed_limit + 1e-9)


@CASES
@given(st.lists(st.one_of(MESSAGES[schemas.BEACON], MESSAGES[schemas.BUNDLE], MESSAGES[schemas.ROBOT_STATE]),
                min_size=1, max_size=10))
def test_an_agent_takes_any_accepted_mesh_message_and_state(msgs):
    decoder = schemas.Decoder.for_world(WORLD)
    agent = AgentCore(WORLD, "r2")
    for msg in msgs:
        out = accepted(decoder, msg, msg["schema"])
        if out is None:
            continue
        if out["schema"] == schemas.ROBOT_STATE:
            if out["header"]["robot"] == "r2":
                for _, m in agent.step(out):
                    assert np.all(np.isfinite(m.get("u", [0.0])))
        else:
            agent.on_mesh(out)
    counts = agent.exchanger.store.counts
    assert counts.shape == (WORLD.n,) and np.all(counts <= schemas.Limits.for_world(WORLD).max_count)


LOCAL_WORLD = load_world(Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml",
                         overrides={"engine": "kinematic", "local.enabled": True})


@CASES
@given(st.lists(st.one_of(MESSAGES[schemas.BEACON], MESSAGES[schemas.PLAN], MESSAGES[schemas.ROBOT_STATE]),
                min_size=1, max_size=10))
def test_an_agent_with_the_local_layer_takes_any_accepted_beacon_plan_and_state(msgs):
    """Its local commands are finite, decode, and are within its robot's limits."""
    decoder = schemas.Decoder.for_world(LOCAL_WORLD)
    agent = AgentCore(LOCAL_WORLD, "r2")
    gate = CommandGate(LOCAL_WORLD)
    for msg in msgs:
        out = accepted(decoder, msg, msg["schema"])
        if out is None:
            continue
        if out["schema"] == schemas.ROBOT_STATE:
            if out["header"]["robot"] == "r2":
                for key, m in agent.step(out):
                    if m["schema"] == schemas.LOCAL_COMMAND:
                        decoder.check(m, schemas.LOCAL_COMMAND)
                        assert np.allclose(gate.limited(1, m["v"]), m["v"], atol=1e-6)
        elif out["schema"] == schemas.PLAN:
            if out["header"]["robot"] == "r2":
                agent.on_plan(out)
        else:
            agent.on_mesh(out)


@CASES
@given(st.lists(st.one_of(MESSAGES[schemas.COMMAND], MESSAGES[schemas.LOCAL_COMMAND]), min_size=1, max_size=10),
       st.lists(st.floats(0, 1e4), min_size=1))
def test_the_world_gate_takes_any_accepted_mix_of_central_and_local_commands(cmds, times):
    decoder = schemas.Decoder.for_world(LOCAL_WORLD)
    gate = CommandGate(LOCAL_WORLD)
    for msg, now in zip(cmds, sorted(times * len(cmds))):
        out = accepted(decoder, msg, msg["schema"])
        if out is None:
            continue
        (gate.offer if out["schema"] == schemas.COMMAND else gate.offer_local)(out, now)
        u = gate.commands(now)
        assert np.all(np.isfinite(u)) and not (gate.on_local & gate.halted).any()
        for i in range(LOCAL_WORLD.n):
            assert np.allclose(gate.limited(i, u[i]), u[i], atol=1e-9)


EXAMPLE_UPLINK = [VALID[schemas.ROBOT_STATE], VALID[schemas.NOMINAL], VALID[schemas.BEACON]]


@CASES
@given(st.lists(st.one_of(MESSAGES[schemas.ROBOT_STATE], MESSAGES[schemas.NOMINAL], MESSAGES[schemas.BEACON],
                          MESSAGES[schemas.BUNDLE], MESSAGES[schemas.COMMAND]), min_size=1, max_size=10))
@example(EXAMPLE_UPLINK)
def test_the_channel_takes_any_accepted_message(msgs):
    decoder = schemas.Decoder.for_world(WORLD)
    channel = LockstepChannel(WORLD)
    key_of = {schemas.ROBOT_STATE: keys.state, schemas.NOMINAL: keys.nominal, schemas.COMMAND: keys.cmd,
              schemas.BEACON: keys.beacon}
    for msg in msgs:
        out = accepted(decoder, msg, msg["schema"])
        if out is None:
            continue
        rid = out["header"]["robot"]
        key = keys.bundle(rid, str(out["peer"])) if out["schema"] == schemas.BUNDLE else key_of[out["schema"]](rid)
        channel.offer(key, out, schemas.encode(out))
    delivered = []
    offered = {schemas.encode(m) for m in (accepted(decoder, m, m["schema"]) for m in msgs) if m is not None}
    for k in range(3):
        for key, payload in channel.close_up(k, 0.05 * k) + channel.close_down(k, 0.05 * k):
            kind = keys.kind(key)[0]  # what the channel delivers decodes (Rejected fails the test), on its
            schemas.check_kind(kind, decoder.decode(payload))  # kind of key, and is what was offered
            assert kind in ("tick", "mesh") or payload in offered, key
            delivered.append(kind)
    if msgs == EXAMPLE_UPLINK:
        assert {"state", "nominal", "tick"} <= set(delivered), delivered


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(st.one_of(*MESSAGES.values()), min_size=1, max_size=12))
def test_metrics_are_computed_from_a_trace_of_any_accepted_messages(tmp_path_factory, msgs):
    from distrecon.analysis.metrics import compute_metrics
    from distrecon.protocol.trace import TraceWriter, meta_message, open_trace

    path = tmp_path_factory.mktemp("trace")
    text = (Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml").read_text()
    with TraceWriter(path / "trace.mcap", IDS, limits=schemas.Limits.for_world(WORLD)) as tw:
        tw.write("meta", meta_message(WORLD, text, overrides={"engine": "kinematic"}))
        for msg in msgs:
            payload = encode(msg)
            if payload is None:
                continue
            rid = msg["header"]["robot"] if isinstance(msg["header"]["robot"], str) else "x"
            topic = {schemas.ROBOT_STATE: keys.state(rid), schemas.COORD_STATUS: keys.status(),
                     schemas.NODE_STATUS: keys.node_status(rid)}.get(msg["schema"], keys.nominal(rid))
            tw.write_raw(topic, payload)
    m = compute_metrics(open_trace(path))
    assert m["windows_judged"] <= m["windows_satisfied"] + m["windows_judged"]


# --- the channel's batches (schemas.encode_batch / decode_batch) ------------------------------
BATCH_ITEMS = st.lists(st.tuples(st.text(max_size=40), st.binary(max_size=200)), max_size=30)


@given(BATCH_ITEMS)
def test_a_batch_gives_back_its_items_in_order(items):
    assert schemas.decode_batch(schemas.encode_batch(items)) == items


@given(st.one_of(st.binary(max_size=300),
                 st.builds(lambda obj: msgpack.packb(obj, use_bin_type=True),
                           st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.text(max_size=20),
                                                  st.binary(max_size=20), st.floats()),
                                        lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                                st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                                        max_leaves=20)),
                 st.builds(lambda items: msgpack.packb({"schema": schemas.BATCH, "items": items}, use_bin_type=True),
                           st.lists(st.lists(st.one_of(st.text(max_size=5), st.binary(max_size=5), st.integers(-2**63, 2**63 - 1)),
                                             max_size=3), max_size=5))))
def test_a_batch_decoder_takes_any_bytes_and_refuses_all_but_batches(raw):
    """Anything on the batch key is either a list of (str, bytes) items within the bounds or
    refused with a reason: never another exception, never an item of another type."""
    try:
        items = schemas.decode_batch(raw)
    except schemas.Rejected as exc:
        assert exc.reason in ("malformed", "oversized")
        return
    assert len(items) <= schemas.BATCH_MAX_ITEMS
    assert all(isinstance(k, str) and len(k) <= schemas.BATCH_MAX_KEY and isinstance(p, bytes) for k, p in items)


def test_a_batch_beyond_its_bounds_is_refused():
    with pytest.raises(schemas.Rejected, match="oversized"):
        schemas.decode_batch(b"\0" * (schemas.BATCH_MAX_BYTES + 1))
    with pytest.raises(schemas.Rejected, match="malformed"):
        schemas.decode_batch(schemas.encode_batch([("k" * (schemas.BATCH_MAX_KEY + 1), b"")]))


# --- the QP's validation: the quick whole-array checks never pass what the named checks refuse
@given(st.integers(0, 11), st.sampled_from([np.nan, np.inf, -np.inf, -1.0, 1e300]), st.integers(0, 10_000),
       st.integers(-3, 10))
@settings(max_examples=300, deadline=None)
def test_the_quick_qp_validation_passes_only_what_every_named_check_passes(which, value, where, code):
    from distrecon.control import barriers
    from distrecon.control.qp import QPError, build_qp, cbf_rows

    p = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.5]])
    pairs = np.array([[0, 1], [0, 2], [1, 2]])
    rows = [cbf_rows("safety", pairs, barriers.safety_grad(p, pairs), np.array([0.5, 0.2, 0.1]))]
    prob = build_qp(np.zeros((3, 2)), rows, np.full(6, -1.0), np.full(6, 1.0), 1e4)
    fields = ["p_diag", "q", "g_val", "h_l", "h_u", "x_l", "x_u", "g_row", "g_col", "row_code", "row_code", "g_row"]
    arr = getattr(prob, fields[which]).copy()
    if len(arr):
        if arr.dtype.kind in "iu":
            arr[where % len(arr)] = code * 100 if which == 11 else code
        else:
            arr[where % len(arr)] = value
        setattr(prob, fields[which], arr)
    try:
        prob._check_each()
    except QPError:
        assert not prob._plainly_valid()
