"""The coordinator process: the reconnection scheduler and the joint QP for the whole team.

It keeps the latest valid state and nominal of every robot, runs `Controller.step` once per
world tick and publishes one `robot/<id>/cmd` per robot and a `coord/status` record.

* lockstep: tick k is computed once the states of tick k of every robot and their nominals are
  in. A nominal that does not come (its agent is gone, or it is `nominal_wait` late) falls back
  to zero velocity, counted. A tick the world re-publishes is answered with the same commands.
* realtime: a tick is computed as soon as every robot's state of the newest world tick is in
  (and the nominals, or a short grace), at the latest `1.5 dt` after the previous one. A robot
  whose state is older than `runtime.state_timeout` is stale: kept in the QP at its last known
  position, grown by how far it could have moved, commanded zero. Both are counted and named in
  the status record.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from distrecon import keys, schemas
from distrecon.bus import Bus
from distrecon.config import World
from distrecon.controller import Controller
from distrecon.node import Node
from distrecon.policies import Policy
from distrecon.world_node import Clock

log = logging.getLogger(__name__)

NOMINAL_WAIT = 2.0  # s of wall time a lockstep tick waits for a live agent's nominal


class CoordinatorNode(Node):
    def __init__(self, world: World, bus: Bus, clock: Clock, policy: Policy | None = None):
        super().__init__(world, bus, "coordinator")
        self.clock = clock
        self.policy = policy or world.reconnection.policy
        self.ctrl = Controller(world, self.policy)
        n = world.n
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.modes = [r.dynamics for r in world.robots]
        self.poses = np.array([r.start for r in world.robots], dtype=float).reshape(n, 3)
        self.state_seq = np.full(n, -1)
        self.state_stamp = np.zeros(n)
        self.state_rx = np.full(n, -math.inf)  # monotonic receipt time of the last valid state
        self.u_nom = np.zeros((n, 2))
        self.nominal_seq = np.full(n, -1)
        self.tick = -1  # the last world tick answered
        self.last_tick = int(round(world.duration * world.control.rate)) - 1  # the final state needs no command
        self.answer: list[tuple[str, dict]] = []  # what was published for self.tick
        self.ended = False
        self.started = time.monotonic()
        for pattern in ("robot/*/state", "robot/*/nominal", keys.run_end()):
            self.subscribe(pattern)

    # --- inputs -------------------------------------------------------------------------------
    def on_message(self, key: str, payload: bytes) -> None:
        kind, robot = keys.kind(key)
        if kind == "state":
            msg = self.decode(key, payload, schemas.ROBOT_STATE)
            if msg is None:
                return
            i = self.index[robot]
            seq = msg["header"]["seq"]
            if seq == self.tick and self.clock.kind == "lockstep" and self.answer:
                self._republish()
                return
            if seq < self.state_seq[i]:
                self.count("rejected.old_state")
                return
            self.poses[i] = msg["pose"]
            self.state_seq[i], self.state_stamp[i] = seq, msg["header"]["stamp"]
            self.state_rx[i] = time.monotonic()
        elif kind == "nominal":
            msg = self.decode(key, payload, schemas.NOMINAL)
            if msg is None:
                return
            i = self.index[robot]
            if msg["header"]["seq"] >= self.nominal_seq[i]:
                self.u_nom[i] = msg["u"]
                self.nominal_seq[i] = msg["header"]["seq"]
        elif kind == "end":
            self.ended = self.decode(key, payload, schemas.RUN_END) is not None

    def _republish(self) -> None:
        self.count("ticks_republished")
        for key, msg in self.answer:
            self.publish(key, msg)

    # --- the tick -----------------------------------------------------------------------------
    def compute(self, k: int, t: float, stale_age: np.ndarray, missing: np.ndarray) -> None:
        u_nom = np.where(missing[:, None], 0.0, self.u_nom)
        step = self.ctrl.step(t, self.poses, u_nom, stale_age)
        if step.fallback:
            self.count("fallbacks")
        stale = np.flatnonzero(stale_age > 0)
        if len(stale):
            self.count("stale_state_ticks")
        if missing.any():
            self.count("missing_nominal_ticks")
        self.count("ticks")
        answer = []
        for i, rid in enumerate(self.world.ids):
            answer.append((keys.cmd(rid), schemas.command(rid, k, t, self.modes[i], step.commands[i], k)))
        answer.append((keys.status(), schemas.coord_status(
            k, t, k, str(self.policy), self.ctrl.scheduler.window, u_nom, step, self.world.ids,
            stale=stale.tolist(), missing_nominal=np.flatnonzero(missing).tolist())))
        for key, msg in answer:
            self.publish(key, msg)
        self.tick, self.answer = k, answer

    def _lockstep_ready(self, waited_since: float | None) -> tuple[bool, np.ndarray]:
        """Is tick self.tick + 1 ready? Returns (ready, nominal missing mask)."""
        k = self.tick + 1
        if not np.all(self.state_seq == k):
            return False, np.zeros(self.world.n, bool)
        missing = self.nominal_seq != k
        if not missing.any():
            return True, missing
        agents_gone = np.array([keys.agent_name(r) not in self.alive for r in self.world.ids])
        if np.all(~missing | agents_gone):
            return True, missing
        late = waited_since is not None and time.monotonic() - waited_since > NOMINAL_WAIT
        return late, missing

    def run(self) -> int:
        self.announce()
        complete_at = None  # when the current tick's states were all in
        while not self.stop.is_set() and not self.ended:
            ev = self.next_event(0.01 if complete_at is not None else 0.05)
            if ev is not None and ev[0] == "msg":
                self.on_message(ev[1], ev[2])
            if self.clock.kind == "lockstep":
                k = self.tick + 1
                if k > self.last_tick:
                    continue
                if complete_at is None and np.all(self.state_seq == k):
                    complete_at = time.monotonic()
                ready, missing = self._lockstep_ready(complete_at)
                if ready:
                    if missing.any():
                        log.warning("tick %d: no nominal from %s; using zero velocity", k,
                                    ", ".join(self.world.ids[i] for i in np.flatnonzero(missing)))
                    self.compute(k, float(self.state_stamp[0]), np.zeros(self.world.n), missing)
                    complete_at = None
            else:
                complete_at = self._realtime_tick(complete_at)
            self.publish_status(float(self.state_stamp.max()))
        self.publish_status(float(self.state_stamp.max()), final=True)
        return 0

    def _realtime_tick(self, complete_at: float | None) -> float | None:
        now = time.monotonic()
        dt = self.world.control.dt
        newest = int(self.state_seq.max())
        if newest <= self.tick or newest > self.last_tick:
            return complete_at
        age = now - self.state_rx
        age = np.where(np.isfinite(age), age, now - self.started)
        stale = age > self.world.runtime.state_timeout
        fresh = ~stale
        all_in = np.all(self.state_seq[fresh] == newest)
        if all_in and complete_at is None:
            complete_at = now
        nominal_in = np.all(self.nominal_seq[fresh] >= newest)
        waited = complete_at is not None and now - complete_at > 0.25 * dt
        overdue = self.tick >= 0 and now - self._last_compute > 1.5 * dt
        if not ((all_in and (nominal_in or waited)) or overdue):
            return complete_at
        missing = self.nominal_seq < 0
        start = time.perf_counter()
        self.compute(newest, float(self.state_stamp.max()), np.where(stale, age, 0.0), missing)
        if time.perf_counter() - start > dt:
            self.count("overruns")
        self._last_compute = now
        return None

    _last_compute = 0.0


def main(world: World, bus: Bus, clock: Clock, policy: Policy | None = None) -> int:
    node = CoordinatorNode(world, bus, clock, policy)
    node.install_signal_handlers()
    return node.run()
