"""Team messages (protocol/team.py): each stands for exactly the per-robot messages its senders
would have sent (`rows`), through the wire; columns of unequal length, a robot twice or out of
range are refused by the decoder; any decoder-valid team message expands or is refused, never
crashes (Hypothesis)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from distrecon.protocol import keys, schemas, team
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
WORLD = load_world(ROOT / "worlds" / "patrol5.toml")
WORLD = dataclasses.replace(WORLD, runtime=dataclasses.replace(WORLD.runtime, aux="direct"))
DECODER = schemas.Decoder.for_world(WORLD)
N = WORLD.n
FLOAT = st.floats(-50.0, 50.0, allow_nan=False)


def wire(msg: dict) -> dict:
    return DECODER.decode(schemas.encode(msg))


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 10**5), robots=st.lists(st.integers(0, N - 1), min_size=1, max_size=N, unique=True),
       seed=st.integers(0, 2**32 - 1), shard=st.one_of(st.none(), st.integers(0, 3)))
def test_a_team_command_and_nominal_are_their_robots_messages(k, robots, seed, shard):
    rng = np.random.default_rng(seed)
    t = k * 0.05
    v, until = rng.normal(0.0, 0.3, (len(robots), 2)), t + rng.uniform(0.0, 2.0, len(robots))
    modes = [WORLD.robots[i].dynamics for i in robots]
    msg = team.team_command("coordinator", k, t, robots, modes, v, until, instance=1.7e9, shard=shard)
    assert team.rows("team_cmd", wire(msg), WORLD.ids) == [
        (keys.cmd(WORLD.ids[i]), schemas.command(WORLD.ids[i], k, t, modes[j], v[j], k, valid_until=until[j],
                                                 instance=1.7e9, shard=shard)) for j, i in enumerate(robots)]
    seqs = rng.integers(0, 10**5, len(robots)).tolist()
    stamps = rng.uniform(0.0, 100.0, len(robots)).tolist()
    u, target = rng.normal(0.0, 0.3, (len(robots), 2)), rng.normal(0.0, 5.0, (len(robots), 2))
    nom = wire(team.team_nominal(robots, WORLD.ids, seqs, stamps, u, target))
    assert nom["header"]["robot"] == WORLD.ids[robots[0]]
    assert team.rows("team_nominal", nom, WORLD.ids) == [
        (keys.nominal(WORLD.ids[i]), schemas.nominal(WORLD.ids[i], seqs[j], stamps[j], u[j], target[j]))
        for j, i in enumerate(robots)]


def test_a_team_state_is_its_robots_states_and_local_is_sent_only_when_one_is():
    poses, twists = np.arange(3 * N, dtype=float).reshape(N, 3), np.ones((N, 3))
    applied, heard = [(3, 0.1)] * N, [(4, 0.15)] * N
    plain = team.team_state(5, 0.25, poses, twists, applied, heard, np.zeros(N, bool))
    assert "local" not in plain
    local = np.zeros(N, bool)
    local[2] = True
    rows = team.rows("team_state", wire(team.team_state(5, 0.25, poses, twists, applied, heard, local)), WORLD.ids)
    assert rows == [(keys.state(r), schemas.robot_state(r, 5, 0.25, poses[i], twists[i], applied[i], heard[i],
                                                         local=i == 2)) for i, r in enumerate(WORLD.ids)]


@pytest.mark.parametrize("change, reason", [
    (lambda m: m.update(v=m["v"][:-1]), "team_shape"),  # a column shorter than the robots
    (lambda m: m.update(robots=[0, 0]), "team_shape"),  # a robot twice
    (lambda m: m.update(robots=[0, N]), "bad_field"),  # beyond the world's robots
])
def test_a_malformed_team_command_is_refused(change, reason):
    msg = team.team_command("coordinator", 1, 0.05, [0, 1], ["unicycle"] * 2, np.zeros((2, 2)), [1.0, 1.0])
    change(msg)
    with pytest.raises(schemas.Rejected) as exc:
        wire(msg)
    assert exc.value.reason == reason


def test_a_team_state_of_another_team_size_is_refused():
    msg = team.team_state(1, 0.05, np.zeros((N + 1, 3)), np.zeros((N + 1, 3)), [(0, 0.0)] * (N + 1),
                          [(0, 0.0)] * (N + 1))
    with pytest.raises(schemas.Rejected):
        wire(msg)
    any_world = schemas.Decoder(WORLD.ids).decode(schemas.encode(msg))  # a tool's decoder, no team size
    with pytest.raises(schemas.Rejected, match="5"):
        team.rows("team_state", any_world, WORLD.ids)


TEAM_STRUCTS = {kind: schemas._structs(schemas.Limits(n_robots=N, max_list=2 * N))[schema]
                for kind, schema in (("team_state", schemas.TEAM_STATE), ("team_cmd", schemas.TEAM_COMMAND),
                                     ("team_nominal", schemas.TEAM_NOMINAL))}


@settings(max_examples=200, deadline=None)
@given(kind=st.sampled_from(sorted(TEAM_STRUCTS)), data=st.data())
def test_any_decoder_valid_team_message_expands_or_is_refused(kind, data):
    """Hypothesis builds values of the team Structs' own types (msgspec's bounds); what the
    decoder accepts, `rows` expands into valid per-robot messages."""
    raw = data.draw(st.from_type(TEAM_STRUCTS[kind]))
    try:
        payload = msgspec.msgpack.encode(raw)
    except OverflowError:  # an int msgpack cannot carry: never on the wire
        assume(False)
    try:
        msg = DECODER.decode(payload)
        rows = team.rows(kind, msg, WORLD.ids)
    except schemas.Rejected:
        return
    for topic, row in rows:
        assert DECODER.check(row)["header"]["robot"] in WORLD.ids and topic.startswith("robot/")
