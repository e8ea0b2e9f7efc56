"""The local safety layer (control/local.py, cores/agent.py, cores/world.py): its QP's known
answers, the share it takes of each pair's barrier, forward invariance when two cut-off robots
meet, that it never commands what the joint QP's rows refuse on the same information, the gate's
choice between the coordinator's and the agent's command, and the agent core end to end (a
state whose command lapsed -> a LocalCommand; a plan -> a reconnection toward the partner)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from distrecon.control import barriers
from distrecon.control.local import LocalEdge, LocalSafety, Neighbour
from distrecon.control.rows import HALF
from distrecon.cores.agent import AgentCore
from distrecon.cores.world import CommandGate, needs_local
from distrecon.protocol import keys, schemas
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
# single integrators in an open arena: the row algebra is the paper's without the projection
SI = load_world(ROOT / "worlds" / "patrol5.toml", overrides={
    "engine": "kinematic", "local.enabled": True, "robots.*.dynamics": "single_integrator"})
UNI = load_world(ROOT / "worlds" / "patrol5.toml", overrides={"engine": "kinematic", "local.enabled": True})
CENTRE = np.array([0.5 * sum(SI.arena.x), 0.5 * sum(SI.arena.y), 0.0])


def neighbour(point, velocity=(0.0, 0.0), age=0.0, local=False, speed=1.25) -> Neighbour:
    return Neighbour(np.asarray(point, float), np.asarray(velocity, float), age, local, speed)


def test_in_free_space_the_local_command_is_the_nominal():
    layer = LocalSafety(SI, 0)
    step = layer.step(0.0, CENTRE, [0.3, -0.2], [])
    assert not step.fallback and np.allclose(step.u, [0.3, -0.2], atol=1e-6)


@pytest.mark.parametrize("local", [False, True], ids=["central-neighbour", "local-neighbour"])
def test_head_on_the_row_takes_its_share_known_answer(local):
    """p at the centre, a still neighbour 1 m ahead on +x, nominal 1 m/s toward it: the row
    2 d.u >= -share kappa(h) with d = (-1, 0) binds at u_x = share gamma h / 2 (share 1/2 when the
    neighbour runs locally too), h = 1 - r^2, r = R_s widened by 2 a (age + dt)."""
    layer = LocalSafety(SI, 0)
    nb = neighbour(CENTRE[:2] + [1.0, 0.0], local=local, age=0.0)
    step = layer.step(0.0, CENTRE, [1.0, 0.0], [nb])
    r = SI.safe_radius_ctrl + 2.0 * 1.25 * SI.control.dt
    share = HALF if local else 1.0
    expected = share * SI.safety.gamma * (1.0 - r**2) / 2.0
    assert step.u[0] == pytest.approx(expected, abs=1e-6) and abs(step.u[1]) < 1e-6


def test_a_central_neighbour_moving_closer_is_given_way_to():
    """Its beaconed velocity counts: a neighbour closing at 0.5 m/s leaves 0.5 m/s less."""
    layer = LocalSafety(SI, 0)
    still = layer.step(0.0, CENTRE, [1.0, 0.0], [neighbour(CENTRE[:2] + [1.0, 0.0])]).u[0]
    closing = layer.step(0.0, CENTRE, [1.0, 0.0], [neighbour(CENTRE[:2] + [1.0, 0.0], velocity=(-0.5, 0.0))]).u[0]
    assert closing == pytest.approx(still - 0.5, abs=1e-6)


def test_a_neighbour_silent_for_long_is_a_disc_capped_at_the_separation():
    """Heard 30 s ago 1 m away: the robot may not come closer to where it was (u_x <= 0), but
    is not pushed away either (u = 0 is feasible, the nominal's tangential part is kept)."""
    layer = LocalSafety(SI, 0)
    step = layer.step(0.0, CENTRE, [1.0, 0.5], [neighbour(CENTRE[:2] + [1.0, 0.0], velocity=(3.0, 0.0), age=30.0)])
    assert not step.fallback and step.u[0] <= 1e-6 and step.u[1] == pytest.approx(0.5, abs=1e-6)


def test_two_cut_off_robots_driven_at_each_other_never_meet():
    """Forward invariance of h_s in discrete time: both on their local layers, each nominal
    straight at the other at full speed, beacons a tick old; 200 ticks."""
    dt = SI.control.dt
    a, b = LocalSafety(SI, 0), LocalSafety(SI, 1)
    p = np.array([CENTRE[:2] - [1.0, 0.0], CENTRE[:2] + [1.0, 0.02]])
    v = np.zeros((2, 2))
    closest = np.inf
    for k in range(200):
        u0 = a.step(k * dt, [*p[0], 0.0], 1.25 * (p[1] - p[0]) / np.linalg.norm(p[1] - p[0]),
                    [neighbour(p[1] - v[1] * dt, v[1], dt, local=True)]).u
        u1 = b.step(k * dt, [*p[1], 0.0], 1.25 * (p[0] - p[1]) / np.linalg.norm(p[0] - p[1]),
                    [neighbour(p[0] - v[0] * dt, v[0], dt, local=True)]).u
        v = np.array([u0, u1])
        p = p + dt * v
        closest = min(closest, float(np.linalg.norm(p[0] - p[1])))
    assert closest >= SI.safety.radius - 1e-9


def test_walls_hold_the_robot_in():
    layer = LocalSafety(SI, 0)
    x1 = SI.arena.x[1]
    pose = [x1 - SI.wall_margin - 0.01, CENTRE[1], 0.0]
    step = layer.step(0.0, pose, [1.25, 0.0], [])
    assert step.u[0] <= SI.safety.gamma * 0.01 + 1e-6


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-1.25, 1.25), st.floats(-1.25, 1.25),
                          st.floats(0, 2), st.booleans()), min_size=1, max_size=5),
       st.floats(-1.25, 1.25), st.floats(-1.25, 1.25))
def test_the_local_command_meets_the_joint_rows_on_the_same_information(scene, ux, uy):
    """Whatever the neighbours: the local command u_i satisfies every safety row the joint QP
    would set for the pair on the same information, with a central neighbour executing what its
    beacon says (2 d.(u_i - v_j) + kappa(h) >= 0) and a local one its half (2 d.u_i >= -kappa/2),
    wherever the pair is safe now; it stays within the speed polygon."""
    layer = LocalSafety(SI, 0)
    nbs = [neighbour(CENTRE[:2] + [x, y], (vx, vy), age, local) for x, y, vx, vy, age, local in scene]
    step = layer.step(0.0, CENTRE, [ux, uy], nbs)
    if step.fallback:
        return
    assert np.linalg.norm(step.u) <= 1.25 + 1e-6
    for nb in nbs:
        v = nb.velocity if nb.age <= layer.silent else np.zeros(2)
        q = nb.point + v * nb.age
        d = CENTRE[:2] - q
        h = float(d @ d) - SI.safe_radius_ctrl**2
        if h < 0:
            continue  # a recovery row: slacked in both QPs
        kappa = barriers.class_k(h, SI.safety.gamma, SI.safety.class_k)
        if nb.local:
            assert 2 * d @ step.u >= -HALF * kappa - 1e-6
        else:
            assert 2 * d @ (step.u - v) + kappa >= -1e-6


def test_a_local_reconnection_row_closes_on_the_partner():
    """An edge kept locally pulls the robot toward the partner's last known point, off its
    nominal, and its slack is not used while the row can be met."""
    layer = LocalSafety(SI, 0)
    partner = CENTRE[:2] + [4.0, 0.0]
    edge = LocalEdge("r2", partner, tau=0.0, tp=10.0)
    free = layer.step(1.0, CENTRE, [0.0, 0.5], [])
    pulled = layer.step(1.0, CENTRE, [0.0, 0.5], [], edge)
    assert pulled.u[0] > free.u[0] + 0.1 and pulled.rows.get("reconnect") == 1 and pulled.slack < 1e-6


def test_unicycles_get_wheel_limited_commands():
    layer = LocalSafety(UNI, 0)
    step = layer.step(0.0, CENTRE, [1.25, 0.0], [neighbour(CENTRE[:2] + [1.2, 0.3])])
    v, w = step.command
    u = UNI.unicycle
    assert max(abs(v + w * u.track_width / 2), abs(v - w * u.track_width / 2)) <= u.wheel_speed_limit + 1e-6


# --- the gate -------------------------------------------------------------------------------
def command(rid, tick, t, v=(0.5, 0.0), valid=0.5):
    return schemas.command(rid, tick, t, "single_integrator", v, tick, valid_until=t + valid)


def local(rid, tick, t, v=(0.0, 0.3), horizon=0.25):
    return schemas.local_command(rid, tick, t, "single_integrator", v, t + horizon, "solved", False)


def test_the_gate_applies_the_local_command_only_while_no_central_one_is_in_force():
    gate = CommandGate(SI)
    gate.offer(command("r1", 0, 0.0), 0.0)
    gate.offer_local(local("r1", 1, 0.05), 0.05)
    assert np.allclose(gate.commands(0.05)[0], [0.5, 0.0])  # the coordinator's, still in force
    t = 0.6  # the central command lapsed (valid 0.5 s)
    gate.offer_local(local("r1", 12, t), t)
    assert np.allclose(gate.commands(t)[0], [0.0, 0.3]) and gate.on_local[0] and not gate.halted[0]
    assert gate.counters["local_takeovers"] == 1 and gate.counters["watchdog_stops"] == 0
    assert np.allclose(gate.commands(t + 0.3)[0], 0.0) and gate.halted[0]  # the local one expired too
    assert gate.counters["watchdog_stops"] == 1
    gate.offer_local(local("r1", 20, 1.0), 1.0)
    gate.commands(1.0)
    gate.offer(command("r1", 20, 1.0, v=(0.2, 0.2)), 1.0)  # the coordinator is back
    assert np.allclose(gate.commands(1.0)[0], [0.2, 0.2]) and not gate.on_local[0]
    assert gate.counters["local_handbacks"] == 1


def test_stale_or_strange_local_commands_are_refused_and_counted():
    gate = CommandGate(SI)
    gate.offer_local(local("r1", 5, 1.0), 1.0)
    assert gate.offer_local(local("r1", 4, 1.0), 1.0) is None and gate.counters["rejected.local_reordered"] == 1
    assert gate.offer_local(local("r1", 6, 1.0), 2.0) is None and gate.counters["rejected.local_expired"] == 1
    wrong = schemas.local_command("r1", 7, 2.0, "unicycle", (0, 0), 2.2, "solved", False)
    assert gate.offer_local(wrong, 2.0) is None and gate.counters["rejected.local_wrong_mode"] == 1
    fast = local("r1", 8, 3.0, v=(100.0, 0.0))
    gate.offer_local(fast, 3.0)
    assert np.linalg.norm(gate.local_v[0]) <= SI.robots[0].speed_limit + 1e-9


def test_agent_and_world_agree_on_when_a_local_command_is_needed():
    gate = CommandGate(SI)
    assert not gate.needs_local(0.0).any()  # never commanded: the run's start is the coordinator's
    gate.offer(command("r1", 0, 0.0), 0.0)
    gate.commands(0.0)
    for t, expected in ((0.1, False), (0.2, False), (0.25, True), (0.6, True)):  # after = 0.2 s, lapsed at 0.5 s
        gate.commands(t)
        assert gate.needs_local(t)[0] == needs_local(gate.applied(0), t, SI.local.after) == expected


# --- the agent core -------------------------------------------------------------------------
def state(rid, seq, pose, applied, t=None):
    t = seq * SI.control.dt if t is None else t
    return schemas.robot_state(rid, seq, t, pose, [0.0, 0.0, 0.0], applied, applied)


def test_an_agent_whose_robot_lost_the_base_sends_a_safe_local_command():
    agent = AgentCore(SI, "r1")
    pose = [*CENTRE[:2], 0.0]
    out = dict(agent.step(state("r1", 10, pose, (10, 0.5))))
    assert keys.local_cmd("r1") not in out and out[keys.beacon("r1")]["pose"] == pose
    agent.on_mesh(schemas.beacon("r2", 20, 0.95, [0] * SI.n, [CENTRE[0] + 0.6, CENTRE[1], 0.0], [0, 0, 0], True))
    out = dict(agent.step(state("r1", 20, pose, (-1, 0.5))))  # the command lapsed: the watchdog holds it
    cmd = out[keys.local_cmd("r1")]
    schemas.Decoder.for_world(SI).check(cmd, schemas.LOCAL_COMMAND)
    assert cmd["valid_until"] == pytest.approx(1.0 + SI.local.horizon)
    assert out[keys.beacon("r1")]["local"] is False  # not until the robot executes it (its state says)
    on_local = dict(state("r1", 21, pose, (-1, 0.5)), local=True)
    assert dict(agent.step(on_local))[keys.beacon("r1")]["local"] is True
    # the nominal heads for r1's patrol target; whatever it is, r2 0.6 m away on +x is not closed on
    d = np.array([-0.6, 0.0])
    h = 0.36 - SI.safe_radius_ctrl**2
    assert 2 * d @ np.array(cmd["v"]) >= -HALF * SI.safety.gamma * h - 1e-6
    assert list(out)[-1] == keys.nominal("r1")  # the nominal still closes the agent's tick


def test_a_plan_lets_a_cut_off_robot_keep_its_rendezvous():
    agent = AgentCore(SI, "r3")
    pose = [*CENTRE[:2], 0.0]
    partner = [CENTRE[0] + 5.0, CENTRE[1]]
    agent.on_plan(schemas.plan("r3", 19, 0.95, [("r1", 0.5, 12.0, partner)]))
    cmd = dict(agent.step(state("r3", 20, pose, (-1, 0.5))))[keys.local_cmd("r3")]
    free = AgentCore(SI, "r3")
    cmd_free = dict(free.step(state("r3", 20, pose, (-1, 0.5))))[keys.local_cmd("r3")]
    assert cmd["v"][0] > cmd_free["v"][0] + 0.1  # pulled toward r1's last known point
    # once the partner is heard within R_c the edge is done here
    agent.on_mesh(schemas.beacon("r1", 21, 1.05, [0] * SI.n, [CENTRE[0] + 1.0, CENTRE[1], 0.0], [0, 0, 0], False))
    agent.step(state("r3", 21, pose, (-1, 0.5)))
    assert agent.plan == {}


def test_an_agent_refuses_beacons_and_plans_from_the_future():
    agent = AgentCore(SI, "r1")
    agent.step(state("r1", 20, [*CENTRE[:2], 0.0], (20, 1.0)))
    agent.on_mesh(schemas.beacon("r2", 10**6, 1e6, [0] * SI.n, [0.0, 0.0, 0.0], [0, 0, 0], False))
    agent.on_plan(schemas.plan("r1", 10**6, 1e6, [("r2", 0.0, 5.0, [0.0, 0.0])]))
    assert agent.heard == {} and agent.plan == {}
    assert agent.refused["future_beacon"] == 1 and agent.refused["future_plan"] == 1


def test_the_agent_process_sends_its_robot_local_commands_over_the_bus():
    """The node wiring, on a MemoryBus: a state whose command lapsed, through the node's own
    decode, comes out as a LocalCommand on robot/<id>/local (and a plan, as the channel
    delivers it, reaches the core)."""
    from distrecon.nodes.agent import AgentNode
    from distrecon.nodes.base import Clock
    from distrecon.transport.bus import MemoryBus, MemoryHub

    hub = MemoryHub()
    node = AgentNode(SI, MemoryBus(hub), "r1", Clock("realtime"))
    plan = schemas.plan("r1", 19, 0.95, [("r2", 0.5, 12.0, [CENTRE[0] + 5.0, CENTRE[1]])])
    node.on_message(keys.delivered(keys.plan("r1")), schemas.encode(plan))
    node.on_message(keys.state("r1"), schemas.encode(state("r1", 20, [*CENTRE[:2], 0.0], (-1, 0.5))))
    sent = {key: schemas.Decoder.for_world(SI).decode(p) for key, p in hub.published}
    assert set(node.hosted["r1"].core.plan) == {1}
    assert sent["robot/r1/local"]["schema"] == schemas.LOCAL_COMMAND and sent["robot/r1/local"]["v"][0] > 0.1
