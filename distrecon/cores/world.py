"""The world's command gate, pure: which commands a world applies, and its watchdog.

A command passes when its mode is the robot's dynamics and it is not older than the last one
applied (commands may arrive reordered or twice); a robot whose last valid command was
received longer than `runtime.cmd_timeout` ago is stopped, the stop counted once per episode.
Times are the world's: simulated seconds in lockstep, its monotonic clock in realtime.
"""

from __future__ import annotations

import logging
import math
from collections import Counter

import numpy as np

from distrecon.world.model import World

log = logging.getLogger(__name__)


class CommandGate:
    def __init__(self, world: World):
        self.world = world
        n = world.n
        self.modes = [r.dynamics for r in world.robots]
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.current = np.zeros((n, 2))
        self.last_rx = np.full(n, -math.inf)
        self.last_tick = np.full(n, -1)
        self.stopped = np.ones(n, bool)
        self.counters: Counter[str] = Counter()

    def offer(self, msg: dict, now: float) -> int | None:
        """A decoded Command/1; returns the robot index if it was accepted, else None (counted)."""
        i = self.index[msg["header"]["robot"]]
        if msg["mode"] != self.modes[i]:
            self.counters["rejected.wrong_mode"] += 1
            return None
        if msg["tick"] < self.last_tick[i]:
            self.counters["rejected.reordered"] += 1
            return None
        self.current[i] = msg["v"]
        self.last_rx[i], self.last_tick[i], self.stopped[i] = now, msg["tick"], False
        return i

    def commands(self, now: float) -> np.ndarray:
        """The commands in force at `now`, (N, 2): zero for robots the watchdog stops."""
        timeout = self.world.runtime.cmd_timeout
        for i in np.flatnonzero(now - self.last_rx > timeout + 1e-9):
            self.current[i] = 0.0
            if not self.stopped[i]:
                self.stopped[i] = True
                self.counters["watchdog_stops"] += 1
                log.warning("watchdog: robot %s stopped, last valid command %.3f s ago",
                            self.world.ids[i], now - self.last_rx[i])
        return self.current.copy()
