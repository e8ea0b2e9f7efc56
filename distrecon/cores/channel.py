"""The channel's lockstep logic: pure, fed messages, returns what to publish.

In lockstep the channel works tick by tick, in two halves:

* uplink, tick k: once the world's states of tick k and every live agent's messages of tick k
  are in (an agent's nominal is its last message of a tick), the channel offers them to the
  link model in a fixed order (robot, then kind), with the robots' tick-k positions for
  reachability; then it publishes every delivery due by t_k and a ChannelTick(up, k);
* downlink, tick k: once the coordinator's commands of tick k are in (its status is its last
  message), the same for the commands, then ChannelTick(down, k).

A delivery due later waits for the first tick that reaches its time. Because the order of the
offers and every random draw are fixed, a lockstep run is reproducible whatever order the
messages arrived in, and the in-process runner, which drives this same class, gives the same
trace as the processes.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np

from distrecon.cores.exchange import beacon_size
from distrecon.cores.links import DOWN, MESH, UP, ChannelModel
from distrecon.protocol import keys, schemas
from distrecon.world.model import World

KIND_ORDER = {"state": 0, "exchange": 1, "nominal": 2, "beacon": 3, "bundle": 4, "cmd": 5, "plan": 6}
DOWN_KINDS = ("cmd", "plan")  # what the base sends down to the robots (commands, and plans to the agents)


def size_of(kind: str, msg: dict, payload: bytes, world: World) -> int:
    """Bytes a message occupies on its link: its encoding on the auxiliary layer; the declared
    data volume on the mesh (bundles stand for the items they carry)."""
    if kind == "bundle":
        return int(msg["size"])
    if kind == "beacon":
        return beacon_size(world.n)
    return len(payload)


@dataclass(order=True)
class _Delivery:
    due: float
    order: int
    key: str = field(compare=False)
    payload: bytes = field(compare=False)


class DeliveryQueue:
    """Deliveries by due time (s), ties in the order they were scheduled."""

    def __init__(self):
        self._heap: list[_Delivery] = []
        self._n = 0

    def push(self, due: float, key: str, payload: bytes) -> None:
        heapq.heappush(self._heap, _Delivery(due, self._n, key, payload))
        self._n += 1

    def pop_due(self, t: float) -> list[tuple[str, bytes]]:
        out = []
        while self._heap and self._heap[0].due <= t + 1e-9:
            d = heapq.heappop(self._heap)
            out.append((d.key, d.payload))
        return out

    def next_due(self) -> float | None:
        return self._heap[0].due if self._heap else None


class LockstepChannel:
    """Offer messages with `offer`, then close a half tick with `close_up` / `close_down`."""

    def __init__(self, world: World):
        self.world = world
        self.model = ChannelModel(world)
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.queue = DeliveryQueue()
        self.positions: list = [None] * world.n
        self.pending_up: list[tuple] = []
        self.pending_down: list[tuple] = []
        self.marker_seq = 0
        self.dropped = 0
        self.delivered = 0
        self._seen: set = set()
        self._near: list[list[int]] | None = None  # robot -> robots within R_c, for positions_version
        self._near_version = None
        self.positions_version = object()

    # --- offers -------------------------------------------------------------------------------
    def item(self, key: str, msg: dict, payload: bytes):
        """The routing item of a validated message on a plain key, or None if the channel does
        not carry it. Updates the robots' positions from states (ground truth)."""
        kind, robot = keys.kind(key)
        if kind not in KIND_ORDER or robot not in self.index:
            return None
        if kind == "state":
            self.positions[self.index[robot]] = tuple(msg["pose"][:2])
            self.positions_version = object()
        return (self.index[robot], KIND_ORDER[kind], key, msg, payload)

    def offer(self, key: str, msg: dict, payload: bytes) -> bool:
        """Queue a message for the next close of its half tick; False if not carried or already
        offered (a world or agent repeats a tick when it waits: the channel carries it once)."""
        item = self.item(key, msg, payload)
        if item is None:
            return False
        ident = (key, msg["schema"], msg["header"]["seq"])
        if ident in self._seen:
            return False
        self._seen.add(ident)
        (self.pending_down if keys.kind(key)[0] in DOWN_KINDS else self.pending_up).append(item)
        return True

    def route(self, item, direction: str, t: float, now: float | None = None) -> None:
        """Offer one (robot, kind rank, key, msg, payload) to its link(s) and queue what arrives.
        t: the run's time; now: the links' clock (realtime), default t."""
        i, _, key, msg, payload = item
        kind, robot = keys.kind(key)
        size = size_of(kind, msg, payload, self.world)
        if kind == "beacon":
            for j in self._within_range(i):
                self._deliver(self.model.send(MESH, i, t, size, self.positions, j, now),
                              keys.mesh_inbox(self.world.ids[j], robot), payload)
        elif kind == "bundle":
            j = self.index.get(msg["peer"])
            if j is not None and j != i:
                self._deliver(self.model.send(MESH, i, t, size, self.positions, j, now),
                              keys.mesh_inbox(msg["peer"], robot), payload)
        else:
            self._deliver(self.model.send(direction, i, t, size, self.positions, now=now), keys.delivered(key), payload)

    def _within_range(self, i: int) -> list[int]:
        """Robots within R_c of robot i, in index order: a beacon is offered only to them (the
        others are out of range; nothing to draw). Every pair's distance once per change of the
        positions (N^2 numbers: 10 000 at N = 100, cheaper than the KD-tree built per tick and
        queried per beacon that it replaced); a robot not heard of yet is near no one."""
        if self._near is None or self._near_version is not self.positions_version:
            p = np.array([pos if pos is not None else (np.nan, np.nan) for pos in self.positions], dtype=float)
            d = p[:, None, :] - p[None, :, :]
            within = np.einsum("ijk,ijk->ij", d, d) <= self.world.comm_range ** 2  # nan: False
            np.fill_diagonal(within, False)
            self._near = [np.flatnonzero(row).tolist() for row in within]
            self._near_version = self.positions_version
        return self._near[i]

    def _deliver(self, fate, key: str, payload: bytes) -> None:
        if not fate.deliveries:
            self.dropped += 1
        for due in fate.deliveries:
            self.queue.push(due, key, payload)

    # --- closing half ticks -------------------------------------------------------------------
    def close_up(self, k: int, t: float) -> list[tuple[str, bytes]]:
        """Route the uplink and mesh messages of tick k; the deliveries due by t, then the
        markers for the base and every agent."""
        dests = [keys.BASE] + [keys.agent_dest(r) for r in self.world.ids]
        return self._close(self.pending_up, UP, k, t, "up", dests)

    def close_down(self, k: int, t: float) -> list[tuple[str, bytes]]:
        """Route the commands (and plans) of tick k; the deliveries due by t, then the world's
        marker, and with the local layer every agent's (its plans of tick k are in before it)."""
        dests = [keys.WORLD] + ([keys.agent_dest(r) for r in self.world.ids] if self.world.local.enabled else [])
        return self._close(self.pending_down, DOWN, k, t, "down", dests)

    def _close(self, pending: list, direction: str, k: int, t: float, name: str, dests) -> list[tuple[str, bytes]]:
        dropped_before = self.dropped
        for item in sorted(pending, key=lambda it: (it[0], it[1], it[2], it[3]["header"]["seq"])):
            self.route(item, direction, t)
        pending.clear()
        self._seen = {ident for ident in self._seen if ident[2] >= k}  # older ticks cannot repeat now
        out = [(key, p) for key, p in self.queue.pop_due(t)]
        self.delivered += len(out)
        self.marker_seq += 1
        marker = schemas.encode(schemas.channel_tick(self.marker_seq, t, k, name, len(out),
                                                     self.dropped - dropped_before))
        out.extend((keys.aux_tick(dest), marker) for dest in dests)
        return out

    def counters(self) -> dict[str, int]:
        return {"delivered": self.delivered, "dropped": self.dropped, **self.model.counters()}
