"""The control core: one call per control tick, no I/O.

    ctrl = Controller(load_world("worlds/patrol5.toml"))
    step = ctrl.step(t, poses, u_nom)       # poses (N, 3) [x, y, yaw]; u_nom (N, 2) m/s
    step.u, step.commands, step.status      # safe velocities, per-robot commands, QP status

Each tick: the scheduler advances the edge life cycle from the control points' h_c and the
nominal velocities; the rows of `control/rows.py` are built for safety (culled exactly with a
KD-tree), obstacles, active reconnections (the policy's law), holds (connected edges, or
MCCST's spanning tree), speed bounds and wheel limits; the joint QP is solved
(`rows.solve_with_fallback`); unicycles get (v, omega) through the near-identity projection.

No robot can freeze the team: a violated barrier (a delayed or glitched state) is a slacked
recovery row (`qp.split_violated`), so every hard row admits u = 0 and the QP stays feasible;
a solve that still fails (numerics) brakes only the robots of a cluster that fails alone,
logged and counted.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import cKDTree

from distrecon.control import barriers, rows as R, shards, unicycle
from distrecon.control.checks import check_world
from distrecon.control.qp import QPAssembler, Rows, Solver
from distrecon.control.rows import speed_bounds  # noqa: F401 - re-exported (metrics, feasibility)
from distrecon.control.scheduler import ACTIVE, CONNECTED, Scheduler
from distrecon.world.model import World
from distrecon.world.policy import Policy

log = logging.getLogger(__name__)

SLACK_TOL = 1e-6  # row units (m^2/s): slack above this counts as used
SKIN = 0.5  # m: the Verlet skin of the safety pair list


@dataclass
class EdgeReport:
    """A union-graph edge at this tick: its life-cycle state, h_c of the control points (m^2),
    the weight w_ij, and the slack its reconnection row (slack) or hold row (hold_slack)
    needed (row units, 0 if it had no such row). Only reconnection slack voids the
    prescribed-time guarantee."""

    edge: tuple[int, int]
    state: str
    h: float
    weight: float
    slack: float = 0.0
    hold_slack: float = 0.0
    tau: float | None = None  # trigger time, s
    tp: float | None = None  # the law's deadline after tau, s
    connected_at: float | None = None  # s


@dataclass
class ControlStep:
    """The result of one tick.

    u: (N, 2) control-point velocities, m/s. commands: (N, 2), (v_x, v_y) m/s for single
    integrators and (v m/s, omega rad/s) for unicycles. status: the solver status
    ("solved", or why it fell back). events: scheduler events of this tick.
    """

    t: float
    u: np.ndarray
    commands: np.ndarray
    status: str
    fallback: bool
    solve_ms: float
    assemble_ms: float
    edges: list[EdgeReport]
    events: list[dict]
    rows: dict[str, int]
    hold_edges: list[tuple[int, int]] = field(default_factory=list)
    slack_total: float = 0.0
    backend: str = ""
    binding: dict[str, int] = field(default_factory=dict)  # rows met with equality, by kind
    recovery: dict[str, int] = field(default_factory=dict)  # violated barriers being recovered, by kind
    recovering: list[int] = field(default_factory=list)  # robots with a recovery row
    fallback_robots: list[int] = field(default_factory=list)  # robots braked because their QP failed
    clusters: int = 0  # clusters solved one by one after the joint solve failed (0: it did not)
    shard: dict | None = None  # a shard's step: {robots (n_I,) global indices, cut: shared rows, share_slack}


class Controller:
    """The coordinator's controller for one world and policy (stateful: the schedule)."""

    def __init__(self, world: World, policy: Policy | None = None):
        self.world = check_world(world)  # WorldError for a world this controller cannot keep safe
        self.policy = policy or world.reconnection.policy
        self.law = R.reconnection_law(world, self.policy)
        self.scheduler = Scheduler(world, self.law, acts=self.policy.schedules)
        self.n = world.n
        self.is_unicycle = np.array(world.unicycle_mask)
        self.all_unicycles = bool(self.is_unicycle.all())
        self.l = world.projection  # the radii are inflated by 2 l for the whole team
        self.l_robot = np.where(self.is_unicycle, self.l, 0.0)  # (N,) control point offset, m
        self.speed_limit = np.array([r.speed_limit for r in world.robots])  # a_i, (N,) m/s
        self.vmax, self.v_inscribed = speed_bounds(world)
        self.geometry = R.Geometry.from_world(world)  # radii, gains, clearances and culls, once
        self.cull_pairs = self.geometry.cull_pairs  # settable: a benchmark keeps every pair
        self._polygon: tuple[bytes, list[Rows]] | None = None  # the speed polygon's rows for the last limits a
        self.dense = self.n <= world.control.dense_max_robots
        self.solver = Solver(self.dense)  # keeps PIQP's setup while the row pattern is unchanged
        self.assembler = QPAssembler()  # keeps the problem's structure while it is unchanged
        self._verlet = None  # (positions, radius, pairs) of the last KD-tree query
        self.solves = 0
        self.fallbacks = 0
        self.slack_ticks = 0
        self.last_failure = None  # the last QPProblem the solver failed on, for replay

    # ---------------------------------------------------------------------------------------
    def _edges_now(self, poses: np.ndarray, u_nom: np.ndarray, stale: np.ndarray):
        """The union edges at these poses: (p (N, 2) control points, their offsets (E, 2), h_c
        (E,) m^2, dh_c along u_nom (E,), the robots' distance (E,) m, live (E,): no stale end)."""
        p = unicycle.control_points(poses, self.l_robot)
        pairs = self.scheduler.pairs
        d_edges = barriers.pair_offsets(p, pairs)  # the union edges' offsets, shared by their rows
        h = barriers.comm_h(p, pairs, self.world.comm_radius_ctrl, d_edges)
        hdot_nom = barriers.comm_h_dot(p, u_nom, pairs, d_edges)
        gap = np.sqrt(barriers.squared_distances(barriers.pair_offsets(poses[:, :2], pairs)))
        live = ~(stale[pairs[:, 0]] | stale[pairs[:, 1]])  # edges with a stale robot wait
        return p, d_edges, h, hdot_nom, gap, live

    def decide(self, t: float, poses: np.ndarray, u_nom: np.ndarray, stale_age: np.ndarray | None = None,
               released: np.ndarray | None = None, lost: np.ndarray | None = None) -> tuple[list[dict], np.ndarray]:
        """The schedule's part of tick t alone: the scheduler advances the edge life cycle (the
        arguments as `step`'s); returns its events and the union edges' h_c (E,) m^2 at these
        poses (what a Schedule reports of each edge). A sharded run's scheduling shard
        calls it, publishes the decisions, then `step(..., decided=events)`, which solves on
        them without deciding again; the other shards take the decisions with
        `Scheduler.restore` and step the same way."""
        poses, u_nom = self._check_inputs(t, poses, u_nom)
        (stale_age,) = self._seconds(stale_age=stale_age)
        _, _, h, hdot_nom, gap, live = self._edges_now(poses, u_nom, stale_age > 0)
        events = self.scheduler.update(t, self.world.control.dt, h, hdot_nom, gap <= self.world.comm_range,
                                       usable=live, released=released,
                                       live=None if lost is None else ~np.asarray(lost, bool).reshape(self.n))
        return events, h

    def step(self, t: float, poses: np.ndarray, u_nom: np.ndarray, stale_age: np.ndarray | None = None,
             released: np.ndarray | None = None, delay: np.ndarray | None = None,
             margin: np.ndarray | None = None, speed_scale: np.ndarray | None = None,
             lost: np.ndarray | None = None, decided: list[dict] | None = None,
             owner: np.ndarray | None = None, shard: int = 0, split: str = "half") -> ControlStep:
        """One control tick at time t (s). poses: (N, 3) [x m, y m, yaw rad] (or (N, 2) for a
        team of single integrators); u_nom: (N, 2) nominal control-point velocities, m/s.

        stale_age: (N,) seconds since each robot's state was last heard of, > 0 for robots whose
        state has gone stale. A stale robot is kept in the QP at its last known position with
        its safety radius grown by how far it could have moved (speed bound x age), its own
        velocity fixed at zero (it is not being controlled), and no reconnection or hold rows;
        its edges neither trigger nor connect. The growth is capped at the current separation
        from each live robot: one already inside the grown disc is asked not to come closer (not
        to flee into others); one closer than R_s plus its margins gets a recovery row (away, as
        fast as it can), never an empty feasible set. Pairs of two stale robots get no row.

        released: (E,) bool per union edge, the agents report their data exchange complete
        (see Scheduler.update).

        delay: (N,) seconds of loop delay the poses do not account for (the caller predicts
        what it can). During it the robot runs commands this QP did not choose, so its safety
        radius grows by speed bound x delay (a robust margin, never capped); it stays controlled.

        margin: (N,) metres added to each robot's share of the safety radii and obstacle
        clearances: what the caller's prediction of the poses cannot know (jitter, loss, model
        error). speed_scale: (N,) in (0, 1], each robot's speed and wheel limits scaled down
        (the caller slows a robot whose uncertainty is too large for the margin).

        lost: (N,) bool, robots whose state has been stale for longer than
        reconnection.lost_after: a window re-planned at this tick (replan = "window") leaves
        them out of its tree. Default: none.

        decided: this tick's scheduler events when the schedule was decided already (`decide`,
        or the scheduling shard's decisions taken with `Scheduler.restore`): the scheduler is
        not advanced again. owner: (N,) int, each robot's shard (sharded runs): only shard
        `shard`'s robots are solved for, exactly inside the shard and with a share of every row
        coupling one of them with a robot of another shard (`control.shards`, `split`); the
        other robots' u and commands are zero, and step.shard says which robots were solved.
        """
        poses, u_nom = self._check_inputs(t, poses, u_nom)
        stale_age, delay, margin = self._seconds(stale_age=stale_age, delay=delay, margin=margin)
        scale = np.ones(self.n) if speed_scale is None else np.asarray(speed_scale, dtype=float).reshape(self.n)
        if not (scale.min() > 0 and scale.max() <= 1):  # NaN fails both
            raise ValueError("speed_scale must be in (0, 1]")
        stale = stale_age > 0
        growth = self.vmax * delay + margin  # delay margins: never capped
        stale_growth = self.vmax * stale_age  # where a stale robot may be: capped at the separation
        t0 = time.perf_counter()
        sched = self.scheduler
        pairs = sched.pairs
        p, d_edges, h, hdot_nom, gap, live = self._edges_now(poses, u_nom, stale)
        if decided is None:
            events = sched.update(t, self.world.control.dt, h, hdot_nom, gap <= self.world.comm_range, usable=live,
                                  released=released, live=None if lost is None else ~np.asarray(lost, bool).reshape(self.n))
        else:
            events = list(decided)

        rows = self._safety_rows(p, growth, stale, stale_growth) + R.obstacle_rows(self.geometry, p, growth)
        reconnect = [k for k, e in enumerate(sched.edges) if e.state == ACTIVE and live[k]] if self.policy.schedules else []
        if reconnect:
            rows.append(R.reconnection_rows(self.law, p, pairs, h, t, reconnect, sched.edges, d_edges))
        if self.policy.kind == "mccst":
            hold_pairs, hold_tags = self._mccst_tree(p, u_nom), None
            hold_pairs = hold_pairs[~(stale[hold_pairs[:, 0]] | stale[hold_pairs[:, 1]])]
        elif self.policy.schedules:
            held = [k for k, e in enumerate(sched.edges) if e.state == CONNECTED and live[k]]
            hold_pairs, hold_tags = pairs[held].reshape(-1, 2), np.array(held, dtype=np.int64)
        else:
            hold_pairs, hold_tags = np.zeros((0, 2), np.int64), None
        if len(hold_pairs):
            d_hold = d_edges[hold_tags] if hold_tags is not None else barriers.pair_offsets(p, hold_pairs)
            rows.append(R.hold_rows(self.geometry, p, hold_pairs, self.world.hold_radius_ctrl, hold_tags, d_hold))
        rows.extend(self._speed_rows(poses, scale))
        x_l, x_u, walls = R.bounds(self.geometry, p, self.speed_limit * scale)
        rows.extend(walls)
        x_l[stale], x_u[stale] = 0.0, 0.0
        if owner is None:
            problem = self.assembler.build(u_nom, rows, x_l, x_u, self.world.control.slack_weight)
            robots, dense, solver = None, self.dense, self.solver
        else:
            sp = shards.shard_problem(u_nom, rows, x_l, x_u, owner, shard, split, fixed=stale)
            problem = self.assembler.build(sp.u_nom, sp.rows, sp.x_l, sp.x_u, self.world.control.slack_weight)
            robots, dense = sp.robots, len(sp.robots) <= self.world.control.dense_max_robots
            if self.solver.dense != dense:
                self.solver = Solver(dense)
            solver = self.solver
        self.last_problem = problem  # for benchmarks and replay
        assemble_ms = (time.perf_counter() - t0) * 1e3

        self.solves += 1
        sol = R.solve_with_fallback(problem, dense=dense, dense_max=self.world.control.dense_max_robots,
                                    solver=solver)
        if robots is not None:  # the shard's solution in the team's indices
            sol = sol.in_team(robots, self.n)
        if not sol.ok:
            self.last_failure = sol.problem
            self.fallbacks += 1
            if sol.error:
                log.error("t=%.3f s: %s; commanding zero velocity", t, sol.error)
            else:
                log.warning("t=%.3f s: QP %s (%d rows, %d clusters solved alone); braking %s (fallback %d)", t,
                            sol.status, problem.n_rows, sol.clusters,
                            ", ".join(self.world.ids[i] for i in sol.braked) or "none", self.fallbacks)
        step = self._result(t, poses, sol.u, sol.status, bool(sol.braked), sol.solve_ms, assemble_ms, h, events,
                            problem, sol.slack, hold_pairs, sol.backend)
        step.fallback_robots, step.clusters = sol.braked, sol.clusters
        if sol.ok:
            step.binding = problem.count_rows(sol.binding)
        if robots is not None:
            step.recovering = [int(robots[i]) for i in step.recovering]
            cross = np.flatnonzero(owner[pairs[:, 0]] != owner[pairs[:, 1]])
            share_slack = sum(step.edges[k].slack + step.edges[k].hold_slack for k in cross.tolist())
            step.shard = {"robots": robots, "cut": sp.cut, "share_slack": float(share_slack)}
        return step

    # ---------------------------------------------------------------------------------------
    def _check_inputs(self, t, poses, u_nom):
        if not (isinstance(t, (int, float, np.floating)) and math.isfinite(t)):
            raise ValueError(f"time must be a finite number of seconds, got {t!r}")
        poses = np.asarray(poses, dtype=float)
        u_nom = np.asarray(u_nom, dtype=float)
        if poses.shape == (self.n, 2):
            if self.is_unicycle.any():
                raise ValueError("poses must be (N, 3) [x, y, yaw]: the team has unicycles")
            poses = np.concatenate([poses, np.zeros((self.n, 1))], axis=1)
        if poses.shape != (self.n, 3):
            raise ValueError(f"poses must have shape ({self.n}, 3), got {poses.shape}")
        if u_nom.shape != (self.n, 2):
            raise ValueError(f"u_nom must have shape ({self.n}, 2), got {u_nom.shape}")
        if np.isfinite(poses).all() and np.isfinite(u_nom).all():
            return poses, u_nom
        for name, arr in (("poses", poses), ("u_nom", u_nom)):
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                who = ", ".join(self.world.ids[k] for k in np.flatnonzero(bad))
                raise ValueError(f"{name} is not finite for robot(s) {who}")
        return poses, u_nom

    def _seconds(self, **values) -> list[np.ndarray]:
        """Each of `values` (None: zeros) as an (N,) array, finite and >= 0 (ValueError naming
        the first that is not); one check for all of them on the way that passes."""
        out = [np.zeros(self.n) if v is None else np.asarray(v, dtype=float).reshape(self.n) for v in values.values()]
        every = np.concatenate(out)
        if not (every.min() >= 0.0 and every.max() < np.inf):  # NaN fails both
            for name, value in zip(values, out):
                if not (value.min() >= 0.0 and value.max() < np.inf):
                    raise ValueError(f"{name} must be finite and >= 0 seconds")
        return out

    def _safety_rows(self, p: np.ndarray, growth: np.ndarray, stale: np.ndarray,
                     stale_growth: np.ndarray) -> list[Rows]:
        """h_s rows for every pair closer than the exact cull distance (docs/design.md, section 1.1).
        growth: (N,) m added to each robot's share of the safety radius (delays, margins), never
        capped: a pair already inside its grown radius gets a recovery row (split_violated).
        stale_growth: (N,) m a stale robot may have moved, capped at the separation. Pairs of
        two stale robots get no row."""
        geo = self.geometry
        if self.n < 2:
            return R.safety_rows(geo, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
        cull = self.cull_pairs
        grown = bool(growth.any() or stale_growth.any())
        if grown:
            cull = barriers.cull_distance(2.0 * geo.vmax, geo.r_safe + 2.0 * float((growth + stale_growth).max()),
                                          geo.gamma, geo.class_k)
        pairs = self._pairs_within(p, cull)
        radius = geo.r_safe
        if grown:
            radius = np.full(len(pairs), geo.r_safe)
            both = stale[pairs[:, 0]] & stale[pairs[:, 1]]
            pairs, radius = pairs[~both], radius[~both]
            radius = radius + growth[pairs[:, 0]] + growth[pairs[:, 1]]
            # where a stale robot may have gone is capped at the separation (a live robot in its
            # disc is asked not to come closer, not to flee into others); the margins are not
            sep = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
            reach = stale_growth[pairs[:, 0]] + stale_growth[pairs[:, 1]]
            radius = np.maximum(radius, np.minimum(radius + reach, sep))
        d = barriers.pair_offsets(p, pairs)
        return R.safety_rows(geo, pairs, d, barriers.safety_h(p, pairs, radius, d))

    def _pairs_within(self, p: np.ndarray, cull: float) -> np.ndarray:
        """Pairs that may be closer than `cull` (m), in a stable order: a Verlet list. The
        KD-tree is queried with cull + SKIN and its pairs kept until some robot has moved more
        than SKIN / 2 since (or the radius changed); a kept pair beyond the exact cull distance
        gets a row that cannot bind, so the answer is the same, and the QP's pattern (PIQP's
        setup) survives several ticks."""
        v = self._verlet
        if v is not None and v[1] >= cull and np.max(np.linalg.norm(p - v[0], axis=1)) <= SKIN / 2:
            return v[2]
        pairs = R.pairs_within(p, cull + SKIN)
        self._verlet = (p.copy(), cull, pairs)
        return pairs

    def _speed_rows(self, poses: np.ndarray, scale: np.ndarray) -> list[Rows]:
        a = self.speed_limit * scale
        key = a.tobytes()
        if self._polygon is None or self._polygon[0] != key:  # the same limits tick after tick
            self._polygon = (key, R.speed_rows(self.geometry, a))
        return self._polygon[1] + R.wheel_rows(self.geometry, poses, self.is_unicycle, scale)

    def _mccst_tree(self, p: np.ndarray, u_nom: np.ndarray) -> np.ndarray:
        """MCCST (Luo, Yi, Sycara 2020): the minimum spanning tree (a forest if the graph is
        disconnected) of the current communication graph with weights -(dh_c(x, u_nom) + gamma h_c^3)."""
        r = self.world.comm_radius_ctrl
        pairs = cKDTree(p).query_pairs(r, output_type="ndarray").astype(np.int64).reshape(-1, 2)
        if len(pairs) == 0:
            return pairs
        h = barriers.comm_h(p, pairs, r)
        weight = -(barriers.comm_h_dot(p, u_nom, pairs) + self.world.safety.gamma * h**3)
        weight = weight - weight.min() + 1.0  # spanning trees all have N-1 edges: a shift keeps the MST
        graph = coo_matrix((weight, (pairs[:, 0], pairs[:, 1])), shape=(self.n, self.n)).tocsr()
        tree = minimum_spanning_tree(graph).tocoo()
        return np.stack([np.minimum(tree.row, tree.col), np.maximum(tree.row, tree.col)], axis=1).astype(np.int64)

    def _result(self, t, poses, u, status, fallback, solve_ms, assemble_ms, h, events, problem,
                slack, hold_pairs, backend) -> ControlStep:
        counts = problem.count_rows()
        n_edges = len(self.scheduler.edges)
        recovery = problem.recovery_mask()
        reconnect_e = hold_e = [0.0] * n_edges  # per edge, the slack its rows took (floats)
        slack_total = 0.0  # reconnection and hold
        if slack is not None and slack.any():
            reconnect_e = problem.tagged_slack(slack, ("reconnect",), n_edges).tolist()
            hold_e = problem.tagged_slack(slack, ("hold",), n_edges).tolist()
            slack_total = float(slack[~recovery].sum())
        if slack_total > SLACK_TOL:
            self.slack_ticks += 1
        if self.l:
            uni = unicycle.to_unicycle(u, poses[:, 2], *self.geometry.wheels)  # (l, track, wheel limit)
            commands = uni if self.all_unicycles else np.where(self.is_unicycle[:, None], uni, u)
        else:
            commands = u.copy()
        h_e = h.tolist()  # floats
        edges = [EdgeReport(e.edge, e.state, h_e[k], float(e.weight), reconnect_e[k], hold_e[k], e.tau, e.tp,
                            e.connected_at) for k, e in enumerate(self.scheduler.edges)]
        if "recovery_counts" not in problem.memo:  # the structure's: the same for every problem that shares it
            problem.memo["recovery_counts"] = problem.count_rows(recovery)
        return ControlStep(t=float(t), u=u, commands=commands, status=status, fallback=fallback,
                           solve_ms=solve_ms, assemble_ms=assemble_ms, edges=edges, events=events,
                           rows=counts, hold_edges=[tuple(e) for e in hold_pairs.tolist()],
                           slack_total=slack_total, backend=backend, recovery=dict(problem.memo["recovery_counts"]),
                           recovering=list(problem.recovering()))
