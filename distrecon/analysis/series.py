"""A trace as arrays: what metrics, plots and snapshots read.

`Series(trace)` holds the world's RobotState stream as (T, N, ...) arrays at the state stamps,
the coordinator's CoordStatus records (one per tick), the agents' nominals and the processes'
final counters. Times are simulation seconds.

The states are those the run would take (cores.ticks.refusal, the coordinator's rule): the trace
keeps every message that was sent, but a state stamped or numbered implausibly far ahead of the
run, or older than its robot's last, is left out of the arrays and counted (`refused`). The
trace's clock at a state is the newest stamp of the other robots' states taken before it (the
recorder wrote them in the order they arrived; a record's MCAP log time is its stamp, so it
tells nothing more) and of the coordinator's status records: a state is refused as ahead when
it leads that by more than runtime.state_timeout. Before any of those (and in a one-robot run
without a coordinator) nothing is judged ahead; a robot gone dark among live ones does not stop
that clock. Its limit: a robot that goes on alone while every other robot and the coordinator
fell silent has its later states judged by a clock that stood still, and left out.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from distrecon.cores.ticks import refusal
from distrecon.protocol import keys, schemas
from distrecon.protocol.trace import Trace


MAX_NODES = 1000  # processes whose counters are kept (a peer cannot grow this without bound)
READ_KINDS = frozenset(("state", "local", "nominal", "status", "node_status", "inventory", "end"))  # as published


def _read(topic: str, kind: str) -> bool:
    """The records a Series is made of (the others are not decoded): what was published of
    READ_KINDS, and of the channel's deliveries only the mesh's (the bundles that arrived)."""
    if topic.startswith(keys.AUX + "/"):
        return kind == "mesh"
    return kind in READ_KINDS


class _Taken:
    """Which states of a trace the run would take, in record order (cores.ticks.refusal): each
    robot's last taken tick and stamp, the two newest stamps of all robots (the clock of the
    others, O(1) per state) and the newest status stamp (the coordinator's clock), s."""

    def __init__(self, n: int, dt: float, lead: float):
        self.dt, self.lead = dt, lead
        self.seq = np.full(n, -1)
        self.stamp = np.full(n, np.nan)
        self.top: list[tuple[float, int]] = []  # up to 2 (newest stamp, robot), newest first
        self.status = None  # the newest coordinator status stamp, s (None: none yet)

    def heard(self, stamp: float) -> None:
        """A coordinator status stamped `stamp` (s) was recorded."""
        self.status = stamp if self.status is None else max(self.status, stamp)

    def judge(self, i: int, seq: int, stamp: float) -> str | None:
        """None (and the state is robot i's newest) if the run takes it, else why not."""
        clock = [t for t, j in self.top if j != i][:1] + ([] if self.status is None else [self.status])
        reason = refusal(seq, stamp, self.dt, self.lead, run_time=max(clock) if clock else None,
                         last_seq=int(self.seq[i]), last_stamp=None if self.seq[i] < 0 else float(self.stamp[i]))
        if reason is None:
            self.seq[i], self.stamp[i] = seq, stamp
            top = [(t, j) for t, j in self.top if j != i] + [(stamp, i)]  # a robot's stamps only grow
            self.top = sorted(top, reverse=True)[:2]
        return reason


class Series:
    """The trace as arrays: state stamps (T,), poses (T, N, 3), twists (T, N, 3) and centres
    (T, N, 2) with sample-and-hold (last_state (N,): the stamp each robot was last seen at), on_local (T, N) bool (the robot executed its agent's local
    command), targets (T, N, 2) (NaN before a robot's first nominal), the status records and the
    agents' local commands (stamp, robot index, fell back to the brake)."""

    def __init__(self, trace: Trace):
        world = trace.world
        ids = world.ids
        index = {rid: k for k, rid in enumerate(ids)}
        n_robots = world.n
        states: dict[float, dict[int, list]] = defaultdict(dict)
        nominals: list[tuple[float, int, list]] = []
        self.status: list[dict] = []
        self.nodes: dict[str, dict] = {}  # the last counters each process reported, by its key
        self.inventories: list[tuple[float, int, list]] = []  # (stamp, holder, newest created per origin)
        self.bundles: list[tuple[float, int, int, int]] = []  # delivered: (stamp, sender, receiver, bytes)
        self.local_commands: list[tuple[float, int, bool]] = []
        self.ended = False
        self.state_records = 0  # robot/<id>/state messages of the world's robots, repeats included
        self.refused: dict[str, int] = defaultdict(int)  # states left out, by cores.ticks.refusal's reason
        taken = _Taken(n_robots, world.control.dt, world.runtime.state_timeout)
        for topic, msg in trace.records(_read):
            kind, robot = keys.kind(topic)
            if topic.startswith(keys.AUX + "/"):
                if kind == "mesh" and msg["schema"] == schemas.BUNDLE and msg["peer"] in index:
                    self.bundles.append((msg["header"]["stamp"], index[robot], index[msg["peer"]], msg["size"]))
                continue  # deliveries: the ground truth is what was published
            if kind == "state" and robot in index:
                self.state_records += 1
                reason = taken.judge(index[robot], msg["header"]["seq"], msg["header"]["stamp"])
                if reason is not None:
                    self.refused[reason] += 1
                    continue
                states[msg["header"]["stamp"]][index[robot]] = msg["pose"] + msg["twist"] + [float(msg.get("local", False))]
            elif kind == "local" and robot in index:
                self.local_commands.append((msg["header"]["stamp"], index[robot], bool(msg["fallback"])))
            elif kind == "nominal" and robot in index:
                nominals.append((msg["header"]["stamp"], index[robot], msg["target"]))
            elif kind == "status":
                self.status.append(msg)
                taken.heard(msg["header"]["stamp"])
            elif kind == "node_status" and len(self.nodes) < MAX_NODES:
                self.nodes[robot] = msg["counters"]  # filed under the key it came on, not what it says
            elif kind == "inventory" and robot in index and len(msg["newest"]) == n_robots:
                self.inventories.append((msg["header"]["stamp"], index[robot], msg["newest"]))
            elif kind == "end":
                self.ended = True
        self.stamps = np.array(sorted(states), dtype=float)
        n = world.n
        full = np.full((len(self.stamps), n, 7), np.nan)
        last = np.full((n, 7), np.nan)
        self.last_state = np.full(n, np.nan)  # (N,) s: each robot's newest state stamp (NaN: never seen)
        for k, stamp in enumerate(self.stamps):
            for i, pose_twist in states[stamp].items():
                last[i] = pose_twist
                self.last_state[i] = stamp
            full[k] = last
        self.poses = full[:, :, :3]
        self.twists = full[:, :, 3:6]  # world-frame (vx, vy, yaw rate)
        self.on_local = full[:, :, 6] == 1.0
        self.centres = full[:, :, :2]
        targets = np.full((len(self.stamps), n, 2), np.nan)
        nominals.sort(key=lambda r: r[0])
        cur = np.full((n, 2), np.nan)
        j = 0
        for k, stamp in enumerate(self.stamps):
            while j < len(nominals) and nominals[j][0] <= stamp + 1e-9:
                cur[nominals[j][1]] = nominals[j][2]
                j += 1
            targets[k] = cur
        self.targets = targets
        # one record per tick: a coordinator repeats its whole answer, status included, when the
        # world repeats a tick (a lost message, a restart); the last one is what it acted on
        by_tick = {m["tick"]: m for m in sorted(self.status, key=lambda m: m["header"]["stamp"])}
        self.status = sorted(by_tick.values(), key=lambda m: m["header"]["stamp"])
