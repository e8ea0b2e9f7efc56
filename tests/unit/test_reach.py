"""The task's reach (control.reach): how far apart a union edge can be at its trigger."""

import dataclasses
import math

import numpy as np
import pytest
from helpers import two_robot_dict, world_from
from hypothesis import given, settings
from hypothesis import strategies as st

from distrecon.control import reach
from distrecon.control.laws import ReconnectionLaw, adaptive_tp
from distrecon.control.scheduler import Scheduler, tp_max


def patrolling(w1, w2, **changes):
    d = two_robot_dict(mode="periodic", length=30.0, t_max_trigger=None)
    d["robots"][0]["waypoints"], d["robots"][1]["waypoints"] = w1, w2
    return world_from(d, **changes)


def test_the_reach_is_the_farthest_pair_of_task_points_plus_two_margins():
    # r1 starts at (-2.5, 0) and patrols to (-3, 1); r2 starts at (2.5, 0) and patrols to (3, -1)
    world = patrolling([[-3.0, 1.0]], [[3.0, -1.0]])
    far = math.hypot(6.0, 2.0)
    assert reach.edge_reach(world, 0, 1) == pytest.approx(far + 2 * 0.3)  # R_s = 0.3 m
    assert reach.h_max(world) == pytest.approx((far + 0.6) ** 2 - 2.5**2)
    wide = patrolling([[-3.0, 1.0]], [[3.0, -1.0]], reconnection__reach_margin=1.0)
    assert reach.edge_reach(wide, 0, 1) == pytest.approx(far + 2.0)
    assert tp_max(world) == pytest.approx(adaptive_tp(reach.h_max(world), 0.5, 0.9, 3.0))


def test_the_arena_diagonal_caps_it_and_is_the_fallback():
    world = patrolling([[-9.9, 4.9]], [[9.9, -4.9]], reconnection__reach_margin=5.0)
    D = world.arena.diagonal
    assert reach.edge_reach(world, 0, 1) == pytest.approx(D)  # never beyond the arena
    arena = patrolling([[-3.0, 1.0]], [[3.0, -1.0]], reconnection__reach="arena")
    assert reach.edge_reach(arena, 0, 1) == pytest.approx(D) and not reach.from_task(arena)
    # a user's controller says nothing about where it takes the robot, unless a region does
    custom = dataclasses.replace(arena, reconnection=dataclasses.replace(arena.reconnection, reach="task"),
                                 nominal=dataclasses.replace(arena.nominal, controller="mine.task:make"))
    assert reach.edge_reach(custom, 0, 1) == pytest.approx(D)
    regions = [dataclasses.replace(r, region=((x, -1.0), (x, 1.0))) for r, x in zip(custom.robots, (-1.0, 1.0))]
    declared = dataclasses.replace(custom, robots=tuple(regions))
    assert reach.edge_reach(declared, 0, 1) == pytest.approx(math.hypot(2.0, 2.0) + 0.6)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-4, 4), st.floats(-2, 2)), min_size=1, max_size=5),
       st.lists(st.tuples(st.floats(-4, 4), st.floats(-2, 2)), min_size=1, max_size=5),
       st.integers(0, 2**32 - 1))
def test_no_two_points_of_the_task_hulls_are_farther_apart_than_the_reach(w1, w2, seed):
    """The farthest points of two convex hulls are vertices: convex combinations never beat them."""
    world = patrolling([list(p) for p in w1], [list(p) for p in w2], reconnection__reach_margin=0.0)
    a, b = reach.task_points(world, 0), reach.task_points(world, 1)
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.ones(len(a)), 200) @ a
    q = rng.dirichlet(np.ones(len(b)), 200) @ b
    assert np.linalg.norm(p - q, axis=1).max() <= reach.edge_reach(world, 0, 1) + 1e-9


def test_a_trigger_beyond_the_reach_is_marked():
    """The reach is an assumption about the task: a trigger farther apart says so (its own,
    longer deadline is not covered by Tp_max)."""
    world = patrolling([[-2.5, 0.0]], [[2.5, 0.0]])  # both hold still 5 m apart: reach 5.6 m
    r = world.reconnection
    law = ReconnectionLaw.for_policy(r.policy, r.c, r.rho, r.alpha, r.m, world.control.mu_cap)
    R2 = world.comm_radius_ctrl**2
    for separation, beyond in ((5.5, False), (5.7, True)):
        sched = Scheduler(world, law)
        h = np.array([R2 - separation**2])
        sched.update(0.0, 0.05, h, np.zeros(1), np.zeros(1, bool))  # the window opens
        events = sched.update(29.99, 0.05, h, np.zeros(1), np.zeros(1, bool))  # past t_max_trigger: forced
        trigger = next(e for e in events if e["kind"] == "trigger")
        assert trigger["beyond_reach"] is beyond
