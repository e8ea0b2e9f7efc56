"""The spatio-temporal scheduler: triggers, windows, the life cycle."""

import math

import numpy as np
import pytest
from helpers import two_robot_dict, world_from

from distrecon.control.laws import ReconnectionLaw
from distrecon.control.scheduler import ACTIVE, CONNECTED, DONE, WAITING, Scheduler, phi, t_max_trigger_offset


def make(mode="periodic", length=30.0, t_max_trigger=None, dwell=1.0, acts=True, **kw):
    world = world_from(two_robot_dict(mode=mode, length=length, t_max_trigger=t_max_trigger, dwell=dwell, **kw))
    r = world.reconnection
    law = ReconnectionLaw.for_policy(r.policy, r.c, r.rho, r.alpha, r.m, world.control.mu_cap)
    return world, Scheduler(world, law, acts=acts)


def feed(s, t, dt, h, connected=False, hdot=0.0):
    return s.update(t, dt, np.array([h]), np.array([hdot]), np.array([connected]))


def test_phi_blows_up_at_t_max_trigger():
    from distrecon.world.model import Phi
    for cfg in (Phi("paper", 0.4, 1.0), Phi("logistic", 5.0, 0.0, 2.0, None)):
        vals = [phi(cfg, s, 10.0) for s in np.linspace(0, 9.999, 200)]
        assert np.all(np.diff(vals) > 0)
        assert vals[-1] > 1e3 and phi(cfg, 10.0, 10.0) == math.inf


def test_a_steep_logistic_phi_is_a_step_not_an_overflow():
    """steepness up to 1e6 (the key's bound) and a midpoint far from s: exp(1e6 ...) once raised
    OverflowError in the controller's first tick."""
    from distrecon.world.model import Phi

    steep = Phi("logistic", 5.0, 0.0, 1e6, 5.0)
    assert phi(steep, 1.0, 10.0) < 1e-300 and phi(steep, 9.0, 10.0) == pytest.approx(5.0 / 0.1)
    assert phi(Phi("logistic", 5.0, 0.0, 2.0, 1e6), 1.0, 10.0) < 1e-300


def test_very_negative_spatial_term_still_triggers_before_t_max_trigger():
    world, s = make(mode="periodic", length=30.0, t_max_trigger=8.0)
    dt = 0.05
    trig = None
    for k in range(int(10 / dt)):
        t = k * dt
        events = feed(s, t, dt, h=-1e6, hdot=-1e6)  # hopelessly far and moving apart
        if any(e["kind"] == "trigger" for e in events):
            trig = t
            break
    assert trig is not None and trig < 8.0 and trig >= 8.0 - dt - 1e-9
    assert s.edges[0].state == ACTIVE and s.edges[0].tau == trig


def test_trigger_when_weight_turns_positive():
    world, s = make(mode="periodic", length=30.0, t_max_trigger=20.0)
    # the spatial term -c mu0 |h|^rho at h = -1 is -2; paper phi = 0.4 s / (20 - s) + 1
    # crosses 2 when 0.4 s = 20 - s, s = 14.29 s
    dt = 0.01
    for k in range(int(20 / dt)):
        events = feed(s, k * dt, dt, h=-1.0)
        if events and events[-1]["kind"] == "trigger":
            break
    assert events[-1]["t"] == pytest.approx(20 / 1.4, abs=2 * dt)
    assert not events[-1]["forced"]


def test_edges_reset_every_periodic_window():
    world, s = make(mode="periodic", length=10.0, t_max_trigger=5.0, dwell=1.0)
    dt = 0.5
    states = {}
    for k in range(int(25 / dt)):
        t = k * dt
        connected = 3.0 <= t < 4.0 or 13.0 <= t < 14.0
        feed(s, t, dt, h=0.1 if connected else -20.0, connected=connected)
        states[t] = (s.window.index, s.edges[0].state)
    assert states[3.0] == (0, CONNECTED) and states[4.5] == (0, DONE)
    assert states[10.0] == (1, WAITING)  # reset at the new window
    assert states[13.5] == (1, CONNECTED)
    assert states[20.0][0] == 2 and states[20.0][1] != DONE


def test_in_range_at_window_open_counts_as_realised():
    world, s = make(mode="periodic")
    events = feed(s, 0.0, 0.05, h=1.0, connected=True)
    kinds = [e["kind"] for e in events]
    assert kinds[:2] == ["window_start", "connected"]
    assert events[1]["triggered"] is False


def test_cyclic_windows_restart_after_the_hold():
    world, s = make(mode="cyclic", length=13.0, t_max_trigger=5.0, dwell=2.0)
    dt = 0.1
    starts = []
    for k in range(int(20 / dt)):
        t = round(k * dt, 10)
        near = 3.0 <= t < 5.3  # the pair meets at 3 s and parts at 5.3 s
        for e in feed(s, t, dt, h=0.5 if near else -20.0, connected=near):
            if e["kind"] == "window_start":
                starts.append(e["t"])
    # connected at 3.0 s, held for 2 s (done at 5.0 s), next cycle on the following tick
    assert starts[0] == 0.0 and starts[1] == pytest.approx(5.1)
    # still in range when the cycle opens: that is not a new contact; the edge waits, then
    # triggers by t_max_trigger and stays active (the pair never meets again here)
    assert len(starts) == 2 and s.window.index == 1 and s.edges[0].state == ACTIVE
    assert 5.3 <= s.edges[0].tau < 10.1


def test_observing_scheduler_never_triggers():
    world, s = make(acts=False, t_max_trigger=5.0)
    for k in range(200):
        assert not any(e["kind"] == "trigger" for e in feed(s, k * 0.05, 0.05, h=-30.0))


def test_t_max_trigger_is_derived_from_tp_max():
    world = world_from(two_robot_dict(mode="periodic", length=30.0, t_max_trigger=None))
    from distrecon.control.scheduler import tp_max
    assert t_max_trigger_offset(world) == pytest.approx(30.0 - tp_max(world))
