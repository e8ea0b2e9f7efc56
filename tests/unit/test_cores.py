"""The sans-IO cores, each driven directly: messages in, messages out, no processes.

Delay prediction (coordinator), Gilbert-Elliott loss and latency (links, channel), the watchdog
(world gate), store-and-forward (exchange) and the agent's answers, pinned one by one.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from distrecon.control.unicycle import advance_team
from distrecon.cores.agent import AgentCore
from distrecon.cores.channel import LockstepChannel
from distrecon.cores.coordinator import CoordinatorCore
from distrecon.cores.exchange import DataStore, Exchanger
from distrecon.cores.links import Link
from distrecon.cores.world import CommandGate
from distrecon.engines.kinematic import KinematicWorld
from distrecon.protocol import keys, schemas
from distrecon.world.load import load_world
from distrecon.world.model import Burst, DataConfig, LinkConfig

WORLDS = Path(__file__).resolve().parents[2] / "worlds"


@pytest.fixture(scope="module")
def patrol5():
    return load_world(WORLDS / "patrol5.toml", overrides={"engine": "kinematic"})


# --- coordinator: delay prediction -------------------------------------------------------------

def test_a_delayed_state_is_predicted_through_the_commands_already_sent(patrol5):
    """A state a ticks old, advanced through the commands of ticks s - a .. k - 1, is where the
    exact kinematic world puts the robot when tick k's command acts."""
    world, dt = patrol5, patrol5.control.dt
    core = CoordinatorCore(world)
    sim = KinematicWorld(world)
    rng = np.random.default_rng(3)
    commands = {}
    for tick in range(12):
        commands[tick] = np.column_stack([rng.uniform(0, 0.8, world.n), rng.uniform(-1, 1, world.n)])
        core.sent[tick] = commands[tick]
    s, a = 8, 4  # the state of tick 8 arrives at tick 12: 4 ticks old; its robot runs 4 - 12 meanwhile
    for tick in range(s - a):
        sim.step(commands[tick], dt)
    sim_start = sim.poses.copy()  # tick s - a: what the robot is at when ...
    for i, rid in enumerate(world.ids):
        core.on_state(schemas.robot_state(rid, s, s * dt, sim_start[i], [0, 0, 0]), received=0.0)
    for tick in range(s - a, s + a):
        sim.step(commands[tick], dt)
    np.testing.assert_allclose(core.predict(s + a), sim.poses, atol=1e-12)


def test_prediction_leaves_fresh_and_unseen_robots_alone(patrol5):
    core = CoordinatorCore(patrol5)
    core.sent[0] = np.ones((patrol5.n, 2))
    assert np.array_equal(core.predict(0), core.poses)  # nothing received: the start poses
    core.on_state(schemas.robot_state("r1", 5, 0.25, [1.0, 1.0, 0.0], [0, 0, 0]), received=0.0)
    np.testing.assert_array_equal(core.predict(5)[0], [1.0, 1.0, 0.0])  # a state of this very tick


def test_older_states_and_nominals_do_not_replace_newer_ones(patrol5):
    core = CoordinatorCore(patrol5)
    assert core.on_state(schemas.robot_state("r2", 7, 0.35, [0.5, 0.5, 0.0], [0, 0, 0]), received=1.0)
    assert not core.on_state(schemas.robot_state("r2", 6, 0.30, [9.0, 9.0, 0.0], [0, 0, 0]), received=1.1)
    np.testing.assert_array_equal(core.poses[1], [0.5, 0.5, 0.0])


def test_a_tick_answers_every_robot_and_the_status_last(patrol5):
    core = CoordinatorCore(patrol5)
    out = core.step(0, 0.0, np.zeros(patrol5.n), np.zeros(patrol5.n, bool))
    assert [k for k, _ in out] == [keys.cmd(r) for r in patrol5.ids] + [keys.status()]
    assert all(np.all(np.isfinite(m["v"])) for _, m in out[:-1])


def _states_aged(core, world, k: int, t: float, age: float) -> tuple[np.ndarray, np.ndarray]:
    """Every robot's state of tick k arriving `age` s old at run time t; (stale_age, missing)."""
    for r in world.robots:
        core.on_state(schemas.robot_state(r.id, k, t - age, [*r.start[:2], 0.0], [0, 0, 0]), received=t)
    return core.stale_and_missing(*core.ages_by_stamp(t))


def test_a_backlog_does_not_make_seconds_old_states_the_links_usual(patrol5):
    """The first states after a long backlog are seconds old: taken as the link's usual age
    (the median of one sample), they kept the robot fresh as long as its states stayed that
    old. A prior of the nominal delay holds the usual age until a link is slow for longer than
    a burst, and it never exceeds the nominal delay + state_timeout."""
    core = CoordinatorCore(patrol5)  # a perfect uplink: nominal delay 0
    stale, _ = _states_aged(core, patrol5, 10, 10.0, 3.0)
    assert np.all(stale > 0)  # 3 s old on a link whose states are not: stale at once
    np.testing.assert_allclose(core.usual_link_age(), 0.0)
    for k in range(11, 111):  # a backlog for 5 s of states: still no normal
        stale, _ = _states_aged(core, patrol5, k, 10.0 + 0.05 * (k - 10), 3.0)
    assert np.all(stale > 0)
    np.testing.assert_allclose(core.usual_link_age(), patrol5.runtime.state_timeout)


def test_a_link_slower_than_nominal_becomes_usual_after_more_states_than_a_burst(patrol5):
    core = CoordinatorCore(patrol5)
    for k in range(40):  # 0.3 s old, 40 states in a row: the link is slow, not silent
        _states_aged(core, patrol5, k, 0.05 * k + 1.0, 0.3)
    np.testing.assert_allclose(core.usual_link_age(), 0.3)
    stale, _ = _states_aged(core, patrol5, 40, 4.0, 0.7)  # 0.7 < state_timeout 0.5 + 0.3
    assert not np.any(stale)


def test_the_links_usual_age_starts_at_the_worlds_nominal_uplink_delay(patrol5):
    import dataclasses

    from distrecon.world.model import ChannelConfig

    slow = dataclasses.replace(patrol5, channel=ChannelConfig(uplink=LinkConfig(latency=0.5)))
    core = CoordinatorCore(slow)
    np.testing.assert_allclose(core.usual_link_age(), 0.5)
    stale, _ = _states_aged(core, slow, 3, 3.0, 0.8)  # a 500 ms link's first state: slow, not stale
    assert not np.any(stale)


def test_a_state_stamped_ahead_of_the_runs_clock_plans_with_no_negative_horizon_or_margin(patrol5):
    """A host whose clock is ahead stamps its states in the run's future: the prediction
    horizon was then negative, the margin too, and the controller refused the tick (the
    realtime coordinator died of a ValueError)."""
    core = CoordinatorCore(patrol5)
    for r in patrol5.robots:
        core.on_state(schemas.robot_state(r.id, 20, 11.0, [*r.start[:2], 0.0], [0, 0, 0]), received=0.0)
    plan = core.plan_realtime(10.0)
    assert np.all(plan.horizon >= 0.0) and np.all(plan.margin >= 0.0)
    out = core.step(20, 10.0, np.zeros(patrol5.n), np.zeros(patrol5.n, bool), plan=plan)
    assert len(out) == patrol5.n + 1


# --- links: loss, bursts, delay -----------------------------------------------------------------

def test_gilbert_elliott_loss_is_bursty_with_the_chains_stationary_rate():
    """Loss in the bad state only: the loss rate is p_gb / (p_gb + p_bg) and a loss run lasts
    1 / p_bg messages on average (geometric), far longer than independent loss at that rate."""
    p_gb, p_bg = 0.02, 0.2
    link = Link(LinkConfig(burst=Burst(p_good_to_bad=p_gb, p_bad_to_good=p_bg, loss_good=0.0, loss_bad=1.0)),
                np.random.default_rng(7), queue_limit=10**9)
    lost = np.array([not link.transmit(0.0, 100).deliveries for _ in range(200_000)])
    assert lost.mean() == pytest.approx(p_gb / (p_gb + p_bg), rel=0.05)
    starts = np.flatnonzero(lost[1:] & ~lost[:-1]) + 1
    ends = np.flatnonzero(~lost[1:] & lost[:-1]) + 1
    runs = ends[ends > starts[0]][:len(starts) - 1] - starts[:len(starts) - 1]
    assert runs.mean() == pytest.approx(1 / p_bg, rel=0.1)


def test_latency_jitter_and_bandwidth_shape_the_delivery_time():
    link = Link(LinkConfig(latency=0.2, jitter=0.05), np.random.default_rng(1), queue_limit=10**9)
    due = np.array([link.transmit(10.0, 100).deliveries[0] for _ in range(5000)]) - 10.0
    assert 0.15 <= due.min() and due.max() <= 0.25 and due.mean() == pytest.approx(0.2, abs=0.005)
    slow = Link(LinkConfig(bandwidth=1000.0), np.random.default_rng(1), queue_limit=10**9)
    assert [slow.transmit(0.0, 500).deliveries[0] for _ in range(3)] == pytest.approx([0.5, 1.0, 1.5])
    tiny = Link(LinkConfig(bandwidth=1000.0), np.random.default_rng(1), queue_limit=600)
    fates = [tiny.transmit(0.0, 500) for _ in range(4)]
    assert [f.dropped for f in fates] == [None, None, "queue", "queue"]


def test_the_lockstep_channel_delivers_a_state_when_its_latency_has_passed(patrol5):
    from dataclasses import replace

    world = replace(patrol5, channel=replace(patrol5.channel, uplink=LinkConfig(latency=0.1)))
    ch, dt = LockstepChannel(world), world.control.dt
    msg = schemas.robot_state("r1", 0, 0.0, [0.0, 0.0, 0.0], [0, 0, 0])
    assert ch.offer(keys.state("r1"), msg, schemas.encode(msg))
    assert not ch.offer(keys.state("r1"), msg, schemas.encode(msg))  # a repeated tick is carried once
    delivered = {k: [key for key, _ in ch.close_up(k, k * dt) if not key.endswith("/tick")] for k in range(3)}
    assert delivered == {0: [], 1: [], 2: [keys.delivered(keys.state("r1"))]}  # 100 ms = 2 ticks


def test_a_beacon_reaches_only_the_robots_in_range(patrol5):
    """The mesh offers a beacon to every robot within R_c of its sender (the boundary
    included) and to no other: not one just beyond, not one not heard of yet."""
    ch, r = LockstepChannel(patrol5), patrol5.comm_range
    for rid, x in (("r1", 0.0), ("r2", 0.5 * r), ("r3", r), ("r4", -1.01 * r)):
        msg = schemas.robot_state(rid, 0, 0.0, [x, 0.0, 0.0], [0, 0, 0])
        assert ch.offer(keys.state(rid), msg, schemas.encode(msg))
    for rid in ("r1", "r4", "r5"):
        beacon = schemas.beacon(rid, 0, 0.0, [0] * patrol5.n)
        ch.offer(keys.beacon(rid), beacon, schemas.encode(beacon))
    dt = patrol5.control.dt

    def mesh_deliveries(k):  # the mesh's serialisation delays a delivery to the next close
        return {key for tick in (k, k + 1) for key, _ in ch.close_up(tick, tick * dt) if "/mesh/" in key}

    assert mesh_deliveries(0) == {keys.mesh_inbox("r2", "r1"), keys.mesh_inbox("r3", "r1")}
    moved = schemas.robot_state("r4", 2, 2 * dt, [-0.99 * r, 0.0, 0.0], [0, 0, 0])  # now in range of r1
    ch.offer(keys.state("r4"), moved, schemas.encode(moved))
    beacon = schemas.beacon("r4", 2, 2 * dt, [0] * patrol5.n)
    ch.offer(keys.beacon("r4"), beacon, schemas.encode(beacon))
    assert mesh_deliveries(2) == {keys.mesh_inbox("r1", "r4")}


# --- world gate: the watchdog ------------------------------------------------------------------

def test_the_watchdog_stops_a_robot_once_its_last_command_is_too_old(patrol5):
    gate = CommandGate(patrol5)
    timeout = patrol5.runtime.cmd_timeout
    cmd = schemas.command("r1", 0, 0.0, "unicycle", [0.5, 0.1], 0)
    assert gate.offer(cmd, now=10.0) == 0
    assert gate.commands(10.0 + timeout)[0].tolist() == [0.5, 0.1]
    assert gate.commands(10.0 + timeout + 0.01)[0].tolist() == [0.0, 0.0]
    gate.commands(11.0 + timeout)
    assert gate.counters["watchdog_stops"] == 1  # once per episode


def test_the_gate_refuses_reordered_commands_and_the_wrong_mode(patrol5):
    gate = CommandGate(patrol5)
    assert gate.offer(schemas.command("r2", 5, 0.25, "unicycle", [0.3, 0.0], 5), now=0.0) == 1
    assert gate.offer(schemas.command("r2", 4, 0.20, "unicycle", [0.9, 0.0], 4), now=0.0) is None
    assert gate.offer(schemas.command("r2", 6, 0.30, "single_integrator", [0.9, 0.0], 6), now=0.0) is None
    assert gate.counters["rejected.reordered"] == 1 and gate.counters["rejected.wrong_mode"] == 1
    assert gate.commands(0.0)[1].tolist() == [0.3, 0.0]


# --- exchange: store and forward ---------------------------------------------------------------

def _meet(a: Exchanger, ia: int, b: Exchanger, ib: int, ticks: range, dt: float) -> None:
    """a and b in contact for `ticks`: beacons both ways, bundles delivered the next tick."""
    in_flight: list = []
    for k in ticks:
        for items, to in in_flight:
            to.on_items(items)
        in_flight = []
        counts_a, sends_a, _ = a.tick(k, k * dt)
        counts_b, sends_b, _ = b.tick(k, k * dt)
        b.on_beacon(ia, counts_a, k)
        a.on_beacon(ib, counts_b, k)
        in_flight += [(items, b) for peer, items in sends_a.items() if peer == ib]
        in_flight += [(items, a) for peer, items in sends_b.items() if peer == ia]


def test_data_crosses_the_team_by_store_and_forward():
    """r1 meets r2, later r2 meets r3: r3 ends up with r1's items without ever meeting r1."""
    cfg, dt = DataConfig(item_size=1000, item_period=1.0, mesh_bandwidth=1e6), 0.05
    ex = [Exchanger(DataStore(3, i, cfg), dt) for i in range(3)]
    _meet(ex[0], 0, ex[1], 1, range(0, 100), dt)  # t < 5 s: r1 has made its items of 1, 2, 3, 4 s
    assert ex[0].store.counts[0] == 4 and ex[1].store.counts[0] == 4
    _meet(ex[1], 1, ex[2], 2, range(200, 260), dt)
    assert ex[2].store.counts[0] == 4 and ex[0].store.counts[2] == 0


def test_a_holding_is_always_a_prefix():
    store = DataStore(2, 1, DataConfig(item_size=10, item_period=1.0))
    assert store.receive([(0, 1, 2.0)]) == 0  # item 1 without item 0: a hole, refused
    assert store.receive([(0, 0, 1.0), (0, 1, 2.0)]) == 2 and store.counts.tolist() == [2, 0]


# --- agent ---------------------------------------------------------------------------------------

def test_the_agent_answers_a_repeated_tick_with_the_same_messages_nominal_last(patrol5):
    agent = AgentCore(patrol5, "r3")
    state = schemas.robot_state("r3", 4, 0.2, list(patrol5.robots[2].start), [0, 0, 0])
    first = agent.step(state)
    assert first[-1][0] == keys.nominal("r3") and agent.step(state) == first
    assert agent.step(schemas.robot_state("r3", patrol5.ticks, patrol5.duration, [0, 0, 0], [0, 0, 0])) == []
    u = first[-1][1]["u"]
    assert math.hypot(*u) <= patrol5.robots[2].patrol_speed + 1e-9


def test_team_kinematics_single_integrators_move_straight():
    poses = np.array([[0.0, 0.0, 0.3], [1.0, 1.0, 0.0]])
    out, vel = advance_team(poses, np.array([[1.0, -2.0], [1.0, 0.0]]), 0.5, [False, True])
    np.testing.assert_allclose(out[0], [0.5, -1.0, 0.3])
    np.testing.assert_allclose(out[1], [1.5, 1.0, 0.0])
    np.testing.assert_allclose(vel, [[1.0, -2.0, 0.0], [1.0, 0.0, 0.0]])


# --- who may do what (issue: a compromised robot cannot end, steer or spoof the fleet) ----------

def test_the_gate_refuses_commands_of_another_run_instance(patrol5):
    gate = CommandGate(patrol5)
    gate.instance = 1_765_000_000.0  # this run's epoch
    other = schemas.command("r1", 3, 0.1, "unicycle", [0.3, 0.0], 3, instance=1_764_000_000.0)
    ours = schemas.command("r1", 4, 0.2, "unicycle", [0.3, 0.0], 4, instance=1_765_000_000.0)
    assert gate.offer(other, 0.0) is None and gate.counters["rejected.other_instance"] == 1
    assert gate.offer(ours, 0.0) == 0


def test_only_the_runs_owner_can_end_it_and_roles_are_not_robots(patrol5):
    from distrecon.nodes.base import Node
    from distrecon.transport.bus import MemoryBus, MemoryHub

    node = Node(patrol5, MemoryBus(MemoryHub()), "coordinator")
    end = lambda sender: schemas.encode(schemas.run_end(1, 1.0, 10, sender=sender))  # noqa: E731
    for owner in ("world", "recorder"):  # the run's owners: their end is taken, as sent
        taken = node.decode(keys.run_end(), end(owner), schemas.RUN_END)
        assert taken["header"] == {"robot": owner, "seq": 1, "stamp": 1.0} and taken["ticks"] == 10
    assert node.decode(keys.run_end(), end("r1"), schemas.RUN_END) is None  # a robot cannot end the run
    assert node.counters["rejected.not_owner"] == 1
    state = schemas.encode(schemas.robot_state("r1", 1, 0.0, [0, 0, 0], [0, 0, 0]))
    assert node.decode(keys.state("world"), state, schemas.ROBOT_STATE) is None  # robot/world/state
    assert node.decode(keys.bundle("r1", "ghost"), state, None) is None
    assert node.counters["rejected.unknown_robot"] == 2


def test_a_second_coordinator_for_a_live_run_refuses_to_start(patrol5):
    from distrecon.nodes.base import Clock
    from distrecon.nodes.coordinator import CoordinatorNode
    from distrecon.transport.bus import MemoryBus, MemoryHub

    hub = MemoryHub()
    MemoryBus(hub).token(keys.alive("coordinator"))  # the first one, alive
    second = CoordinatorNode(patrol5, MemoryBus(hub), Clock())
    assert second.run() == 1 and second.counters["rival_refused"] == 1
