"""Physics checks of a world: what the controller needs of it before the first tick.

`world.load` validates a file table by table; what needs the controller's geometry is checked
here, once, by `check_world` (the CLI calls it at load, `Controller` at construction):

* every robot's control point starts `World.wall_margin` inside the arena and clear of the
  obstacles (the QP keeps it there; a start outside would leave the wall rows unsatisfiable),
  and every waypoint is reachable under those rows;
* every pair starts at least R_s apart, centres and control points (R_s + 2 l);
* the safety barrier stays invariant between ticks: gamma dt <= 1 for the linear class-K form,
  gamma h^2 dt <= 1 up to the binding distance for the cubic one.

Each failure is one `WorldError` naming the file and the key.
"""

from __future__ import annotations

import numpy as np

from distrecon.control.barriers import cull_distance
from distrecon.control.unicycle import control_points
from distrecon.world.model import World
from distrecon.world.reader import WorldError


def invariance(gamma: float, class_k: str, dt: float, vmax: float, r_safe: float) -> str | None:
    """What a loop of period dt (s) breaks of the safety barrier's discrete-time invariance
    (docs/design.md 1.6), or None: gamma dt <= 1 for the linear class-K form; for the cubic one
    gamma h^2 dt <= 1 wherever a row can bind, i.e. up to the cull distance of two robots of
    speed vmax (m/s; inf: not checked) kept r_safe (m) apart."""
    if class_k == "linear" or not np.isfinite(vmax):
        return "gamma * dt <= 1" if class_k == "linear" and gamma * dt > 1.0 else None
    d_b = cull_distance(2.0 * vmax, r_safe, gamma, "cubic")
    h_b = d_b**2 - r_safe**2
    return (f"gamma * h^2 * dt <= 1 up to the binding distance {d_b:.3g} m (h = {h_b:.3g} m^2)"
            if gamma * h_b**2 * dt > 1.0 else None)


def check_world(w: World) -> World:
    """Raise `WorldError` for the first physics problem of `w`; return `w` when there is none."""
    src = w.source
    l = w.projection
    wall = w.wall_margin
    lo = np.array([w.arena.x[0], w.arena.y[0]])
    hi = np.array([w.arena.x[1], w.arena.y[1]])
    starts = np.array([r.start for r in w.robots], dtype=float).reshape(w.n, 3)
    points = control_points(starts, l)
    centres = np.array([o.center for o in w.arena.obstacles], dtype=float).reshape(-1, 2)
    radii = np.array([o.radius for o in w.arena.obstacles], dtype=float)

    def blocked(p: np.ndarray, clearance: float) -> int | None:
        """The index of an obstacle closer to p than its radius + clearance, or None."""
        inside = np.flatnonzero(np.hypot(*(p - centres).T) < radii + clearance) if len(radii) else []
        return int(inside[0]) if len(inside) else None

    for k, r in enumerate(w.robots):
        # the QP keeps the control point `wall` inside the arena: it must start there
        if np.any(points[k] < lo + wall) or np.any(points[k] > hi - wall):
            raise WorldError(src, f"robots[{k}].start", f"a position at least {wall:g} m inside the arena",
                             list(r.start))
        o = blocked(points[k], wall)
        if o is not None:
            raise WorldError(src, f"robots[{k}].start",
                             f"a position clear of the obstacle at {list(w.arena.obstacles[o].center)}", list(r.start))
        # a waypoint the QP keeps the robot away from would stall the patrol there
        reach = max(0.0, wall - w.patrol.arrive_radius)
        for q, p in enumerate(np.asarray(r.waypoints, dtype=float)):
            if np.any(p < lo + reach) or np.any(p > hi - reach):
                raise WorldError(src, f"robots[{k}].waypoints[{q}]",
                                 f"a point the robot can reach, at least {reach:g} m inside the arena", list(p))
            o = blocked(p, wall - w.patrol.arrive_radius)
            if o is not None:
                raise WorldError(src, f"robots[{k}].waypoints[{q}]", "a point the robot can reach, clear of the "
                                 f"obstacle at {list(w.arena.obstacles[o].center)}", list(p))
    # the control points must start safe too: check them, not only the centres
    r_safe = w.safe_radius_ctrl
    i, j = np.triu_indices(w.n, 1)
    close = (np.hypot(*(points[i] - points[j]).T) < r_safe) | (np.hypot(*(starts[i, :2] - starts[j, :2]).T)
                                                              < w.safety.radius)
    if close.any():
        a, b = int(i[close][0]), int(j[close][0])
        raise WorldError(src, f"robots[{b}].start", f"a start at least R_s = {w.safety.radius:g} m from "
                         f"{w.robots[a].id}" + (f" (control points {r_safe:g} m)" if l else ""), list(w.robots[b].start))
    broken = invariance(w.safety.gamma, w.safety.class_k, w.control.dt, max(r.speed_limit for r in w.robots), r_safe)
    if broken:
        raise WorldError(src, "safety.gamma", f"{broken} so the safety barrier stays invariant between ticks "
                         f"(dt = {w.control.dt:g} s)", w.safety.gamma)
    return w
