"""The prescribed-time bound, pinned against the closed forms of docs/design.md, section 7.

Two single integrators, u_nom = 0, effectively no speed limit, the edge triggered at tau = 0.
The QP's minimum-norm answer makes the reconnection row active, so V = |h_c| follows
V' = -c mu V^rho and the adaptive law reconnects at t* = x* Tp < Tp.
"""

import numpy as np
import pytest
from helpers import two_robot_dict, world_from

from distrecon.control.controller import Controller
from distrecon.control.feasibility import reconnection_fraction
from distrecon.control.laws import adaptive_tp, ft_bound
from distrecon.engines.kinematic import KinematicWorld


def simulate(world, t_end, u_nom=None):
    """Run the controller on the kinematic world. Returns (times, h of the edge, slack, states)."""
    ctrl = Controller(world)
    sim = KinematicWorld(world)
    dt = world.control.dt
    u_nom = np.zeros((world.n, 2)) if u_nom is None else u_nom
    ts, hs, slack, states = [], [], [], []
    for k in range(int(round(t_end / dt)) + 1):
        t = k * dt
        step = ctrl.step(t, sim.poses, u_nom)
        ts.append(t)
        hs.append(step.edges[0].h)
        slack.append(step.edges[0].slack)
        states.append(step.edges[0].state)
        sim.step(step.commands, dt)
    return np.array(ts), np.array(hs), np.array(slack), states


def first_connected(ts, hs):
    hit = np.flatnonzero(hs >= 0)
    return ts[hit[0]] if len(hit) else None


@pytest.mark.parametrize("m,alpha", [(2, 1.0), (2, 3.0), (4, 1.0)])
def test_adaptive_reconnects_at_the_closed_form_time(m, alpha):
    """t* = x* Tp, with x* = 2 - sqrt(2) for m = 2, alpha = 1; at rho = 0.5 the error shrinks with
    the tick. (At rho = 0.9 it does not, usefully: V ~ (x* - x)^10 leaves 0.57 Tp at 20 Hz and
    0.8-0.9 Tp at 1-5 kHz against x* = 0.667, docs/design.md 1.6; what holds there is the
    deadline, pinned for rho up to 0.9 by the next test.)"""
    errors = []
    for rate in (100.0, 1000.0):
        world = world_from(two_robot_dict(5.0, rho=0.5, alpha=alpha, m=m, speed=1e3, rate=rate,
                                          trigger_now=True, t_max_trigger=None, length=30.0))
        tp = adaptive_tp(-(25.0 - 6.25), 0.5, 0.5, alpha)
        ts, hs, slack, states = simulate(world, 1.05 * tp)
        assert states[0] == "active"
        assert slack.max() < 1e-6
        t_star = first_connected(ts, hs)
        assert t_star is not None and t_star <= tp
        errors.append(abs(t_star - reconnection_fraction(alpha, m) * tp))
    if (m, alpha) == (2, 1.0):
        assert reconnection_fraction(1.0, 2) == pytest.approx(2 - np.sqrt(2), abs=1e-9)
    assert errors[1] < errors[0]
    assert errors[1] < 0.01 * tp


def test_adaptive_meets_its_deadline_for_random_parameters():
    """For many separations and parameters: h_c >= 0 no later than tau + Tp, without slack."""
    rng = np.random.default_rng(3)
    for _ in range(8):
        sep = rng.uniform(3.0, 9.0)
        c, rho, alpha = rng.uniform(0.5, 2.0), rng.uniform(0.3, 0.9), rng.uniform(0.5, 4.0)
        m = int(rng.choice([2, 4]))
        tp = float(adaptive_tp(-(sep**2 - 6.25), c, rho, alpha))
        world = world_from(two_robot_dict(sep, c=c, rho=rho, alpha=alpha, m=m, speed=1e3,
                                          rate=max(200.0, 400.0 / tp), trigger_now=True,
                                          t_max_trigger=None, length=100.0))
        ts, hs, slack, _ = simulate(world, 1.02 * tp)
        assert slack.max() < 1e-6, "the row needed slack: the guarantee would not apply"
        t_star = first_connected(ts, hs)
        assert t_star is not None and t_star <= tp + world.control.dt, (sep, c, rho, alpha, m)


def test_ftcbf_reconnects_at_its_bound():
    world = world_from(two_robot_dict(5.0, rho=0.5, c=1.0, speed=1e3, rate=1000.0, policy="ftcbf",
                                      trigger_now=True, t_max_trigger=None, length=30.0))
    t_ft = ft_bound(-18.75, 1.0, 0.5)
    ts, hs, _, _ = simulate(world, 1.05 * t_ft)
    assert first_connected(ts, hs) == pytest.approx(t_ft, rel=0.01)


def test_linear_ptcbf_reconnects_just_before_its_tp():
    world = world_from(two_robot_dict(5.0, speed=1e3, rate=200.0, policy="ptcbf:3",
                                      trigger_now=True, t_max_trigger=None, length=30.0))
    ts, hs, _, _ = simulate(world, 3.5)
    t_star = first_connected(ts, hs)
    assert t_star is not None and 2.0 < t_star <= 3.0


def test_hold_keeps_a_connected_pair_connected():
    """Nominal controls pull the pair apart at full speed; the hold CBF keeps it in range
    for the dwell, then releases it."""
    world = world_from(two_robot_dict(2.0, speed=3.0, rate=50.0, dwell=3.0, mode="periodic",
                                      t_max_trigger=None, length=30.0))
    u_nom = np.array([[-3.0, 0.0], [3.0, 0.0]])
    ts, hs, _, states = simulate(world, 4.0, u_nom=u_nom)
    held = np.array([s == "connected" for s in states])
    assert held[0] and held[ts < 3.0 - 1e-9].all()
    # R_c - margin is the hold radius: the pair stays within R_c throughout the hold
    assert hs[ts <= 3.0].min() >= 0.0
    assert hs[-1] < 0  # released after the dwell, nominal separates it


def test_ptcbf_half_second_needs_slack_under_the_speed_limit():
    """Tp = 0.5 s cannot be met at 3 m/s from 5 m: the rows need slack and the QP says so."""
    world = world_from(two_robot_dict(5.0, speed=3.0, rate=50.0, policy="ptcbf:0.5", trigger_now=True,
                                      t_max_trigger=None, length=30.0))
    ts, hs, slack, _ = simulate(world, 1.0)
    assert slack.max() > 1.0
    t_star = first_connected(ts, hs)
    assert t_star is None or t_star > 0.5
