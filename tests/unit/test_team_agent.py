"""An agent process's side of team messages (protocol/team.py, issue 33): a TeamState is answered
exactly as its robots' RobotStates would be, and with team on one wake-up's Nominals go out as
one TeamNominal standing for them. Node logic over a MemoryBus (no processes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from distrecon.nodes.agent import AgentNode
from distrecon.nodes.base import Clock
from distrecon.protocol import keys, schemas, team
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

WORLDS = Path(__file__).resolve().parents[2] / "worlds"
HOSTED = ["r2", "r3", "r4"]  # several robots, not all: r1's and r5's rows are not theirs


def _world():
    return load_world(WORLDS / "patrol5.toml", overrides={"engine": "kinematic", "runtime.aux": "direct"})


def _team_state(world, k: int, n: int | None = None) -> dict:
    """Tick k's TeamState of the first n robots (all by default): each at its start, moved a little."""
    n = world.n if n is None else n
    poses = np.array([r.start for r in world.robots[:n]], float) + 0.01 * k
    twists = np.zeros((n, 3))
    since = np.array([[k - 1, (k - 1) * world.control.dt]] * n, float)
    return team.team_state(k, k * world.control.dt, poses, twists, since, since)


def _node(world, hub, team_on=False):
    node = AgentNode(world, MemoryBus(hub), HOSTED, Clock(), team=team_on)
    published = []
    MemoryBus(hub).subscribe("**", lambda key, payload: published.append((key, payload)))
    return node, published


def _per_robot(world, k: int) -> list[tuple[str, bytes]]:
    """The RobotStates tick k's TeamState stands for, encoded, in world order."""
    return [(key, schemas.encode(msg)) for key, msg in team.rows("team_state", _team_state(world, k), world.ids)]


def _drain(node, hub, messages) -> None:
    """One wake-up of the node's loop: `messages` waiting, then the run's end (same drain)."""
    bus = MemoryBus(hub)
    for key, payload in messages:
        bus.publish(key, payload)
    bus.publish(keys.run_end(), schemas.encode(schemas.run_end(1, 0.0, 0)))
    assert node.run() == 0


def _answers(published) -> list[tuple[str, bytes]]:
    """What the agents published in a drain: not the drain's input, nor the node's statuses."""
    return [(k, p) for k, p in published
            if not k.startswith(("run/", "node/", "alive/", keys.team_state())) and keys.kind(k)[0] != "state"]


def test_a_team_state_is_answered_as_its_robot_states():
    world = _world()
    by_robot, sent_robot = _node(world, MemoryHub())
    by_team, sent_team = _node(world, MemoryHub())
    for k in range(4):
        for key, payload in _per_robot(world, k):
            by_robot.on_message(key, payload)
        by_team.on_message(keys.team_state(), schemas.encode(_team_state(world, k)))
    assert sent_team == sent_robot  # the same messages, byte for byte, in the same order
    assert {keys.kind(key)[1] for key, _ in sent_team if keys.kind(key)[0] == "nominal"} == set(HOSTED)
    assert by_team.counters["ticks_answered"] == by_robot.counters["ticks_answered"] == 4 * len(HOSTED)


def test_with_team_on_a_drain_sends_one_team_nominal_standing_for_the_nominals():
    world = _world()
    hub_robot, hub_team = MemoryHub(), MemoryHub()
    by_robot, sent_robot = _node(world, hub_robot)
    by_team, sent_team = _node(world, hub_team, team_on=True)
    for k in range(3):  # ticks 0..2 as before (outside a drain nominals go out one by one)
        for key, payload in _per_robot(world, k):
            by_robot.on_message(key, payload)
        by_team.on_message(keys.team_state(), schemas.encode(_team_state(world, k)))
    del sent_robot[:], sent_team[:]
    _drain(by_robot, hub_robot, _per_robot(world, 3))  # tick 3 with what waits (their beacons) in one drain
    _drain(by_team, hub_team, [(keys.team_state(), schemas.encode(_team_state(world, 3)))])
    sent_robot, sent_team = _answers(sent_robot), _answers(sent_team)
    teams = [(k, p) for k, p in sent_team if keys.kind(k)[0] == "team_nominal"]
    assert len(teams) == 1 and teams[0][0] == keys.team_nominal(HOSTED[0])
    assert not [k for k, _ in sent_team if keys.kind(k)[0] == "nominal"]
    decoder = schemas.Decoder.for_world(world)
    nominals = [(k, decoder.decode(p)) for k, p in sent_robot if keys.kind(k)[0] == "nominal"]
    assert [k for k, _ in nominals] == [keys.nominal(r) for r in HOSTED]
    assert team.rows("team_nominal", decoder.decode(teams[0][1], schemas.TEAM_NOMINAL), world.ids) == nominals
    others = [(k, p) for k, p in sent_robot if keys.kind(k)[0] != "nominal"]
    assert [(k, p) for k, p in sent_team if keys.kind(k)[0] != "team_nominal"] == others  # the rest unchanged


def test_a_robot_answered_twice_in_a_drain_keeps_its_newest_nominal():
    world = _world()
    hub = MemoryHub()
    node, sent = _node(world, hub, team_on=True)
    _drain(node, hub, [(keys.team_state(), schemas.encode(_team_state(world, k))) for k in (0, 1)])
    teams = [p for k, p in sent if keys.kind(k)[0] == "team_nominal"]
    assert len(teams) == 1 and not [k for k, _ in sent if keys.kind(k)[0] == "nominal"]
    msg = schemas.Decoder.for_world(world).decode(teams[0], schemas.TEAM_NOMINAL)
    assert msg["robots"] == [world.index(r) for r in HOSTED] and msg["seq"] == [1, 1, 1]


def test_a_team_state_of_the_wrong_length_is_refused_and_counted():
    world = _world()
    node, sent = _node(world, MemoryHub())
    assert node.on_message(keys.team_state(), schemas.encode(_team_state(world, 0, n=world.n - 1))) is False
    assert sum(v for c, v in node.counters.items() if c.startswith("rejected.")) == 1
    assert sent == [] and node.counters["ticks_answered"] == 0
