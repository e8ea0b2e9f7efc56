"""The link model of the auxiliary layer and of the short-range mesh: pure, seeded, no I/O.

Each robot has an uplink (robot -> base) and a downlink (base -> robot); each pair of robots a
mesh link. A message offered to a link at time t (s) is lost, or delivered once or twice at
later times:

* reachability first: a robot in a scheduled outage, cut by a partition, or farther than the
  auxiliary range from the base has no auxiliary link (dropped: outage / partition / range);
  a mesh link exists only while the two robots are within R_c and not split by a partition;
* Gilbert-Elliott bursty loss (a good/bad Markov chain stepped per message), then independent
  loss;
* a bandwidth cap: messages are serialised one after the other at `bandwidth` bytes/s, and a
  message that would queue more than `queue_limit` bytes is dropped (queue);
* delay = latency + U(-jitter, +jitter) (never negative), plus `reorder_delay` with probability
  `reorder` (the message is overtaken), and a duplicate with probability `duplicate`.

Every message draws the same six uniforms from its link's own generator, seeded by (seed, link),
so the fate of the k-th message on a link depends on the seed and k only: the same seed gives the
same drops, in lockstep whatever the arrival order of other links' messages.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from distrecon.world.model import ChannelConfig, LinkConfig, World

UP, DOWN, MESH = "up", "down", "mesh"


@dataclass
class Fate:
    """What happened to one message: delivery times (empty if lost) and why it was lost."""

    deliveries: list[float]
    dropped: str | None = None


class Link:
    """One direction of one link. transmit(t, size) -> Fate."""

    def __init__(self, cfg: LinkConfig, rng: np.random.Generator, queue_limit: int):
        self.cfg, self.rng, self.queue_limit = cfg, rng, queue_limit
        self.bad = False  # the Gilbert-Elliott state
        self.busy_until = -math.inf  # s, when the serialiser is free again
        self.counts: Counter[str] = Counter()

    def transmit(self, t: float, size: int) -> Fate:
        c = self.cfg
        u = self.rng.random(6).tolist()  # always six draws: a fate depends on its index only; floats compare cheaply
        self.counts["sent"] += 1
        if c.burst is not None:
            b = c.burst
            self.bad = (u[0] >= b.p_bad_to_good) if self.bad else (u[0] < b.p_good_to_bad)
            if u[1] < (b.loss_bad if self.bad else b.loss_good):
                return self._drop("burst")
        if u[2] < c.loss:
            return self._drop("loss")
        start = t
        if c.bandwidth:
            start = max(t, self.busy_until)
            if (start - t) * c.bandwidth > self.queue_limit:
                return self._drop("queue")
            self.busy_until = start + size / c.bandwidth
            start = self.busy_until
        delay = max(0.0, c.latency + (2.0 * u[3] - 1.0) * c.jitter)
        if u[4] < c.reorder:
            delay += c.reorder_delay
        deliveries = [start + delay]
        if u[5] < c.duplicate:
            deliveries.append(start + delay + max(c.latency, 0.5 * c.reorder_delay, 1e-3))
            self.counts["duplicated"] += 1
        self.counts["delivered"] += 1
        return Fate(deliveries)

    def _drop(self, reason: str) -> Fate:
        self.counts[f"dropped.{reason}"] += 1
        return Fate([], reason)


class ChannelModel:
    """Every link of a world's team, and who can reach whom at a time and positions."""

    def __init__(self, world: World):
        self.world = world
        cfg: ChannelConfig = world.channel
        self.cfg = cfg
        n = world.n
        seed = world.seed if cfg.seed is None else cfg.seed
        self.up = [Link(cfg.uplink, np.random.default_rng([seed, i, 0]), cfg.queue_limit) for i in range(n)]
        self.down = [Link(cfg.downlink, np.random.default_rng([seed, i, 1]), cfg.queue_limit) for i in range(n)]
        self._seed = seed
        self._mesh_cfg = LinkConfig(bandwidth=world.data.mesh_bandwidth)
        self.mesh: dict[tuple[int, int], Link] = {}  # made on first use: N^2 of them at most
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.reach_counts: Counter[str] = Counter()

    def aux_reason(self, i: int, t: float, position) -> str | None:
        """Why robot i has no auxiliary link at time t (None: it has one)."""
        rid = self.world.ids[i]
        for o in self.cfg.outages:
            if o.robot == rid and o.start <= t < o.end:
                return "outage"
        for p in self.cfg.partitions:
            if rid in p.robots and p.start <= t < p.end:
                return "partition"
        if self.cfg.range is not None and position is not None:
            if math.dist(position, self.cfg.base) > self.cfg.range:
                return "range"
        return None

    def mesh_reason(self, i: int, j: int, t: float, positions) -> str | None:
        """Why robots i and j have no short-range link at time t (None: they have one)."""
        if positions is None or positions[i] is None or positions[j] is None:
            return "unknown"
        if math.dist(positions[i], positions[j]) > self.world.comm_range:
            return "range"
        for p in self.cfg.partitions:
            if p.start <= t < p.end and ((self.world.ids[i] in p.robots) != (self.world.ids[j] in p.robots)):
                return "partition"
        return None

    def send(self, direction: str, i: int, t: float, size: int, positions, j: int | None = None,
             now: float | None = None) -> Fate:
        """Offer a message of `size` bytes from (UP) or to (DOWN) robot i, or on the mesh from i
        to j. t: the run's time (s), for outages and partitions; now: the link's clock for delays
        and serialisation (default t; in realtime the channel's monotonic clock).
        positions: (N,) of (x, y) or None, the robots' ground truth."""
        now = t if now is None else now
        if direction == MESH:
            reason = self.mesh_reason(i, j, t, positions)
            link = self.mesh.get((i, j))
            if link is None:
                link = self.mesh[(i, j)] = Link(self._mesh_cfg, np.random.default_rng([self._seed, i, j, 2]),
                                                self.cfg.queue_limit)
        else:
            reason = self.aux_reason(i, t, None if positions is None else positions[i])
            link = (self.up if direction == UP else self.down)[i]
        if reason is not None:
            link.counts["sent"] += 1
            return link._drop(reason)
        return link.transmit(now, size)

    def counters(self) -> dict[str, int]:
        """Per link: link.<robot>.<up|down>.<what> and mesh.<a>-<b>.<what>."""
        out: dict[str, int] = {}
        for i, rid in enumerate(self.world.ids):
            for name, link in ((UP, self.up[i]), (DOWN, self.down[i])):
                for k, v in link.counts.items():
                    out[f"link.{rid}.{name}.{k}"] = v
        for (i, j), link in self.mesh.items():
            for k, v in link.counts.items():
                out[f"mesh.{self.world.ids[i]}-{self.world.ids[j]}.{k}"] = v
        return out
