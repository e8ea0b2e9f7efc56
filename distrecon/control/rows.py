"""The rows of the joint QP, written once, for the Controller, the local safety layer and
`distrecon.filters` (docs/design.md 1.4):

    geo = Geometry.from_world(world)        # or Geometry.build(...) from a filter's arguments
    rows = safety_rows(geo, pairs, d, h) + obstacle_rows(geo, p) + speed_rows(geo, a) + wheel_rows(geo, poses)
    x_l, x_u, walls = bounds(geo, p, a)     # the arena walls (and a box speed bound) on u
    sol = solve_with_fallback(problem, dense=..., dense_max=..., solver=...)

Rules: a `Geometry` holds what the rows derive from the world, once; each builder is a pure
function of it and the tick's arrays (control points p (N, 2) m, poses (N, 3) [x m, y m, yaw
rad], speed limits a (N,) m/s) returning `qp.Rows`; which pairs get rows, at what radius, is
the caller's. `share` makes one robot's share of pair rows (decentralised barrier
certificates, Wang, Ames, Egerstedt 2017): two halves add up to the pair's row.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from distrecon.control import barriers, unicycle
from distrecon.control.laws import ReconnectionLaw
from distrecon.control.qp import (QPError, QPProblem, QPSolution, Rows, Solver, cbf_rows, single_rows, solve,
                                  split_violated)
from distrecon.world.model import World
from distrecon.world.policy import Policy

RECOVERY_WEIGHT = 100.0  # x control.slack_weight: the penalty of a violated safety, obstacle or wall row
HALF = 0.5  # the share of a pair's demand each robot keeps when both keep theirs


# ------------------------------------------------------------------------------------------------
# The geometry, derived once


def speed_bounds(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Per robot: (largest reachable control-point speed, speed reachable in every direction)
    under the speed bound and, for unicycles, the wheel rhombus. (N,), (N,) m/s."""
    c = world.control
    a = np.array([r.speed_limit for r in world.robots])
    inscribed = a / math.sqrt(2.0) if c.speed_bound == "box" else a * math.cos(math.pi / c.polygon_sides)
    vmax = a.copy()
    if world.unicycle is not None:
        u = world.unicycle
        is_uni = np.array(world.unicycle_mask)
        w_in = unicycle.wheel_inscribed_speed(u.projection, u.track_width, u.wheel_speed_limit)
        w_max = unicycle.wheel_max_speed(u.projection, u.track_width, u.wheel_speed_limit)
        inscribed = np.where(is_uni, np.minimum(inscribed, w_in), inscribed)
        vmax = np.where(is_uni, np.minimum(vmax, w_max), vmax)
    return vmax, inscribed


def reconnection_law(world: World, policy: Policy | None = None) -> ReconnectionLaw | None:
    """The law of the world's reconnection rows under `policy` (default the world's); None if it has none."""
    r, policy = world.reconnection, policy or world.reconnection.policy
    return ReconnectionLaw.for_policy(policy, r.c, r.rho, r.alpha, r.m, world.control.mu_cap) \
        if policy.schedules else None


def polygon_normals(sides: int) -> np.ndarray:
    """(sides / 2, 2) unit normals of a regular polygon's faces, one per pair of opposite faces:
    ||u|| <= a becomes |n . u| <= a cos(pi / sides) for each."""
    angles = 2.0 * np.pi * np.arange(sides // 2) / sides
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def pairs_within(p: np.ndarray, radius: float) -> np.ndarray:
    """(P, 2) int, i < j: the pairs of points p (N, 2) m at most `radius` (m) apart, in
    lexicographic order (a KD-tree)."""
    pairs = cKDTree(p).query_pairs(radius, output_type="ndarray").astype(np.int64).reshape(-1, 2)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


@dataclass(frozen=True)
class Geometry:
    """What the rows derive from a world (or a filter's arguments), once.

    r_safe: R_s + 2 l, the control points' safety distance (m); gamma, class_k: the class-K
    term; vmax: the fastest control point (m/s, inf: unbounded); cull_pairs: the pairs' exact
    cull distance (m); wall_margin: R_s / 2 + l (m), wall_gamma (1/s), arena ((x0, x1), (y0, y1))
    m or None; obstacle_centers (O, 2) m, obstacle_radii (O,) m already R_s / 2 + l wider,
    obstacle_cull (O,) m; speed_bound "polygon", "box" or None, polygon_sides and its normals
    (sides / 2, 2); wheels (l, track_width, wheel_speed_limit) (m, m, m/s) or None;
    recovery_weight: the slack weight of a violated barrier's row."""

    r_safe: float
    gamma: float
    class_k: str
    vmax: float
    cull_pairs: float
    wall_margin: float
    wall_gamma: float
    arena: tuple | None
    obstacle_centers: np.ndarray
    obstacle_radii: np.ndarray
    obstacle_cull: np.ndarray
    speed_bound: str | None
    polygon_sides: int
    normals: np.ndarray = field(repr=False)
    wheels: tuple[float, float, float] | None
    recovery_weight: float

    @classmethod
    def build(cls, *, safety_radius: float, projection: float, gamma: float, class_k: str, vmax: float,
              rate: float | None, arena, obstacle_centers, obstacle_radii, speed_bound: str | None,
              polygon_sides: int, wheels: tuple[float, float, float] | None, slack_weight: float) -> "Geometry":
        """From plain values (the fields' units): R_s, l, the loop rate (Hz, None: not known),
        the obstacles' own radii, W; the rest derived here."""
        l = float(projection)
        r_safe = safety_radius + 2.0 * l
        radii = np.asarray(obstacle_radii, dtype=float).reshape(-1) + safety_radius / 2 + l

        def cull(v, r):  # the exact cull distance at closing speed v (docs/design.md 1.1); inf: no bound
            return barriers.cull_distance(v, r, gamma, class_k) if math.isfinite(v) else math.inf

        # the walls: linear barriers at the safety gamma (1 for the cubic form), capped by the
        # loop rate (Hz, None: not known) so that a tick cannot overshoot a wall
        linear = class_k == "linear"
        wall_gamma = (gamma if linear else 1.0) if rate is None else (min(gamma, rate) if linear else 0.5 * rate)
        return cls(r_safe, gamma, class_k, vmax, cull(2.0 * vmax, r_safe), safety_radius / 2 + l, wall_gamma, arena,
                   np.asarray(obstacle_centers, dtype=float).reshape(-1, 2), radii,
                   np.array([cull(vmax, r) for r in radii]), speed_bound, int(polygon_sides),
                   polygon_normals(int(polygon_sides)), wheels, RECOVERY_WEIGHT * slack_weight)

    @classmethod
    def from_world(cls, world: World, vmax: float | None = None) -> "Geometry":
        """A world's geometry; vmax (m/s) the speed the cull distances assume (default: the
        team's fastest control point; the local layer passes its own robot's)."""
        obs = world.arena.obstacles
        u = world.unicycle
        wheels = ((u.projection, u.track_width, u.wheel_speed_limit)
                  if u is not None and any(world.unicycle_mask) else None)
        return cls.build(safety_radius=world.safety.radius, projection=world.projection, gamma=world.safety.gamma,
                         class_k=world.safety.class_k,
                         vmax=float(speed_bounds(world)[0].max()) if vmax is None else float(vmax),
                         rate=world.control.rate, arena=(tuple(world.arena.x), tuple(world.arena.y)),
                         obstacle_centers=[o.center for o in obs], obstacle_radii=[o.radius for o in obs],
                         speed_bound=world.control.speed_bound, polygon_sides=world.control.polygon_sides,
                         wheels=wheels, slack_weight=world.control.slack_weight)


# ------------------------------------------------------------------------------------------------
# One builder per row kind


def safety_rows(geo: Geometry, pairs: np.ndarray, d: np.ndarray, h: np.ndarray) -> list[Rows]:
    """dh_s + kappa(h_s) >= 0 (paper eq. 2) on pairs (P, 2) with offsets d = p_i - p_j (P, 2) m
    and barrier values h (P,) m^2 (the caller's radii): grad_i = 2 d, grad_j = -2 d. A pair
    already inside its radius (h < 0) gets a slacked recovery row (`qp.split_violated`)."""
    rows = cbf_rows("safety", pairs, barriers.safety_grad(None, pairs, d), barriers.class_k(h, geo.gamma, geo.class_k))
    return split_violated(rows, h, geo.recovery_weight)


def obstacle_rows(geo: Geometry, p: np.ndarray, growth: np.ndarray | None = None) -> list[Rows]:
    """h = ||p_i - o||^2 - (r_o + R_s/2 + l + growth_i)^2 for the control points p (N, 2) within
    the cull distance of each obstacle o; growth: (N,) m (default 0). A robot inside its grown
    clearance gets a recovery row."""
    growth = np.zeros(len(p)) if growth is None else growth
    robots, grads, h = [np.zeros(0, np.int64)], [np.zeros((0, 2))], [np.zeros(0)]
    for o, rad, cull in zip(geo.obstacle_centers, geo.obstacle_radii, geo.obstacle_cull):
        d = p - o
        dist2 = np.einsum("ij,ij->i", d, d)
        near = np.flatnonzero(dist2 <= (cull + growth) ** 2)
        robots.append(near)
        grads.append(2.0 * d[near])
        h.append(dist2[near] - (rad + growth[near]) ** 2)
    robots_a, h_a = np.concatenate(robots), np.concatenate(h)
    k = len(robots_a)
    rows = Rows("obstacle", robots_a, np.full(k, -1), np.concatenate(grads).reshape(-1, 2), np.zeros((k, 2)),
                -barriers.class_k(h_a, geo.gamma, geo.class_k), np.full(k, np.inf))
    return split_violated(rows, h_a, geo.recovery_weight)


def reconnection_rows(law, p: np.ndarray, pairs: np.ndarray, h: np.ndarray, t: float, active: list[int], edges,
                      d: np.ndarray | None = None) -> Rows:
    """The slacked reconnection rows dh_c + c mu(t - tau) sign(h_c) |h_c|^rho + s >= 0 (paper
    eq. 13-15) of the active edges: p (N, 2) control points (m), pairs (E, 2), h (E,) h_c of every
    edge, t (s), active indices into pairs, edges[k] carrying tau (s) and tp (s); tagged by edge.
    d: (E, 2) the edges' offsets p_i - p_j, if the caller has them."""
    idx = np.array(active)
    tau = np.array([edges[k].tau for k in active])
    tp = np.array([edges[k].tp for k in active])
    decay = law.decay(h[idx], t - tau, tp)
    grads = barriers.comm_grad(p, pairs[idx], None if d is None else d[idx])
    return cbf_rows("reconnect", pairs[idx], grads, decay, slacked=True, tag=idx)


def hold_rows(geo: Geometry, p: np.ndarray, pairs: np.ndarray, radius: float, tag: np.ndarray | None = None,
              d: np.ndarray | None = None) -> Rows:
    """The slacked hold rows dh_c + kappa(h_c) >= 0 of connected pairs (P, 2), h_c on `radius`
    (m: R_c - 2 l - the hold margin, docs/design.md 1.6); d: their offsets, if known."""
    h = barriers.comm_h(p, pairs, radius, d)
    return cbf_rows("hold", pairs, barriers.comm_grad(p, pairs, d), barriers.class_k(h, geo.gamma, geo.class_k),
                    slacked=True, tag=tag)


def speed_rows(geo: Geometry, a: np.ndarray) -> list[Rows]:
    """The speed polygon ||u_i|| <= a_i (a: (N,) m/s) when the geometry bounds speeds by a
    polygon (a function of a alone: a caller may keep it); none for a box (`bounds`) or no bound."""
    if geo.speed_bound != "polygon":
        return []
    n, k = len(a), len(geo.normals)
    face = np.repeat(a * math.cos(math.pi / geo.polygon_sides), k)
    return [single_rows("speed", np.repeat(np.arange(n), k), np.tile(geo.normals, (n, 1)), -face, face)]


def wheel_rows(geo: Geometry, poses: np.ndarray, mask: np.ndarray | None = None,
               scale: np.ndarray | None = None) -> list[Rows]:
    """The wheel rhombus |v +- omega b / 2| <= w (docs/design.md 1.5) of the unicycles among
    poses (N, 3) (mask (N,) bool, default all), the limit scaled by scale_i (default 1)."""
    if geo.wheels is None or (mask is not None and not mask.any()):
        return []
    idx = np.arange(len(poses)) if mask is None else np.flatnonzero(mask)
    coef, which = unicycle.wheel_rows(poses[idx, 2], *geo.wheels)  # (l, track, wheel limit)
    w = geo.wheels[2] * (np.ones(len(idx)) if scale is None else scale[idx])[which]
    return [single_rows("wheel", idx[which], coef, -w, w)]


def bounds(geo: Geometry, p: np.ndarray, a: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, list[Rows]]:
    """Bounds (x_l, x_u) on u (N, 2) m/s and the walls' recovery rows: the arena's walls as
    linear CBFs on each coordinate of the control points p (N, 2), kept wall_margin inside, and
    the box speed bound |u_x|, |u_y| <= a_i / sqrt 2 (a: (N,) m/s) if the geometry has one. A
    wall a point is already beyond is relaxed to admit u = 0 and becomes a recovery row."""
    rows: list[Rows] = []
    if geo.arena is None:
        lo, hi = np.full((len(p), 2), -np.inf), np.full((len(p), 2), np.inf)
    else:
        (x0, x1), (y0, y1) = geo.arena
        lo = -geo.wall_gamma * ((p - (x0, y0)) - geo.wall_margin)
        hi = geo.wall_gamma * ((x1 - geo.wall_margin, y1 - geo.wall_margin) - p)
        if (lo > 0).any() or (hi < 0).any():  # a control point beyond a wall: a recovery row
            for bound, sign in ((lo, 1.0), (hi, -1.0)):  # sign * u_axis >= sign * bound
                out = np.argwhere(sign * bound > 0)  # (robot, axis) pairs beyond a wall
                if len(out):
                    coef = np.zeros((len(out), 2))
                    coef[np.arange(len(out)), out[:, 1]] = sign
                    rows.append(Rows("wall", out[:, 0], np.full(len(out), -1), coef, np.zeros((len(out), 2)),
                                     sign * bound[out[:, 0], out[:, 1]], np.full(len(out), np.inf), True,
                                     weight=geo.recovery_weight))
        lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
    if geo.speed_bound == "box":
        half = a[:, None] / math.sqrt(2.0)
        lo, hi = np.maximum(lo, -half), np.minimum(hi, half)
    return lo, hi, rows


def share(rows: Rows, side: int = 0, fraction=HALF, partner_u: np.ndarray | None = None) -> Rows:
    """One robot's share of pair rows lower <= coef_i . u_i + coef_j . u_j <= upper: for side 0
    robot i's rows fraction * (lower, upper) - coef_j . u_j on coef_i . u_i, the partner's
    velocity u_j known (partner_u (N, 2) m/s by robot; None: its term left out, the partner
    keeping the rest itself); side 1 robot j's. fraction: a number or (N,) by partner robot.
    Two shares imply the pair's rows when their fractions add up to 1 (two halves; or the
    whole with the partner's velocity known, which holds only while the partner really keeps
    it); a slacked row (one-sided, Rows) keeps its slack, weight and tags, and the two slacks
    cost what the joint row's would."""
    me, them = (rows.i, rows.j) if side == 0 else (rows.j, rows.i)
    coef, coef_other = (rows.coef_i, rows.coef_j) if side == 0 else (rows.coef_j, rows.coef_i)
    f = fraction if np.ndim(fraction) == 0 else np.asarray(fraction, dtype=float)[them]
    lower, upper = f * rows.lower, f * rows.upper
    if partner_u is not None:
        known = np.einsum("ij,ij->i", coef_other, partner_u[them])
        lower, upper = lower - known, upper - known
    n = len(me)
    return Rows(rows.kind, me, np.full(n, -1), coef, np.zeros((n, 2)), lower, upper, rows.slacked, rows.tag,
                rows.weight)


# ------------------------------------------------------------------------------------------------
# One solve with its fallback


def solve_with_fallback(problem: QPProblem, *, dense: bool, dense_max: int = 0, solver: Solver | None = None,
                        split: bool = True) -> QPSolution:
    """Solve `problem` (through `solver` to reuse its setup). A refused problem (QPError) brakes
    every robot (status "invalid_problem"); a failed joint solve is split into its independent
    clusters of coupled robots, each solved alone with a fresh setup (dense up to dense_max
    robots), and only the robots of a cluster that fails too are braked: status "<the joint
    status>: clusters solved" or "... (some braked)" (split=False: every robot is braked, the
    local layer's rule for its one robot). Logging and counting are the caller's."""
    n, m = problem.n_robots, problem.n_rows
    try:
        sol = solve(problem, dense=dense, solver=solver)
    except QPError as exc:
        return QPSolution(False, "invalid_problem", np.zeros((n, 2)), np.zeros(m), np.zeros(m, bool), 0.0, 0, "",
                          exc.problem, list(range(n)), error=str(exc))
    if sol.ok or not split:
        sol.braked = [] if sol.ok else list(range(n))
        return sol
    u, slack = np.zeros((n, 2)), np.zeros(m)
    braked: list[int] = []
    clusters = problem.clusters()
    start = time.perf_counter()
    for robots in clusters:
        try:
            sub = solve(problem.restrict(robots), dense=len(robots) <= dense_max)
        except QPError:
            sub = None
        if sub is None or not sub.ok:
            braked.extend(int(r) for r in robots)
            continue
        u[robots] = sub.u
        slack[np.flatnonzero(np.isin(problem.row_robots[:, 0], robots))] = sub.slack
    ms = (time.perf_counter() - start) * 1e3
    status = f"{sol.status}: clusters" + (" (some braked)" if braked else " solved")
    return QPSolution(False, status, u, slack, sol.binding, sol.solve_ms + ms, sol.iterations, sol.backend,
                      sol.problem, sorted(braked), len(clusters))
