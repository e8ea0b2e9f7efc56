"""The coordinator, pure: what it knows of every robot, and one control tick.

It keeps the newest valid state, nominal and exchange report of every robot (with the stamp and
the local receipt time of each) and, once per tick, runs `Controller.step` and returns the
commands and the status record to publish (the status last: the channel takes it as the end of
the coordinator's tick).

Staleness: in realtime a state is as old as the time since it was received here (no clock is
shared with the robots); in lockstep through the channel, as old as the simulated time since its
stamp. A robot whose state is older than `runtime.state_timeout` is stale; a nominal that old (or
never heard of) counts as missing and is taken as zero velocity.

Delay: a state a ticks old describes the robot a ticks ago, and the command computed now will
reach it about a ticks from now (the downlink is taken to be as slow as the uplink). Meanwhile
the robot runs the commands already sent. `predict` integrates each robot's last state through
those commands (the last 2a ticks of them) with the exact kinematic model, so the QP plans from
where the robot will be when the new command acts (a CBF on stale positions is not safe: with
200 ms each way, robots collided). What prediction cannot see (lost commands, the physics) is
covered by `runtime.delay_margin`.

With `hold.release = "exchange"`, a connected edge is released once both of its agents have
reported, since it connected, that they are in sync with each other.
"""

from __future__ import annotations

import math

import numpy as np

from distrecon.control.controller import Controller
from distrecon.control.unicycle import advance_team
from distrecon.protocol import keys, schemas
from distrecon.world.model import World
from distrecon.world.policy import Policy


class CoordinatorCore:
    def __init__(self, world: World, policy: Policy | None = None):
        self.world = world
        self.policy = policy or world.reconnection.policy
        self.ctrl = Controller(world, self.policy)
        n = world.n
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.modes = [r.dynamics for r in world.robots]
        self.poses = np.array([r.start for r in world.robots], dtype=float).reshape(n, 3)
        self.state_seq = np.full(n, -1)
        self.state_stamp = np.zeros(n)
        self.state_rx = np.full(n, -math.inf)
        self.u_nom = np.zeros((n, 2))
        self.nominal_seq = np.full(n, -1)
        self.nominal_stamp = np.full(n, -math.inf)
        self.nominal_rx = np.full(n, -math.inf)
        self.reports: dict[tuple[int, int], tuple[float, bool]] = {}  # (reporter, peer) -> (stamp, in sync)
        self.tick = -1
        self.answer: list[tuple[str, dict]] = []
        self.sent: dict[int, np.ndarray] = {}  # tick -> the commands published then, (N, 2)
        self.is_unicycle = np.array(world.unicycle_mask)

    # --- inputs: each returns False for a message too old to use ------------------------------
    def on_state(self, msg: dict, received: float) -> bool:
        i = self.index[msg["header"]["robot"]]
        if msg["header"]["seq"] < self.state_seq[i]:
            return False
        self.poses[i] = msg["pose"]
        self.state_seq[i], self.state_stamp[i], self.state_rx[i] = msg["header"]["seq"], msg["header"]["stamp"], received
        return True

    def on_nominal(self, msg: dict, received: float) -> bool:
        i = self.index[msg["header"]["robot"]]
        if msg["header"]["seq"] < self.nominal_seq[i]:
            return False
        self.u_nom[i] = msg["u"]
        self.nominal_seq[i], self.nominal_stamp[i], self.nominal_rx[i] = (msg["header"]["seq"], msg["header"]["stamp"],
                                                                           received)
        return True

    def on_exchange(self, msg: dict) -> None:
        i = self.index[msg["header"]["robot"]]
        stamp = msg["header"]["stamp"]
        for p in msg["peers"]:
            j = self.index.get(p["peer"])
            if j is not None and stamp >= self.reports.get((i, j), (-math.inf, False))[0]:
                self.reports[(i, j)] = (stamp, p["in_sync"])

    # --- ages ---------------------------------------------------------------------------------
    def ages_by_stamp(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(state age, nominal age) in simulated seconds at time t (lockstep through a channel)."""
        return np.where(self.state_seq >= 0, t - self.state_stamp, t), t - self.nominal_stamp

    def ages_by_receipt(self, now: float, started: float) -> tuple[np.ndarray, np.ndarray]:
        """(state age, nominal age) in local seconds since receipt (realtime)."""
        state = np.where(np.isfinite(self.state_rx), now - self.state_rx, now - started)
        return state, now - self.nominal_rx

    # --- one tick -----------------------------------------------------------------------------
    def released(self) -> np.ndarray:
        """(E,) bool: both agents' latest reports about each other, made since the edge
        connected, say they are in sync."""
        out = np.zeros(len(self.ctrl.scheduler.edges), bool)
        for k, e in enumerate(self.ctrl.scheduler.edges):
            if e.connected_at is None:
                continue
            a, b = e.edge
            ra, rb = self.reports.get((a, b)), self.reports.get((b, a))
            out[k] = bool(ra and rb and ra[1] and rb[1] and min(ra[0], rb[0]) >= e.connected_at - 1e-9)
        return out

    def predict(self, k: int) -> np.ndarray:
        """Poses (N, 3) when tick k's commands will act: each robot's last state advanced through
        the commands sent at ticks s - a ... k - 1, a = k - s its age in ticks (lockstep)."""
        poses = self.poses.copy()
        s = self.state_seq
        live = (s >= 0) & (s < k)
        if not live.any():
            return poses
        first = np.where(live, 2 * s - k, k)  # s - a
        for tick in range(int(first[live].min()), k):
            cmd = self.sent.get(tick)
            move = live & (first <= tick)
            if cmd is not None and move.any():
                poses[move] = advance_team(poses[move], cmd[move], self.world.control.dt, self.is_unicycle[move])[0]
        return poses

    def step(self, k: int, t: float, stale_age: np.ndarray, missing: np.ndarray,
             poses: np.ndarray | None = None, delay: np.ndarray | None = None) -> list[tuple[str, dict]]:
        """Tick k at time t (s). stale_age: (N,) s (0 for fresh robots); missing: (N,) bool,
        nominals taken as zero; poses: (N, 3) to plan from (default the last states; see
        `predict`); delay: (N,) s of loop delay not accounted for by the poses, for the safety
        margins (runtime.delay_margin is added). Returns the commands and the status, in
        publishing order."""
        u_nom = np.where(missing[:, None], 0.0, self.u_nom)
        released = self.released() if self.world.reconnection.hold.release == "exchange" else None
        delay = (np.zeros(self.world.n) if delay is None else np.asarray(delay, float)) + self.world.runtime.delay_margin
        delay = np.where(stale_age > 0, 0.0, delay)  # a stale robot's growth already counts its age
        poses = self.poses if poses is None else poses
        step = self.ctrl.step(t, poses, u_nom, stale_age, released=released, delay=delay)
        self.sent[k] = step.commands.copy()
        self.sent.pop(k - 400, None)
        out = []
        for i, rid in enumerate(self.world.ids):
            out.append((keys.cmd(rid), schemas.command(rid, k, t, self.modes[i], step.commands[i], k)))
        out.append((keys.status(), schemas.coord_status(
            k, t, k, str(self.policy), self.ctrl.scheduler.window, u_nom, step, self.world.ids,
            stale=np.flatnonzero(stale_age > 0).tolist(), missing_nominal=np.flatnonzero(missing).tolist())))
        self.tick, self.answer, self.last_step = k, out, step
        return out

    def stale_and_missing(self, state_age: np.ndarray, nominal_age: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(stale_age for Controller.step, missing nominal mask) under runtime.state_timeout."""
        timeout = self.world.runtime.state_timeout
        stale = state_age > timeout + 1e-9
        return np.where(stale, state_age, 0.0), ~(nominal_age <= timeout + 1e-9)

