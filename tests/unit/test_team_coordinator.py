"""The coordinator takes a TeamState and a TeamNominal (protocol/team.py) as it takes the same
robots' RobotStates and Nominals one by one, and a core with team commands says in one
TeamCommand what it says in per-robot Commands (issue 33). Node logic over a MemoryBus."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from distrecon.cores.coordinator import CoordinatorCore
from distrecon.cores.world import CommandGate
from distrecon.nodes.base import Clock
from distrecon.nodes.coordinator import CoordinatorNode
from distrecon.protocol import keys, schemas, team
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
WORLD = load_world(ROOT / "worlds" / "patrol5.toml")
WORLD = dataclasses.replace(WORLD, runtime=dataclasses.replace(WORLD.runtime, aux="direct"))
CORE_FIELDS = ("poses", "state_seq", "state_stamp", "applied", "_down_seen", "u_nom", "nominal_seq", "nominal_stamp")


def feeds(ticks: int, seed: int = 3):
    """Per tick k: (the per-robot states, the TeamState, the nominals of robots 0..n-2, their
    TeamNominal), from a gate that took some commands (heard, applied, a stopped robot)."""
    rng = np.random.default_rng(seed)
    gate = CommandGate(WORLD)
    starts = np.array([r.start for r in WORLD.robots], float)
    out = []
    for k in range(ticks):
        t = k * WORLD.control.dt
        for i, r in enumerate(WORLD.ids):
            if k and i != 2:  # robot 2 never hears a command
                gate.offer(schemas.command(r, k - 1, t, WORLD.robots[i].dynamics, [0.1, 0.0], k - 1,
                                           valid_until=t + 1.0), t)
        poses = starts + rng.normal(0.0, 0.01, starts.shape)
        twists = rng.normal(0.0, 0.05, starts.shape)
        states = [(keys.state(r), gate.robot_state(i, k, t, poses[i].tolist(), twists[i].tolist()))
                  for i, r in enumerate(WORLD.ids)]
        whole = team.team_state(k, t, poses, twists, [gate.applied(i) for i in range(WORLD.n)],
                                [gate.heard(i) for i in range(WORLD.n)], gate.on_local)
        robots = list(range(WORLD.n - 1))
        u, target = rng.normal(0.0, 0.2, (len(robots), 2)), rng.normal(0.0, 3.0, (len(robots), 2))
        nominals = [(keys.nominal(WORLD.ids[i]), schemas.nominal(WORLD.ids[i], k, t, u[j], target[j]))
                    for j, i in enumerate(robots)]
        together = team.team_nominal(robots, WORLD.ids, [k] * len(robots), [t] * len(robots), u, target)
        out.append((states, whole, nominals, together))
    return out


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_team_state_and_nominal_are_taken_as_their_robots_messages(clock):
    one, whole = (CoordinatorNode(WORLD, MemoryBus(MemoryHub()), Clock(clock)) for _ in range(2))
    for node in (one, whole):
        node.epoch = node.core.instance = 1.7e9  # realtime: the run's clock is known
        node.core.sent_stamp.update({k: k * WORLD.control.dt for k in range(12)})  # downlink delays measured
    for k, (states, team_state, nominals, team_nominal) in enumerate(feeds(10)):
        for node in (one, whole):
            node.core.tick = k - 1  # lockstep: the next tick's states are in the run's bound
        for key, msg in states + nominals:
            one.on_message(key, schemas.encode(msg))
        whole.on_message(keys.team_state(), schemas.encode(team_state))
        whole.on_message(keys.team_nominal(WORLD.ids[0]), schemas.encode(team_nominal))
        for name in CORE_FIELDS:
            assert np.array_equal(getattr(one.core, name), getattr(whole.core, name)), (k, name)
        assert np.array_equal(one.core.down.median(np.zeros(WORLD.n)), whole.core.down.median(np.zeros(WORLD.n)))
    assert one.counters == whole.counters


def test_an_old_or_ahead_team_state_is_refused_robot_by_robot_as_its_states():
    one, whole = (CoordinatorNode(WORLD, MemoryBus(MemoryHub()), Clock("lockstep")) for _ in range(2))
    fed = feeds(6)
    for node in (one, whole):
        node.core.tick = 3
    for k in (4, 2, 5, 1):  # 5 is beyond the bound of tick 3 + lead: refused; 2 and 1: older than 4
        states, team_state = fed[k][0], fed[k][1]
        for key, msg in states:
            one.on_message(key, schemas.encode(msg))
        whole.on_message(keys.team_state(), schemas.encode(team_state))
    assert one.counters == whole.counters and one.counters["rejected.old_state"] == 2 * WORLD.n
    for name in CORE_FIELDS:
        assert np.array_equal(getattr(one.core, name), getattr(whole.core, name)), name


def test_a_team_command_stands_for_the_cores_per_robot_commands():
    per, whole = CoordinatorCore(WORLD), CoordinatorCore(WORLD, team_commands=True)
    states, _, nominals, _ = feeds(1)[0]
    for core in (per, whole):
        for _, msg in states:
            core.on_state(msg, 0.0)
        for _, msg in nominals:
            core.on_nominal(msg, 0.0)
    n = WORLD.n
    a = per.step(0, 0.0, np.zeros(n), np.zeros(n, bool))
    b = whole.step(0, 0.0, np.zeros(n), np.zeros(n, bool))
    (key, msg), rest = b[0], b[1:]
    assert key == keys.team_cmd() and [m for m in a if m[0].endswith("/cmd")] == team.rows(
        "team_cmd", schemas.Decoder.for_world(WORLD).decode(schemas.encode(msg)), WORLD.ids)
    untimed = [(k, {**m, "qp": {f: v for f, v in m["qp"].items() if not f.endswith("_ms")}}) for k, m in rest]
    assert [(k, {**m, "qp": {f: v for f, v in m["qp"].items() if not f.endswith("_ms")}})
            for k, m in a if not k.endswith("/cmd")] == untimed  # the status, its solver's times aside


N = WORLD.n
TICK = st.integers(-1, 3000)
STAMP = st.floats(-1e5, 1e5, allow_nan=False)
SINCE = st.tuples(TICK, STAMP)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), clock=st.sampled_from(["lockstep", "realtime"]), known_clock=st.booleans())
def test_any_valid_team_state_is_taken_as_its_rows_would_be(data, clock, known_clock):
    """Arbitrary decoder-valid TeamStates (ticks, stamps and heard/applied pairs anywhere in their
    bounds, out of order, ahead of the clock): never a crash, and the coordinator ends exactly as
    one given each TeamState's rows as RobotStates (team.rows), tick for tick."""
    one, whole = (CoordinatorNode(WORLD, MemoryBus(MemoryHub()), Clock(clock)) for _ in range(2))
    run_time = data.draw(st.floats(0.0, 100.0), label="run time") if known_clock else None
    tick = data.draw(st.integers(-1, 50), label="tick")
    for node in (one, whole):
        node.epoch = node.core.instance = None if run_time is None else 1.7e9
        if clock == "realtime":  # the run's clock, the same for both whenever they judge
            node._run_time = lambda: run_time
        node.core.sent_stamp.update({k: 0.05 * k for k in range(0, 3000, 7)})
        node.core.tick = tick
    for _ in range(data.draw(st.integers(1, 4), label="messages")):
        seq, stamp = data.draw(st.integers(0, 3000)), data.draw(STAMP)
        pairs = [data.draw(st.lists(SINCE, min_size=N, max_size=N)) for _ in range(2)]
        poses = np.array(data.draw(st.lists(st.tuples(*[st.floats(-100, 100)] * 3), min_size=N, max_size=N)))
        msg = team.team_state(seq, stamp, poses, np.zeros((N, 3)), pairs[0], pairs[1])
        payload = schemas.encode(msg)
        whole.on_message(keys.team_state(), payload)
        for key, row in team.rows("team_state", schemas.Decoder.for_world(WORLD).decode(payload), WORLD.ids):
            one.on_message(key, schemas.encode(row))
    for name in CORE_FIELDS:
        assert np.array_equal(getattr(one.core, name), getattr(whole.core, name)), name
    assert not any(k.startswith("handler_error") for k in whole.counters)
    assert {k: v for k, v in one.counters.items()} == {k: v for k, v in whole.counters.items()}
