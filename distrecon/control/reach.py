"""How far apart a union edge can be when it triggers: the |h_max| that Tp_max is computed from.

The paper bounds the separation at a trigger by the arena diagonal D: |h_max| = D^2 - R_c^2.
That is always true and usually loose (on patrol5 the team works in a 5.3 m span of a 9.4 m
diagonal), and Tp_max sets the latest trigger t_max_trigger = T - Tp_max, so a loose Tp_max
triggers edges early and can make a window look too short for the guarantee.

With `reconnection.reach = "task"` (the default) the bound comes from the robots' tasks: robot
i's control point stays within `reach_margin` m (default R_s) of the convex hull of its task
points (its `region` if the world declares one, else its start and patrol waypoints), so the
edge (i, j) can be at most

    d_ij = max ||p - q|| over p in task_i, q in task_j  +  2 reach_margin   (<= D)

apart (the largest distance between two convex hulls is between two of their vertices), and
|h_max| = max over E_u of d_ij^2 - R_c^2. The margin is an assumption, not a theorem: safety
rows and reconnections move a robot off its route (measured on the shipped worlds: every
trigger separation below its route bound, the largest 4.9 of 6.7 m). The scheduler checks it
at every trigger (`beyond_reach` in the trigger event, `triggers_beyond_reach` in metrics): such
a trigger gets its own, longer deadline, which the window may not hold.

A user's nominal controller without declared regions gives no task bound: D is used.
`reach = "arena"` keeps the paper's bound. Pure: no I/O.
"""

from __future__ import annotations

import numpy as np

from distrecon.world.model import PATROL, World


def task_points(world: World, i: int) -> np.ndarray | None:
    """(K, 2) m: the points whose convex hull holds robot i's control point while it does its
    task (its declared region, else start and waypoints for the built-in patrol); None when
    the task is a user's controller and the robot declares no region."""
    robot = world.robots[i]
    if robot.region:
        return np.asarray(robot.region, dtype=float)
    if world.nominal.controller != PATROL:
        return None
    return np.asarray([robot.start[:2], *robot.waypoints], dtype=float)


def margin(world: World) -> float:
    """reach_margin (m): how far a robot is assumed to stray from its task's hull."""
    m = world.reconnection.reach_margin
    return world.safety.radius if m is None else float(m)


def edge_reach(world: World, i: int, j: int) -> float:
    """d_ij (m): the largest separation of robots i and j at a trigger, at most the arena
    diagonal; the diagonal itself with reach = "arena" or a task without points."""
    D = world.arena.diagonal
    if world.reconnection.reach == "arena":
        return D
    a, b = task_points(world, i), task_points(world, j)
    if a is None or b is None:
        return D
    far = float(np.max(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)))
    return min(far + 2.0 * margin(world), D)


def h_max(world: World) -> float:
    """|h_max| (m^2): the largest |h_c| = d^2 - R_c^2 any union edge can have at its trigger
    (>= 0); from the diagonal without a union graph."""
    R2 = world.comm_radius_ctrl**2
    edges = world.union_edges
    d = max((edge_reach(world, i, j) for i, j in edges), default=world.arena.diagonal)
    return max(d**2 - R2, 0.0)


def h_max_arena(world: World) -> float:
    """The paper's |h_max| = D^2 - R_c^2 (m^2), for comparison."""
    return max(world.arena.diagonal**2 - world.comm_radius_ctrl**2, 0.0)


def from_task(world: World) -> bool:
    """True when h_max is the task's bound (not the diagonal's)."""
    return h_max(world) < h_max_arena(world)
