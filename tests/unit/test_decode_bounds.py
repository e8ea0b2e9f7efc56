"""A big payload on an allowed key costs no tick (issue 36): the nodes' decode entry point
(Node.decode, what a subscriber's message reaches through the node's on_message) refuses by size
and shape before building the message, and counts it.

Payload sizes and list lengths are drawn up to and beyond the decoder's bounds and sent through
the coordinator's real handler. The work is checked by what the decoder is given, not by time:
a payload over its kind's byte bound reaches no decoder at all; one within it reaches the typed
decoder (which refuses a list over its bound at its length) and is built as a dict only if valid.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from distrecon.nodes.base import Clock
from distrecon.nodes.coordinator import CoordinatorNode
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

WORLD = load_world(Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml", overrides={"engine": "kinematic"})
CASES = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                         HealthCheck.function_scoped_fixture])
names = st.text(min_size=1, max_size=70)  # peer names: the bound is 64 characters


class Spy:
    """Stands in for one of the decoder's msgspec decoders: records the length of every payload
    it is given, then decodes it."""

    def __init__(self, inner):
        self.inner, self.given = inner, []

    def decode(self, raw):
        self.given.append(len(raw))
        return self.inner.decode(raw)


@pytest.fixture(scope="module")
def node():
    return CoordinatorNode(WORLD, MemoryBus(MemoryHub()), Clock("realtime"))


def spied(node, schema):
    typed, built = Spy(node.decoder._typed[schema]), Spy(node.decoder._unpack)
    node.decoder._typed[schema], node.decoder._unpack = typed, built
    return typed, built


def unspy(node, schema, typed, built):
    node.decoder._typed[schema], node.decoder._unpack = typed.inner, built.inner


def rejected(node) -> int:
    return sum(v for k, v in node.counters.items() if k.startswith("rejected."))


def sent(node, key, schema, payload) -> tuple[bool, Spy, Spy]:
    """Whether the node took `payload` on `key`, and what its decoders were given."""
    before = rejected(node)
    typed, built = spied(node, schema)
    try:
        node.on_message(key, payload)
    finally:
        unspy(node, schema, typed, built)
    assert rejected(node) - before in (0, 1)  # refused once and counted, or taken
    return rejected(node) == before, typed, built


def check_work(node, schema, payload, took, typed, built):
    bound = node.decoder.max_bytes[schema]
    if len(payload) > bound:
        assert not took and not typed.given and not built.given  # refused by its length, unread
    assert all(n <= bound for n in typed.given + built.given)
    if not took:
        assert not built.given  # a refused message is never built


@CASES
@given(peers=st.lists(st.tuples(names, st.booleans()), max_size=40), pad=st.integers(0, 3))
def test_an_exchange_of_any_length_is_refused_before_it_is_built_or_taken_within_bounds(node, peers, pad):
    """Exchange peers up to 8x the team (the bound: one per robot), names past 64 characters,
    and payloads inflated (repeated peer lists) up to and past MAX_PAYLOAD."""
    msg = schemas.exchange("r1", 1, 0.1, dict(peers))
    if pad:
        msg["peers"] = msg["peers"] * (20_000 * pad)  # up to ~4-20 MB: past the kind's bound and MAX_PAYLOAD
    payload = schemas.encode(msg)
    took, typed, built = sent(node, keys.exchange("r1"), schemas.EXCHANGE, payload)
    check_work(node, schemas.EXCHANGE, payload, took, typed, built)
    within = len(msg["peers"]) <= WORLD.n and all(len(p["peer"]) <= 64 for p in msg["peers"])
    assert took == within, (len(msg["peers"]), len(payload))


@CASES
@given(n=st.integers(0, 4 * WORLD.n), extra=st.integers(0, 3), robot=st.sampled_from(WORLD.ids))
def test_a_state_or_nominal_of_any_shape_is_refused_before_it_is_built(node, n, extra, robot):
    """Vectors of any length (a pose has 3 numbers, u and target 2) and fields no schema names."""
    state = schemas.robot_state(robot, 1, 0.05, [0.0] * 3, [0.0] * 3)
    state["pose"] = [1.0] * n
    nominal = schemas.nominal(robot, 1, 0.05, [0.0, 0.0], [0.0, 0.0])
    nominal["u"] = [0.5] * n
    for i in range(extra):
        nominal[f"x{i}"] = [0.0] * 1000
    for key, schema, msg, valid in ((keys.state(robot), schemas.ROBOT_STATE, state, n == 3),
                                    (keys.nominal(robot), schemas.NOMINAL, nominal, n == 2 and not extra)):
        payload = schemas.encode(msg)
        took, typed, built = sent(node, key, schema, payload)
        check_work(node, schema, payload, took, typed, built)
        assert took == valid


@CASES
@given(peers=st.lists(st.text(max_size=64), min_size=WORLD.n, max_size=WORLD.n),
       robot=st.text(max_size=64), stamp=st.floats(-1e300, 1e300), seq=st.integers(0, 2**62))
def test_the_byte_bound_never_refuses_a_message_the_types_accept(peers, robot, stamp, seq):
    """The most a valid message can take (any characters, the longest names, the largest
    numbers) is within its kind's max_bytes: the bound refuses only what the types would."""
    decoder = schemas.Decoder.for_world(WORLD)
    msgs = [(schemas.EXCHANGE, schemas.exchange(robot, seq, stamp, {p: True for p in peers})),
            (schemas.ROBOT_STATE, schemas.robot_state(robot, seq, stamp, [stamp] * 3, [stamp] * 3, (seq, stamp),
                                                      (seq, stamp), local=True)),
            (schemas.COMMAND, schemas.command(robot, seq, stamp, "single_integrator", [stamp, stamp], seq,
                                              valid_until=stamp, instance=1.7e9)),
            (schemas.INVENTORY, schemas.inventory(robot, seq, stamp, [seq] * WORLD.n, [stamp] * WORLD.n))]
    for schema, msg in msgs:
        assert len(schemas.encode(msg)) <= decoder.max_bytes[schema]


def test_a_4_mib_exchange_is_counted_as_oversized_and_never_read(node):
    peers = {f"r{i}": True for i in range(185_000)}
    payload = schemas.encode(schemas.exchange("r1", 1, 0.1, peers))
    assert len(payload) <= schemas.MAX_PAYLOAD  # what the old bound let through to a whole decode
    before = node.counters["rejected.oversized"]
    took, typed, built = sent(node, keys.exchange("r1"), schemas.EXCHANGE, payload)
    assert not took and not typed.given and not built.given
    assert node.counters["rejected.oversized"] == before + 1
    assert node.decoder.max_bytes[schemas.EXCHANGE] < 4096  # five robots' peers: a few hundred bytes each
