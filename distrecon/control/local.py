"""The local safety layer, pure: one robot's own QP when the coordinator's commands do not reach it.

    layer = LocalSafety(world, i)
    step = layer.step(t, pose, u_nom, neighbours)     # pose (3,), u_nom (2,) m/s
    step.command, step.status, step.fallback          # (2,) in the robot's mode

The joint QP's rows (`control/rows.py`, docs/design.md section 1) on one robot's control point p:

    min_u ||u - u_nom||^2 (+ W s)   over u (2,) m/s
    safety, per mesh neighbour j      2 d^T u >= share_j * (2 d^T v_j) - share_j * kappa(h_j),  d = p - q_j
    obstacles and walls               as in the joint QP, robot i alone
    speed polygon, wheel rhombus      as in the joint QP
    reconnection (an active edge)     dh_c + c mu(s) sign(h_c) |h_c|^rho + s >= 0 toward the partner's
                                      last known point (slacked, as in the joint QP)

Each neighbour row is this robot's share (`rows.share`) of the pair's barrier dh + kappa(h) >= 0,
as in decentralised barrier certificates:

* a neighbour on its own local layer (its beacon says so) takes the other half: share 1/2 and
  its velocity left out (each side keeps 2 d^T u >= -kappa / 2; a braking neighbour, u = 0,
  keeps its half whenever h >= 0);
* a neighbour under the coordinator does not know where this robot goes (the coordinator plans
  around a cut-off robot at its last state), so this robot takes the whole row (share 1), with
  the neighbour moving on at the velocity its beacon reported.

What a neighbour may have done since its beacon widens its radius: 2 a_j (age + dt), where it can
be if its velocity changed at the beacon and changes once more before this command ends, capped
at the separation like the joint QP's stale robots (a neighbour heard long ago is a disc this
robot may not come closer to, not one it must flee). Rows whose barrier is already violated
become slacked recovery rows; every hard row admits u = 0, so the QP is feasible but for
numerics, and a failed solve brakes (counted as a fallback).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from distrecon.control import rows as R, unicycle
from distrecon.control.qp import QPAssembler, Rows, Solver
from distrecon.world.model import World


@dataclass(frozen=True)
class Neighbour:
    """What a robot knows of a neighbour from its last beacon: its control point `point` (2,) m
    and that point's velocity `velocity` (2,) m/s at the beacon's stamp, `age` s since that
    stamp, `local` whether it runs on its own local layer, and `speed` its control-point speed
    bound a_j (m/s)."""

    point: np.ndarray
    velocity: np.ndarray
    age: float
    local: bool
    speed: float


@dataclass(frozen=True)
class LocalEdge:
    """An active reconnection kept locally: the partner's last known control point (2,) m, the
    edge's trigger time tau and prescribed time tp (s), as the coordinator fixed them."""

    partner: str
    point: np.ndarray
    tau: float
    tp: float


@dataclass
class LocalStep:
    """One local solve: u (2,) control-point velocity m/s, command (2,) in the robot's mode
    ((vx, vy) m/s or (v m/s, omega rad/s)), the QP's status, whether it fell back to the brake,
    rows per kind, slack on the reconnection row, solve time ms."""

    u: np.ndarray
    command: np.ndarray
    status: str
    fallback: bool
    rows: dict
    slack: float
    solve_ms: float


def control_point_velocity(pose: np.ndarray, twist: np.ndarray, l: float) -> np.ndarray:
    """The velocity (2,) m/s of the point l ahead of a robot with pose [x, y, yaw] and world-frame
    twist [vx, vy, omega]."""
    th, w = float(pose[2]), float(twist[2])
    return np.array([twist[0] - l * w * math.sin(th), twist[1] + l * w * math.cos(th)])


class LocalSafety:
    """Robot `me`'s local QP (see the module docstring). Stateful only for PIQP's setup."""

    def __init__(self, world: World, me: int):
        self.world = world
        self.me = me
        robot = world.robots[me]
        self.unicycle = robot.dynamics == "unicycle"
        self.l = world.projection if self.unicycle else 0.0
        self.mode = robot.dynamics
        self.speed_limit = float(robot.speed_limit)
        self.vmax = R.speed_bounds(world)[0]  # (N,) every robot's largest control-point speed
        self.geometry = R.Geometry.from_world(world, vmax=self.vmax[me])  # obstacles culled at its own speed
        self.dt = world.control.dt
        self.silent = world.runtime.cmd_timeout  # s: a neighbour not heard for longer is a disc
        self.law = R.reconnection_law(world)
        self.solver = Solver(True)
        self.assembler = QPAssembler()  # keeps the problem's structure while it is unchanged
        self.solves = 0
        self.fallbacks = 0

    def neighbour_rows(self, p: np.ndarray, neighbours: list[Neighbour]) -> list[Rows]:
        """The safety rows of robot `me` at control point p (2,) against its neighbours."""
        if not neighbours:
            return []
        # a neighbour heard recently moves on at its velocity; one silent for longer than a command
        # lives is a disc at its last point (its velocity then is not known)
        heard = np.array([nb.age <= self.silent for nb in neighbours])
        v = np.where(heard[:, None], np.array([nb.velocity for nb in neighbours]), 0.0)
        q = np.array([nb.point for nb in neighbours]) + v * np.array([nb.age for nb in neighbours])[:, None]
        d = p[None, :] - q
        sep = np.linalg.norm(d, axis=1)
        reach = np.array([2.0 * nb.speed * (nb.age + self.dt) for nb in neighbours])
        r_safe = self.geometry.r_safe
        radius = np.maximum(r_safe, np.minimum(r_safe + reach, sep))
        h = sep**2 - radius**2
        # the pairs (me = 0, neighbour k + 1), this robot's share of each: half for a neighbour on
        # its own layer (its velocity left out), all of it with a central neighbour's velocity
        local = np.array([nb.local for nb in neighbours])
        n = len(neighbours)
        pairs = np.stack([np.zeros(n, np.int64), np.arange(1, n + 1)], axis=1)
        fraction = np.concatenate([[1.0], np.where(local, R.HALF, 1.0)])  # by robot: 0 is me
        partner_u = np.concatenate([np.zeros((1, 2)), np.where(local[:, None], 0.0, v)])
        return [R.share(r, 0, fraction, partner_u) for r in R.safety_rows(self.geometry, pairs, d, h)]

    def step(self, t: float, pose, u_nom, neighbours: list[Neighbour], edge: LocalEdge | None = None) -> LocalStep:
        """The local command at run time t (s) for the robot at pose [x, y, yaw] (3,) with nominal
        control-point velocity u_nom (2,) m/s; edge: an active reconnection to keep."""
        start = time.perf_counter()
        pose = np.asarray(pose, dtype=float).reshape(3)
        p = unicycle.control_points(pose[None, :], self.l)  # (1, 2)
        geo, a = self.geometry, np.array([self.speed_limit])
        rows = self.neighbour_rows(p[0], neighbours) + R.obstacle_rows(geo, p) + R.speed_rows(geo, a)
        rows += R.wheel_rows(geo, pose[None, :], np.array([self.unicycle]))
        x_l, x_u, walls = R.bounds(geo, p, a)
        rows += walls
        if edge is not None and self.law is not None:  # toward the partner's last known point: this robot's term alone
            d = p - edge.point
            h = np.array([self.world.comm_radius_ctrl**2 - float(d[0] @ d[0])])
            pair = R.reconnection_rows(self.law, np.stack([p[0], edge.point]), np.array([[0, 1]]), h, t, [0], [edge], d)
            rows.append(R.share(pair, 0, 1.0))  # the partner's motion is not known
        problem = self.assembler.build(np.asarray(u_nom, dtype=float).reshape(1, 2), rows, x_l, x_u,
                                       self.world.control.slack_weight)
        self.solves += 1
        sol = R.solve_with_fallback(problem, dense=True, solver=self.solver, split=False)
        if not sol.ok:  # the robot brakes
            self.fallbacks += 1
            return LocalStep(np.zeros(2), np.zeros(2), sol.status, True, problem.count_rows(), 0.0,
                             (time.perf_counter() - start) * 1e3)
        u = sol.u[0]
        slack = float(sol.slack[problem.row_code == 2].sum())  # KINDS.index("reconnect")
        return LocalStep(u, self.to_command(u, pose), sol.status, False, problem.count_rows(), slack,
                         (time.perf_counter() - start) * 1e3)

    def to_command(self, u: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """A control-point velocity (2,) as the robot's command."""
        if not self.unicycle:
            return u.copy()
        return unicycle.to_unicycle(u[None, :], pose[None, 2], *self.geometry.wheels)[0]  # (l, track, wheel limit)
