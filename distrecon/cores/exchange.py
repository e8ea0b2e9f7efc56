"""Bulk data across the team: what each agent holds, what it sends, when a pair is in sync.

Each robot produces a data item (`item_size` bytes) every `item_period` seconds. An agent holds,
for every origin robot, a contiguous prefix of that robot's items (items of an origin are always
sent oldest first, so holdings never have holes). Every tick an agent beacons its holdings (one
count per origin) on the mesh; the channel delivers the beacon only to robots within R_c. On
hearing a peer's beacon the agent sends, within the short-range budget of one tick, the items the
peer lacks — its own and those it stores for others: store and forward, so data crosses the team
over successive contacts. An item sent is counted as on its way until the peer's beacons can show
it, and sent again if the peer still lacks it after that (INFLIGHT_TICKS).

A contact episode with a peer starts at the first beacon heard after a silence; the agent then
snapshots its holdings, and reports itself *in sync* with the peer once the peer's beacons show
it holds that snapshot. The coordinator releases a hold when both agents of the edge report in
sync.

Pure: fed ticks, beacons and items; returns messages to send. Both the agent process and the
in-process runner use it, which keeps `run` and `up` identical in lockstep.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from distrecon.world.model import DataConfig

# A mesh message sent at tick k is serialised on its link and delivered when the channel closes
# tick k + 1; the peer acts on it at tick k + 2 and its answer is back at tick k + 4.
INFLIGHT_TICKS = 4  # what we sent at tick k shows in the peer's beacons from tick k + 4 on
CONTACT_TICKS = 4  # no beacon for this many ticks ends a contact episode


def beacon_size(n: int) -> int:
    """Bytes of a beacon on the mesh: a header and one count per origin."""
    return 32 + 4 * n


def bundle_size(items, cfg: DataConfig) -> int:
    """Bytes of a bundle on the mesh: the items it carries and a header."""
    return 32 + len(items) * cfg.item_size


@dataclass
class Contact:
    """What an agent knows of one peer in the current contact episode."""

    start_tick: int
    snapshot: np.ndarray  # our holdings when the episode began, (N,) counts
    peer_counts: np.ndarray  # the peer's last beacon, (N,) counts
    last_beacon_tick: int
    inflight: np.ndarray  # counts we have sent and consider on their way, (N,)
    inflight_tick: int = -10**9
    in_sync: bool = False


@dataclass
class DataStore:
    """One agent's holdings: for each origin, the creation times of the items held (s)."""

    n: int
    me: int
    cfg: DataConfig
    created: list[list[float]] = field(init=False)
    produced: int = 0

    def __post_init__(self) -> None:
        self.created = [[] for _ in range(self.n)]

    @property
    def counts(self) -> np.ndarray:
        return np.array([len(c) for c in self.created], dtype=np.int64)

    def produce(self, t: float) -> None:
        """Create the own items due by time t (one per item_period, the first at item_period)."""
        while (self.produced + 1) * self.cfg.item_period <= t + 1e-9:
            self.created[self.me].append(float(t))
            self.produced += 1

    def newest(self) -> list[float | None]:
        """Creation time of the newest item held from each origin (None: none yet)."""
        return [c[-1] if c else None for c in self.created]

    def items_for(self, have: np.ndarray, budget: int) -> list[tuple[int, int, float]]:
        """Items (origin, seq, created) a holder of `have` lacks, oldest first, within budget bytes."""
        wanted = [(self.created[o][q], o, q) for o in range(self.n) for q in range(int(have[o]), len(self.created[o]))]
        wanted.sort()
        take = max(0, (budget - bundle_size((), self.cfg)) // self.cfg.item_size)
        return [(o, q, c) for c, o, q in wanted[:take]]

    def receive(self, items) -> int:
        """Store items (origin, seq, created) that extend a prefix; returns how many were new."""
        new = 0
        for o, q, c in sorted(items, key=lambda it: (it[0], it[1])):
            if q == len(self.created[o]):
                self.created[o].append(float(c))
                new += 1
        return new


@dataclass
class Exchanger:
    """One agent's side of the exchange protocol. Per tick: `on_beacon`/`on_items` for what the
    mesh delivered, then `tick` returns (beacon counts, {peer: items to send}, in-sync flags)."""

    store: DataStore
    dt: float
    contacts: dict[int, Contact] = field(default_factory=dict)

    @property
    def budget(self) -> int:
        """Bytes one short-range link carries in one tick."""
        return int(self.store.cfg.mesh_bandwidth * self.dt)

    def on_beacon(self, peer: int, counts, tick: int) -> None:
        counts = np.asarray(counts, dtype=np.int64)
        c = self.contacts.get(peer)
        if c is None or tick - c.last_beacon_tick > CONTACT_TICKS:  # a new episode after a silence
            c = Contact(start_tick=tick, snapshot=self.store.counts, peer_counts=counts, last_beacon_tick=tick,
                        inflight=counts.copy())
            self.contacts[peer] = c
        c.peer_counts = np.maximum(c.peer_counts, counts)
        c.last_beacon_tick = tick

    def on_items(self, items) -> int:
        return self.store.receive(items)

    def tick(self, tick: int, t: float) -> tuple[list[int], dict[int, list], dict[int, bool]]:
        """Produce due items; choose what to send to each peer heard from recently."""
        self.store.produce(t)
        sends, sync = {}, {}
        for peer, c in sorted(self.contacts.items()):
            if tick - c.last_beacon_tick > CONTACT_TICKS:
                continue  # out of contact
            have = c.peer_counts if tick - c.inflight_tick > INFLIGHT_TICKS else np.maximum(c.peer_counts, c.inflight)
            items = self.store.items_for(have, self.budget)
            if items:
                sends[peer] = items
                sent = have.copy()
                for o, q, _ in items:
                    sent[o] = max(sent[o], q + 1)
                c.inflight, c.inflight_tick = sent, tick
            c.in_sync = bool(np.all(c.peer_counts >= c.snapshot))
            sync[peer] = c.in_sync
        return self.store.counts.tolist(), sends, sync
