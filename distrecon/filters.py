"""Functional safety and reconnection filters: the joint QP of the control core, without a world.

Robotarium users know `create_si_barrier_certificate(...)`; these are the same idea on
distrecon's control core (the coordinator's rows, made by `distrecon.control.rows`, solved by
PIQP as the coordinator solves them):

    from distrecon.filters import si_barrier_certificate
    safe = si_barrier_certificate(safety_radius=0.4, gamma=2.0, max_speed=1.0)
    u, status = safe(x, u_nom)            # x (N, 2) m, u_nom (N, 2) m/s -> u (N, 2) m/s

    uni = uni_barrier_certificate(safety_radius=0.4, gamma=2.0, projection=0.1,
                                  track_width=0.16, wheel_speed_limit=1.6)
    cmd, status = uni(poses, cmd_nom)     # poses (N, 3) [x m, y m, yaw rad], cmd (N, 2) [v m/s, omega rad/s]

    reconnect = reconnection_filter(safe, comm_range=2.5, c=0.5, rho=0.9, alpha=0.5, m=2,
                                    pairs=[(0, 1)], trigger_times=[0.0])
    u, status = reconnect(t, x, u_nom)    # + the adaptive prescribed-time rows of the triggered pairs

Arrays are row-per-robot, as everywhere in distrecon: positions (N, 2) and poses (N, 3), not the
Robotarium's (2, N) columns (transpose those with `.T`). Units: m, s, rad, m/s, rad/s.

Each call solves

    min_u  sum_i ||u_i - u_nom_i||^2 + W sum_k s_k                                (paper eq. 20-22)
    s.t.   dh_s + kappa(h_s) >= 0 per pair, h_s = ||x_i - x_j||^2 - R_s^2          (eq. 2)
           the same per robot and obstacle disc, and the arena walls (as bounds)
           ||u_i|| <= max_speed (an inscribed regular polygon), the wheel rhombus (unicycles)
           reconnection rows dh_c + c mu(t - tau) sign(h_c) |h_c|^rho + s_k >= 0 (eq. 13-15)

with kappa(h) = gamma h (linear) or gamma h^3 (cubic). A barrier already violated becomes a slacked
recovery row (the QP stays feasible, docs/design.md section 3). When u_nom already satisfies every
row, it is returned unchanged (it is the optimum) without calling the solver. A solve that fails
brakes (zero velocity) the robots of the coupled cluster that failed, and the status says so.

Unicycles are filtered through the near-identity projection (docs/design.md, section 1.5): the
control point p = [x + l cos th, y + l sin th] is a single integrator; to keep the robot centres
R_s apart the control points are kept R_s + 2 l apart, obstacles get R_s / 2 + l of clearance and
the walls keep the centres R_s / 2 inside the arena. The filters are pure (no I/O); parameters are
validated once, at construction, with a ValueError naming the parameter.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any, Iterable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from distrecon.control import barriers, rows as R, unicycle
from distrecon.control.checks import invariance
from distrecon.control.laws import ReconnectionLaw
from distrecon.control.qp import QPAssembler, QPProblem, Rows, Solver
from distrecon.control.scheduler import ACTIVE, CONNECTED, DONE, WAITING, EdgeStatus, advance
from distrecon.world.model import CLASS_K, Arena, Control, Obstacle
from distrecon.world.policy import Policy, PolicyError

log = logging.getLogger(__name__)

__all__ = ["si_barrier_certificate", "uni_barrier_certificate", "reconnection_filter", "SafetyFilter",
           "ReconnectionFilter", "FilterStatus", "PairStatus", "WAITING", "ACTIVE", "CONNECTED", "DONE"]

DENSE_MAX_ROBOTS = Control.dense_max_robots  # PIQP dense up to this team size (as the coordinator)
SMALL_TEAM = 64  # up to this many robots the closest pair is found directly, beyond through a KD-tree


# ------------------------------------------------------------------------------------------------
# What a call returns


@dataclass(frozen=True)
class PairStatus:
    """One pair of a reconnection filter after a call.

    state: waiting (its trigger time has not come), active (a reconnection row), connected
    (in range; held for `hold` s), done. h: h_c = R_c'^2 - ||p_i - p_j||^2 of the control points
    now (m^2; R_c' = R_c - 2 l), >= 0 in range. tau: the trigger (the first call at or after the
    trigger time), s; h_tau: h_c then (m^2); tp: the law's deadline after tau (s), so the pair is
    promised to be in range by tau + tp unless its row needed slack. slack: slack of its row at
    this call (row units m^2/s; > 1e-6 means the row could not be met). connected_at: s.
    """

    pair: tuple[int, int]
    state: str
    h: float
    trigger_time: float
    tau: float | None = None
    h_tau: float | None = None
    tp: float | None = None
    connected_at: float | None = None
    slack: float = 0.0

    @property
    def deadline(self) -> float | None:
        """tau + Tp (s), the prescribed time, once triggered."""
        return None if self.tau is None else self.tau + self.tp


@dataclass(frozen=True)
class FilterStatus:
    """What one filter call did.

    ok: the commands are the QP's optimum (solved, or u_nom already satisfied every row); False:
    a fallback, `braked` robots were commanded zero velocity. status: "nominal" (u_nom returned
    unchanged, no solve), "solved", or why the solve failed (PIQP's status, "invalid_problem").
    slack: total slack used (row units m^2/s; recovery rows of violated barriers included).
    min_distance: the smallest distance between two robots' centres (m; inf for one robot).
    h_min: the smallest safety barrier h_s = d^2 - R_s^2 over those pairs (m^2; >= 0 is safe).
    binding: rows met with equality, by kind (safety, obstacle, reconnect, hold, speed, wheel).
    recovering: robots with a recovery row (a violated barrier). pairs: reconnection pairs.
    """

    ok: bool
    status: str
    slack: float
    min_distance: float
    h_min: float
    binding: dict
    recovering: tuple[int, ...] = ()
    braked: tuple[int, ...] = ()
    pairs: tuple[PairStatus, ...] = ()
    solve_ms: float = 0.0

    @property
    def fallback(self) -> bool:
        return not self.ok


# ------------------------------------------------------------------------------------------------
# Parameter checks: one ValueError naming the parameter


def _number(fn: str, name: str, value: Any, *, low: float | None = 0.0, low_open: bool = True,
            high: float | None = None, high_open: bool = False, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    v = float(value) if ok else math.nan
    if ok and math.isfinite(v):
        ok = (low is None or v > low or (not low_open and v == low)) and \
             (high is None or v < high or (not high_open and v == high))
    else:
        ok = False
    if not ok:
        lo = "" if low is None else f"{'>' if low_open else '>='} {low:g}"
        hi = "" if high is None else f"{'<' if high_open else '<='} {high:g}"
        rng = " and ".join(x for x in (lo, hi) if x)
        raise ValueError(f"{fn}: {name} must be a finite number{' ' + rng if rng else ''}"
                         f"{' (or None)' if optional else ''}, got {value!r}")
    return v


def _interval(fn: str, name: str, value: Any) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{fn}: {name} must be a pair (min, max) of numbers in m, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{fn}: {name} must be (min, max) with min < max, got {value!r}")
    return lo, hi


def _arena(fn: str, arena: Any) -> tuple[tuple[float, float], tuple[float, float], tuple]:
    """(x, y, obstacles of an Arena) of arena = ((x_min, x_max), (y_min, y_max)) or an Arena."""
    if isinstance(arena, Arena):
        return tuple(arena.x), tuple(arena.y), tuple(arena.obstacles)  # type: ignore[return-value]
    try:
        ax, ay = arena
    except (TypeError, ValueError):
        raise ValueError(f"{fn}: arena must be None, ((x_min, x_max), (y_min, y_max)) in m or an Arena, "
                         f"got {arena!r}") from None
    return _interval(fn, "arena x", ax), _interval(fn, "arena y", ay), ()


def _obstacles(fn: str, obstacles: Iterable) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle discs as (centres (K, 2) m, radii (K,) m) from (center, radius) pairs, Obstacle
    dataclasses or {"center", "radius"} dicts."""
    centres, radii = [], []
    try:
        items = list(obstacles)
    except TypeError:
        raise ValueError(f"{fn}: obstacles must be a sequence of (center (x, y), radius) discs, "
                         f"got {obstacles!r}") from None
    for k, o in enumerate(items):
        if isinstance(o, Obstacle):
            center, radius = o.center, o.radius
        elif isinstance(o, dict):
            center, radius = o.get("center"), o.get("radius")
        else:
            try:
                center, radius = o
            except (TypeError, ValueError):
                raise ValueError(f"{fn}: obstacles[{k}] must be (center (x, y), radius) in m, got {o!r}") from None
        try:
            cx, cy = (float(v) for v in center)
        except (TypeError, ValueError):
            raise ValueError(f"{fn}: obstacles[{k}] center must be (x, y) in m, got {center!r}") from None
        if not (math.isfinite(cx) and math.isfinite(cy)):
            raise ValueError(f"{fn}: obstacles[{k}] center must be finite, got {center!r}")
        radii.append(_number(fn, f"obstacles[{k}] radius", radius))
        centres.append((cx, cy))
    return np.array(centres, dtype=float).reshape(-1, 2), np.array(radii, dtype=float)


# ------------------------------------------------------------------------------------------------
# The safety filter


class SafetyFilter:
    """A safety filter: `filter(x, u_nom) -> (u, FilterStatus)`. Built by
    `si_barrier_certificate` (x (N, 2) positions, u (N, 2) velocities) or
    `uni_barrier_certificate` (x (N, 3) poses, u (N, 2) [v, omega]); see those for the
    parameters. Keeps PIQP's setup between calls while the rows' pattern is unchanged, so one
    instance per team. Any N >= 1 per call."""

    def __init__(self, fn: str, *, safety_radius, gamma, class_k, max_speed, arena, obstacles, dt,
                 polygon_sides, slack_weight, projection=None, track_width=None, wheel_speed_limit=None):
        self.name = fn
        self.safety_radius = _number(fn, "safety_radius", safety_radius)
        self.gamma = _number(fn, "gamma", gamma)
        if class_k not in CLASS_K:
            raise ValueError(f"{fn}: class_k must be one of {', '.join(map(repr, CLASS_K))}, got {class_k!r}")
        self.class_k = class_k
        self.max_speed = _number(fn, "max_speed", max_speed, optional=True)
        self.dt = _number(fn, "dt", dt, optional=True)
        if isinstance(polygon_sides, bool) or not isinstance(polygon_sides, (int, np.integer)) or \
                polygon_sides < 4 or polygon_sides > 64 or polygon_sides % 2:
            raise ValueError(f"{fn}: polygon_sides must be an even integer in [4, 64], got {polygon_sides!r}")
        self.polygon_sides = int(polygon_sides)
        self.slack_weight = _number(fn, "slack_weight", slack_weight, low=100.0, low_open=False)
        self.unicycle = projection is not None
        self.l = _number(fn, "projection", projection) if self.unicycle else 0.0
        if (track_width is None) != (wheel_speed_limit is None):
            raise ValueError(f"{fn}: track_width and wheel_speed_limit go together (both or neither), got "
                             f"track_width={track_width!r}, wheel_speed_limit={wheel_speed_limit!r}")
        self.track_width = _number(fn, "track_width", track_width, optional=True)
        self.wheel_speed_limit = _number(fn, "wheel_speed_limit", wheel_speed_limit, optional=True)
        self.wheels = self.track_width is not None

        centres, radii = _obstacles(fn, obstacles)
        self.arena = None
        if arena is not None:
            ax, ay, more = _arena(fn, arena)
            c2, r2 = _obstacles(fn, more)
            centres, radii = np.concatenate([centres, c2]), np.concatenate([radii, r2])
            self.arena = (ax, ay)
            if min(ax[1] - ax[0], ay[1] - ay[0]) <= self.safety_radius + 2.0 * self.l:
                raise ValueError(f"{fn}: arena must be wider than 2 (R_s / 2 + l) = "
                                 f"{self.safety_radius + 2.0 * self.l:g} m in x and y, got {arena!r}")
        # the fastest a control point can go: the speed polygon, and the wheel rhombus
        vmax = math.inf if self.max_speed is None else self.max_speed
        if self.wheels:
            vmax = min(vmax, unicycle.wheel_max_speed(self.l, self.track_width, self.wheel_speed_limit))
        self.r_safe = self.safety_radius + 2.0 * self.l
        if self.dt is not None:  # discrete-time invariance between calls dt apart (docs/design.md 1.6)
            broken = invariance(self.gamma, self.class_k, self.dt, vmax, self.r_safe)
            if broken:
                raise ValueError(f"{fn}: gamma must satisfy {broken} so the safety barrier stays invariant between "
                                 f"calls (dt = {self.dt:g} s), got {gamma!r}")
        self.geometry = R.Geometry.build(
            safety_radius=self.safety_radius, projection=self.l, gamma=self.gamma, class_k=class_k, vmax=vmax,
            rate=None if self.dt is None else 1.0 / self.dt, arena=self.arena, obstacle_centers=centres,
            obstacle_radii=radii, speed_bound=None if self.max_speed is None else "polygon",
            polygon_sides=self.polygon_sides,
            wheels=(self.l, self.track_width, self.wheel_speed_limit) if self.wheels else None,
            slack_weight=self.slack_weight)
        self._solver: Solver | None = None
        self._assembler = QPAssembler()  # keeps the problem's structure while it is unchanged
        self.solves = 0
        self.fallbacks = 0
        self.last_problem: QPProblem | None = None  # for replay (QPProblem.save)

    def __repr__(self) -> str:
        return (f"<{self.name} R_s={self.safety_radius:g} m gamma={self.gamma:g} ({self.class_k}) "
                f"max_speed={self.max_speed} l={self.l:g}>")

    # -- inputs and outputs ------------------------------------------------------------------------
    def _state(self, x) -> np.ndarray:
        """x as (N, 3) poses (yaw 0 for single integrators)."""
        x = np.asarray(x, dtype=float)
        width = 3 if self.unicycle else 2
        what = "poses (N, 3) [x m, y m, yaw rad]" if self.unicycle else "positions (N, 2) [x m, y m]"
        if x.ndim != 2 or x.shape[1] != width or len(x) < 1:
            hint = " (a Robotarium-style (rows, N) array: pass x.T)" if x.ndim == 2 and x.shape[0] == width else ""
            raise ValueError(f"{self.name}: x must be {what}, got shape {x.shape}{hint}")
        if not np.isfinite(x).all():
            raise ValueError(f"{self.name}: x is not finite for robot(s) "
                             f"{', '.join(map(str, np.flatnonzero(~np.isfinite(x).all(axis=1))))}")
        return x if self.unicycle else np.concatenate([x, np.zeros((len(x), 1))], axis=1)

    def _nominal(self, u_nom, n: int) -> np.ndarray:
        u_nom = np.asarray(u_nom, dtype=float)
        what = "(N, 2) [v m/s, omega rad/s]" if self.unicycle else "(N, 2) [v_x, v_y] m/s"
        if u_nom.shape != (n, 2):
            hint = " (a Robotarium-style (2, N) array: pass u.T)" if u_nom.shape == (2, n) else ""
            raise ValueError(f"{self.name}: u_nom must be {what} for the {n} robots of x, got shape "
                             f"{u_nom.shape}{hint}")
        if not np.isfinite(u_nom).all():
            raise ValueError(f"{self.name}: u_nom is not finite for robot(s) "
                             f"{', '.join(map(str, np.flatnonzero(~np.isfinite(u_nom).all(axis=1))))}")
        return u_nom

    def _to_point(self, poses: np.ndarray, u_nom: np.ndarray) -> np.ndarray:
        """Nominal commands as control-point velocities (N, 2) m/s."""
        if not self.unicycle:
            return u_nom
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        v, w = u_nom[:, 0], u_nom[:, 1] * self.l
        return np.stack([c * v - s * w, s * v + c * w], axis=1)

    def _to_command(self, poses: np.ndarray, u: np.ndarray) -> np.ndarray:
        if not self.unicycle:
            return u
        wheels = (self.track_width, self.wheel_speed_limit) if self.wheels else (0.0, math.inf)  # inf: no clip
        return unicycle.to_unicycle(u, poses[:, 2], self.l, *wheels)

    # -- rows ---------------------------------------------------------------------------------------
    def _safety_rows(self, p: np.ndarray) -> list[Rows]:
        """The pairs within the exact cull distance (every pair without a speed bound)."""
        n, cull = len(p), self.geometry.cull_pairs
        if n < 2:
            return []
        if math.isfinite(cull):
            pairs = R.pairs_within(p, cull)
        else:
            pairs = np.stack(np.triu_indices(n, 1), axis=1).astype(np.int64)
        d = barriers.pair_offsets(p, pairs)
        return R.safety_rows(self.geometry, pairs, d, barriers.safety_h(p, pairs, self.r_safe, d))

    # -- one call -------------------------------------------------------------------------------------
    def __call__(self, x, u_nom) -> tuple[np.ndarray, FilterStatus]:
        """x: positions (N, 2) m (si) or poses (N, 3) [x m, y m, yaw rad] (uni); u_nom: (N, 2)
        nominal velocities m/s (si) or [v m/s, omega rad/s] (uni). Returns (u, status): the safe
        commands in u_nom's form and a `FilterStatus`."""
        poses = self._state(x)
        u_nom = self._nominal(u_nom, len(poses))
        return self._filter(poses, u_nom, [])

    def _filter(self, poses: np.ndarray, u_nom: np.ndarray, extra: list[Rows],
                pairs: tuple[PairStatus, ...] = ()) -> tuple[np.ndarray, FilterStatus]:
        n = len(poses)
        p = unicycle.control_points(poses, self.l)
        u_pt = self._to_point(poses, u_nom)
        geo = self.geometry
        rows = self._safety_rows(p) + R.obstacle_rows(geo, p) + list(extra)
        rows += R.speed_rows(geo, np.full(n, math.inf if self.max_speed is None else self.max_speed))
        rows += R.wheel_rows(geo, poses)
        x_l, x_u, walls = R.bounds(geo, p)
        rows += walls
        problem = self._assembler.build(u_pt, rows, x_l, x_u, self.slack_weight)
        self.last_problem = problem
        recovering = tuple(problem.recovering())
        dist, h_min = _closest(poses[:, :2], self.safety_radius)

        def status(ok, name, slack, binding, braked=(), ms=0.0):
            if pairs and slack is not None:  # each pair's row is tagged by its index
                by_pair = problem.tagged_slack(slack, ("reconnect", "hold"), len(pairs)).tolist()
                reports = tuple(replace(ps, slack=by_pair[k]) for k, ps in enumerate(pairs))
            else:
                reports = pairs
            total = 0.0 if slack is None else float(slack.sum())
            return FilterStatus(ok, name, total, dist, h_min, binding, recovering, tuple(braked), reports, ms)

        z0 = np.concatenate([u_pt.reshape(-1), np.zeros(problem.n_slack)])
        gz = problem.rows_at(z0)
        if (np.all(problem.h_l <= gz) and np.all(gz <= problem.h_u) and np.all(problem.x_l <= z0)
                and np.all(z0 <= problem.x_u)):
            # u_nom meets every row with zero slack: it is the optimum (the cost is 0 there)
            binding = problem.count_rows(problem.binding_at(gz))
            return u_nom.copy(), status(True, "nominal", np.zeros(problem.n_rows), binding)
        self.solves += 1
        if self._solver is None or self._solver.dense != (n <= DENSE_MAX_ROBOTS):
            self._solver = Solver(n <= DENSE_MAX_ROBOTS)
        sol = R.solve_with_fallback(problem, dense=self._solver.dense, dense_max=DENSE_MAX_ROBOTS, solver=self._solver)
        if sol.ok:
            return self._to_command(poses, sol.u), status(True, sol.status, sol.slack,
                                                          problem.count_rows(sol.binding), (), sol.solve_ms)
        # refused (inputs are checked: a bug, never silent), or failed: each cluster of coupled
        # robots was solved alone, and those of a cluster that failed too are braked
        self._failed(sol.error or f"QP {sol.status} ({problem.n_rows} rows); braking robots {sol.braked or 'none'}")
        cmd = self._to_command(poses, sol.u)
        cmd[sol.braked] = 0.0
        return cmd, status(not sol.braked, sol.status, sol.slack, {}, sol.braked, sol.solve_ms)

    def _failed(self, what: str) -> None:
        self.fallbacks += 1
        if self.fallbacks == 1 or self.fallbacks % 100 == 0:
            log.warning("%s: %s (fallback %d)", self.name, what, self.fallbacks)


def _closest(centres: np.ndarray, radius: float) -> tuple[float, float]:
    """(smallest pair distance m, its h_s = d^2 - R_s^2 m^2); (inf, inf) for one robot."""
    n = len(centres)
    if n < 2:
        return math.inf, math.inf
    if n <= SMALL_TEAM:
        i, j = np.triu_indices(n, 1)
        d = float(np.sqrt(np.min(np.sum((centres[i] - centres[j]) ** 2, axis=1))))
    else:
        d = float(cKDTree(centres).query(centres, k=2)[0][:, 1].min())
    return d, d * d - radius * radius


def si_barrier_certificate(safety_radius: float = 0.4, gamma: float = 2.0, max_speed: float | None = None, *,
                           arena=None, obstacles: Sequence = (), class_k: str = "linear", dt: float | None = None,
                           polygon_sides: int = 12, slack_weight: float = 1.0e4) -> SafetyFilter:
    """A safety filter for single integrators (x_dot_i = u_i): `filter(x, u_nom) -> (u, status)`
    with x (N, 2) positions (m), u_nom and u (N, 2) velocities (m/s).

    safety_radius: R_s, the least distance between two robots' centres (m). gamma: the class-K
    gain (linear form dh + gamma h >= 0: 1/s; cubic form gamma h^3). max_speed: ||u_i|| bound
    (m/s) as an inscribed regular polygon of polygon_sides (even) sides, None for none (then
    every pair gets a row; with a bound, pairs beyond the exact cull distance that cannot bind
    are left out). arena: ((x_min, x_max), (y_min, y_max)) m or an `world.Arena`, the walls keep
    the centres R_s / 2 inside; obstacles: discs as ((x, y), radius) m (or `world.Obstacle`),
    kept R_s / 2 clear. dt: the period of the caller's loop (s), if known: checks that the
    barrier stays invariant between calls (gamma dt <= 1) and caps the walls' gain at 1 / dt.
    slack_weight: W >= 100 of the slacked rows (recovery rows of violated barriers cost 100 W).
    """
    return SafetyFilter("si_barrier_certificate", safety_radius=safety_radius, gamma=gamma, class_k=class_k,
                        max_speed=max_speed, arena=arena, obstacles=obstacles, dt=dt, polygon_sides=polygon_sides,
                        slack_weight=slack_weight)


def uni_barrier_certificate(safety_radius: float = 0.4, gamma: float = 2.0, projection: float = 0.1,
                            max_speed: float | None = None, *, track_width: float | None = None,
                            wheel_speed_limit: float | None = None, arena=None, obstacles: Sequence = (),
                            class_k: str = "linear", dt: float | None = None, polygon_sides: int = 12,
                            slack_weight: float = 1.0e4) -> SafetyFilter:
    """A safety filter for unicycles: `filter(poses, cmd_nom) -> (cmd, status)` with poses
    (N, 3) [x m, y m, yaw rad] of the robot centres (the middle of the wheel axle) and commands
    (N, 2) [v m/s, omega rad/s].

    projection: l, the control point l ahead of the axle (m) that the QP steers (a single
    integrator); the control points are kept R_s + 2 l apart so the centres stay R_s apart.
    max_speed: bound on the control point's speed (m/s), None for none. track_width (m) and
    wheel_speed_limit (m/s at the rim), together or not at all: the wheel limit
    |v +- omega track / 2| <= wheel_speed_limit as QP rows (and a final clip against solver
    tolerance). The other parameters as in `si_barrier_certificate`.
    """
    return SafetyFilter("uni_barrier_certificate", safety_radius=safety_radius, gamma=gamma, class_k=class_k,
                        max_speed=max_speed, arena=arena, obstacles=obstacles, dt=dt, polygon_sides=polygon_sides,
                        slack_weight=slack_weight, projection=projection, track_width=track_width,
                        wheel_speed_limit=wheel_speed_limit)


# ------------------------------------------------------------------------------------------------
# The reconnection filter


@dataclass
class _Edge(EdgeStatus):
    """A pair's life cycle (the scheduler's `EdgeStatus`, `scheduler.advance`), with its trigger time (s)."""

    trigger_time: float = 0.0


class ReconnectionFilter:
    """A safety filter plus the prescribed-time reconnection rows of chosen pairs (stateful):
    `filter(t, x, u_nom) -> (u, FilterStatus)`, x and u as the safety filter takes them.

    Each pair (i, j) (row indices of x) goes waiting -> active -> connected -> done. At the first
    call with t >= its trigger time it triggers (tau = that t, h_tau = h_c then, Tp fixed by the
    law: eq. 15 for adaptive_ptcbf), unless it is already in range (then it is connected at
    once). While active it has the row dh_c + b(h_c, t - tau) >= 0 (slacked: slack voids the
    promise and is reported); once the robot centres are within R_c it is connected and, for
    `hold` seconds, kept within R_c - 2 l - hold_margin by the hold row dh_c + kappa(h_c) >= 0;
    then it is done (re-arm it with `trigger`). Calls must come in time order.
    """

    def __init__(self, safety: SafetyFilter, *, comm_range: float, c: float, rho: float, alpha: float, m: int = 2,
                 policy: str = "adaptive_ptcbf", pairs: Sequence = (), trigger_times: Sequence | None = None,
                 hold: float = 0.0, hold_margin: float = 0.05, mu_cap: float = 1.0e4):
        fn = "reconnection_filter"
        if not isinstance(safety, SafetyFilter):
            raise ValueError(f"{fn}: safety must be a filter from si_barrier_certificate or uni_barrier_certificate, "
                             f"got {safety!r}")
        self.safety = safety
        self.comm_range = _number(fn, "comm_range", comm_range)
        c = _number(fn, "c", c)
        rho = _number(fn, "rho", rho, high=1.0, high_open=True)
        alpha = _number(fn, "alpha", alpha)
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 2 or m > 64 or m % 2:
            raise ValueError(f"{fn}: m must be a positive even integer (2, 4, ... 64), got {m!r}")
        try:
            pol = Policy.parse(policy) if isinstance(policy, str) else policy
        except PolicyError as exc:
            raise ValueError(f"{fn}: policy must be {exc}, got {policy!r}") from None
        if not isinstance(pol, Policy) or not pol.schedules:
            raise ValueError(f"{fn}: policy must be one with a reconnection law (adaptive_ptcbf, ptcbf:<Tp s>, "
                             f"ftcbf), got {policy!r}")
        self.hold = _number(fn, "hold", hold, low_open=False)
        self.hold_margin = _number(fn, "hold_margin", hold_margin, low_open=False)
        mu_cap = _number(fn, "mu_cap", mu_cap, low=1.0 + alpha)
        self.law = ReconnectionLaw.for_policy(pol, c, rho, alpha, int(m), mu_cap)
        self.policy = pol
        l = safety.l
        self.comm_radius_ctrl = self.comm_range - 2.0 * l  # R_c - 2 l: control points in range -> centres in range
        self.hold_radius_ctrl = self.comm_radius_ctrl - self.hold_margin
        if self.hold_radius_ctrl <= safety.r_safe:
            raise ValueError(f"{fn}: comm_range must exceed R_s + 4 l + hold_margin = "
                             f"{safety.safety_radius + 4 * l + self.hold_margin:g} m, got {comm_range!r}")
        self.edges: list[_Edge] = []
        pairs = list(pairs)
        if trigger_times is None:
            trigger_times = [0.0] * len(pairs)
        trigger_times = list(trigger_times)
        if len(trigger_times) != len(pairs):
            raise ValueError(f"{fn}: trigger_times must give one time per pair ({len(pairs)}), got "
                             f"{len(trigger_times)}")
        for pair, when in zip(pairs, trigger_times):
            self.trigger(pair, when)
        self._t: float | None = None

    def _pair(self, pair) -> tuple[int, int]:
        try:
            i, j = (int(v) for v in pair)
            ok = all(float(v) == int(v) and not isinstance(v, bool) for v in pair)
        except (TypeError, ValueError):
            ok = False
        if not ok or i < 0 or j < 0 or i == j:
            raise ValueError(f"reconnection_filter: pairs must be (i, j) of two different robot indices >= 0, "
                             f"got {pair!r}")
        return (min(i, j), max(i, j))

    def trigger(self, pair, t: float) -> None:
        """Reconnect `pair` (robot indices (i, j)) from time t (s) on: a new pair, or one that is
        done or waiting again. Raises ValueError if the pair is active or connected."""
        pair = self._pair(pair)
        when = _number("reconnection_filter", "trigger time", t, low=None)
        for e in self.edges:
            if e.edge == pair:
                if e.state in (ACTIVE, CONNECTED):
                    raise ValueError(f"reconnection_filter: pair {pair} is {e.state}; trigger it again once done")
                e.reset(apart=True)
                e.trigger_time = when
                return
        self.edges.append(_Edge(pair, trigger_time=when))

    @property
    def pairs(self) -> tuple[PairStatus, ...]:
        """Every pair's state after the last call (h is that call's; NaN before the first)."""
        return self._reports(np.full(len(self.edges), np.nan))

    def _reports(self, h: np.ndarray) -> tuple[PairStatus, ...]:
        return tuple(PairStatus(e.edge, e.state, float(h[k]), e.trigger_time, e.tau, e.h_tau, e.tp, e.connected_at)
                     for k, e in enumerate(self.edges))

    def __call__(self, t: float, x, u_nom) -> tuple[np.ndarray, FilterStatus]:
        """One tick at time t (s): x and u_nom as the safety filter takes them. Returns (u, status);
        status.pairs reports each pair (h, trigger, Tp, slack)."""
        t = _number("reconnection_filter", "t", t, low=None)
        if self._t is not None and t < self._t:
            raise ValueError(f"reconnection_filter: t must not go back in time (last call at {self._t:g} s, "
                             f"got {t:g} s)")
        self._t = t
        s = self.safety
        poses = s._state(x)
        u_nom = s._nominal(u_nom, len(poses))
        n = len(poses)
        for e in self.edges:
            if max(e.edge) >= n:
                raise ValueError(f"reconnection_filter: pairs must index the {n} robots of x, got {e.edge}")
        p = unicycle.control_points(poses, s.l)
        pairs = np.array([e.edge for e in self.edges], dtype=np.int64).reshape(-1, 2)
        h = barriers.comm_h(p, pairs, self.comm_radius_ctrl)
        in_range = np.linalg.norm(poses[pairs[:, 0], :2] - poses[pairs[:, 1], :2], axis=1) <= self.comm_range
        for k, e in enumerate(self.edges):  # the scheduler's life cycle, triggered by the pair's time
            if e.state != WAITING or t >= e.trigger_time:
                advance(e, t, float(h[k]), bool(in_range[k]), True, self.hold, self.law)
        rows: list[Rows] = []
        active = [k for k, e in enumerate(self.edges) if e.state == ACTIVE]
        if active:
            rows.append(R.reconnection_rows(self.law, p, pairs, h, t, active, self.edges))
        held = [k for k, e in enumerate(self.edges) if e.state == CONNECTED]
        if held:
            idx = np.array(held)
            rows.append(R.hold_rows(s.geometry, p, pairs[idx], self.hold_radius_ctrl, idx))
        return s._filter(poses, u_nom, rows, self._reports(h))


def reconnection_filter(safety: SafetyFilter, *, comm_range: float, c: float, rho: float, alpha: float, m: int = 2,
                        policy: str = "adaptive_ptcbf", pairs: Sequence = (), trigger_times: Sequence | None = None,
                        hold: float = 0.0, hold_margin: float = 0.05, mu_cap: float = 1.0e4) -> ReconnectionFilter:
    """A `ReconnectionFilter`: `safety` (a filter from `si_barrier_certificate` or
    `uni_barrier_certificate`) plus the reconnection rows of `pairs` from their `trigger_times`
    (s; default 0: at the first call). `trigger(pair, t)` adds or re-arms a pair later.

    comm_range: R_c, the radio range between robot centres (m). c > 0, rho in (0, 1), alpha > 0,
    m a positive even integer: the adaptive PT-CBF of the paper, b = c mu(s) sign(h) |h|^rho with
    mu(s) = (Tp / (Tp - s))^m + alpha and Tp = |h(tau)|^(1-rho) / (c (1-rho) (1+alpha)) (eq. 13-15).
    policy: "adaptive_ptcbf", "ptcbf:<Tp s>" (fixed Tp, linear in h) or "ftcbf" (finite time).
    hold: seconds a connected pair is kept in range (within R_c - hold_margin), 0 to release it
    at contact, math.inf to keep it. mu_cap: mu(t) is capped there (> 1 + alpha).
    """
    return ReconnectionFilter(safety, comm_range=comm_range, c=c, rho=rho, alpha=alpha, m=m, policy=policy,
                              pairs=pairs, trigger_times=trigger_times, hold=hold, hold_margin=hold_margin,
                              mu_cap=mu_cap)
