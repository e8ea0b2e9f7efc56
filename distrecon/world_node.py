"""The world process: an engine simulating the robots, behind the world contract.

It publishes `robot/<id>/state` for every robot of the world file each tick and obeys
`robot/<id>/cmd`: a valid command is applied on receipt; an invalid one (bad schema, wrong robot,
wrong dynamics mode, non-finite, late) is rejected and counted; a robot whose last valid command
is older than `runtime.cmd_timeout` is stopped by the watchdog. After `duration` it publishes
`run/end` and exits.

Clocks:
* lockstep: tick k is at t_k = k dt. The world publishes the states of tick k, waits until the
  commands of tick k are in (re-publishing the states if they are slow to come, so a message
  lost at start-up cannot stall the run), applies them and advances dt. Reproducible, and as
  fast as the slowest process allows.
* realtime: a fixed-rate loop on the monotonic clock; commands are applied when they arrive
  (the engine integrates up to that instant first); late ticks are counted as deadline misses;
  the command latency (state published to command applied) is measured.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from distrecon import keys, schemas
from distrecon.bus import Bus
from distrecon.config import World
from distrecon.kinematic import KinematicWorld
from distrecon.node import Node

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Clock:
    kind: str = "lockstep"  # lockstep | realtime
    resend_after: float = 0.5  # s of wall time before a lockstep tick's states are re-published

    def __post_init__(self):
        if self.kind not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be lockstep or realtime, got {self.kind!r}")


def make_engine(world: World, gui: bool = False):
    """The world engine named by the world file (`engine = ...`): poses, velocities, apply,
    step, advance, close."""
    if world.engine == "kinematic":
        return KinematicWorld(world)
    if world.engine == "pybullet":
        from distrecon.pybullet_engine import PyBulletWorld

        return PyBulletWorld(world, gui=gui)
    raise ValueError(f"world engine {world.engine!r} is not available")


def percentile_ms(values, q: float) -> float:
    return float(np.percentile(np.asarray(values), q) * 1e3) if len(values) else 0.0


class WorldNode(Node):
    def __init__(self, world: World, bus: Bus, clock: Clock, require=None, engine=None):
        super().__init__(world, bus, "world")
        self.clock = clock
        self.engine = engine if engine is not None else make_engine(world)
        self.require = set(require if require is not None
                           else ["coordinator"] + [keys.agent_name(r) for r in world.ids])
        self.dt = world.control.dt
        self.ticks = int(round(world.duration * world.control.rate))
        self.modes = [r.dynamics for r in world.robots]
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.last_cmd = np.full(world.n, -math.inf)  # time of the last valid command per robot
        self.last_tick = np.full(world.n, -1)  # the tick of the last accepted command per robot
        self.stopped = np.ones(world.n, bool)  # held at zero by the watchdog (or never commanded)
        self.pending: dict[int, np.ndarray] = {}  # lockstep: commands received for this tick
        self.state_sent_at: dict[int, float] = {}  # realtime: tick -> monotonic publish time
        self.latency: deque = deque(maxlen=100_000)  # s, state published -> command applied
        self.subscribe("robot/*/cmd")

    # --- commands -----------------------------------------------------------------------------
    def _command(self, key: str, payload: bytes) -> tuple[int, dict] | None:
        if keys.kind(key)[0] != "cmd":
            return None
        msg = self.decode(key, payload, schemas.COMMAND)
        if msg is None:
            return None
        i = self.index[msg["header"]["robot"]]
        if msg["mode"] != self.modes[i]:
            self.count("rejected.wrong_mode")
            return None
        return i, msg

    def _stop(self, i: int, now: float) -> None:
        self.engine.apply(i, np.zeros(2))
        if not self.stopped[i]:
            self.stopped[i] = True
            self.count("watchdog_stops")
            log.warning("watchdog: robot %s stopped, last valid command %.3f s ago",
                        self.world.ids[i], now - self.last_cmd[i])

    def _watchdog(self, now: float) -> None:
        timeout = self.world.runtime.cmd_timeout
        for i in np.flatnonzero(now - self.last_cmd > timeout):
            self._stop(int(i), now)

    def _publish_states(self, k: int, stamp: float) -> None:
        poses, vel = self.engine.poses, self.engine.velocities
        for i, rid in enumerate(self.world.ids):
            self.publish(keys.state(rid), schemas.robot_state(rid, k, stamp, poses[i], vel[i]))
        self.count("states_published", self.world.n)

    # --- the loops ----------------------------------------------------------------------------
    def run(self) -> int:
        self.announce()
        if not self.wait_for(self.require):
            return 0
        log.info("world: %d robots, %s clock, %d ticks of %.3f s", self.world.n, self.clock.kind, self.ticks, self.dt)
        finished = self._lockstep() if self.clock.kind == "lockstep" else self._realtime()
        if finished:
            stamp = self.ticks * self.dt
            self.publish(keys.run_end(), schemas.run_end(self.ticks, stamp, self.ticks))
        self.publish_status(self.ticks * self.dt, final=True)
        return 0

    def _lockstep(self) -> bool:
        n = self.world.n
        for k in range(self.ticks + 1):
            t = k * self.dt
            self._publish_states(k, t)
            self.publish_status(t)
            if k == self.ticks:
                return True
            self.pending = {}
            sent = time.monotonic()
            while len(self.pending) < n:
                if self.stop.is_set():
                    return False
                ev = self.next_event(0.05)
                if ev is not None and ev[0] == "msg":
                    got = self._command(ev[1], ev[2])
                    if got is None:
                        continue
                    i, msg = got
                    if msg["tick"] == k:
                        self.pending[i] = np.array(msg["v"])
                    else:
                        self.count("rejected.wrong_tick")
                elif time.monotonic() - sent > self.clock.resend_after:
                    missing = [self.world.ids[i] for i in range(n) if i not in self.pending]
                    log.info("world: tick %d still waits for commands of %s; re-publishing its states",
                             k, ", ".join(missing))
                    self.count("states_republished")
                    self._publish_states(k, t)
                    sent = time.monotonic()
            commands = np.zeros((n, 2))
            for i in range(n):
                commands[i] = self.pending[i]
                self.last_cmd[i], self.last_tick[i], self.stopped[i] = t, k, False
            self.engine.step(commands, self.dt)
        return True

    def _realtime(self) -> bool:
        start = time.monotonic()
        engine_t = 0.0
        next_tick = start
        k = 0
        while k <= self.ticks:
            while True:
                if self.stop.is_set():
                    return False
                wait = next_tick - time.monotonic()
                if wait <= 0:
                    break
                ev = self.next_event(wait)
                if ev is None or ev[0] != "msg":
                    continue
                got = self._command(ev[1], ev[2])
                if got is None:
                    continue
                i, msg = got
                now = time.monotonic()
                if msg["tick"] < self.last_tick[i]:
                    self.count("rejected.reordered")
                    continue
                self.engine.advance(now - start - engine_t)
                engine_t = now - start
                self.engine.apply(i, msg["v"])
                self.last_cmd[i], self.last_tick[i], self.stopped[i] = now - start, msg["tick"], False
                sent = self.state_sent_at.get(msg["tick"])
                if sent is not None:
                    self.latency.append(now - sent)
            now = time.monotonic()
            self.engine.advance(now - start - engine_t)
            engine_t = now - start
            self._watchdog(engine_t)
            self._publish_states(k, engine_t)
            self.state_sent_at[k] = time.monotonic()
            self.state_sent_at.pop(k - 200, None)
            self._update_latency_counters()
            self.publish_status(engine_t)
            k += 1
            next_tick += self.dt
            late = time.monotonic() - next_tick
            if late > 0:  # skip the ticks that are already over, keeping k in step with time
                missed = int(late // self.dt) + 1
                self.count("deadline_misses", missed)
                next_tick += (missed - 1) * self.dt
                k += missed - 1
        self._update_latency_counters()
        return True

    def _update_latency_counters(self) -> None:
        if self.latency:
            self.counters["latency_p50_ms"] = percentile_ms(self.latency, 50)
            self.counters["latency_p99_ms"] = percentile_ms(self.latency, 99)
            self.counters["latency_samples"] = len(self.latency)


def main(world: World, bus: Bus, clock: Clock, require=None, gui: bool = False) -> int:
    engine = make_engine(world, gui=gui)
    try:
        node = WorldNode(world, bus, clock, require, engine=engine)
        node.install_signal_handlers()
        return node.run()
    finally:
        engine.close()
