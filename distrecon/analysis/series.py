"""A trace as arrays: what metrics, plots and snapshots read.

`Series(trace)` holds the world's RobotState stream as (T, N, ...) arrays at the state stamps,
the coordinator's CoordStatus records (one per tick), the agents' nominals and the processes'
final counters. Times are simulation seconds.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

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
        for topic, msg in trace.records(_read):
            kind, robot = keys.kind(topic)
            if topic.startswith(keys.AUX + "/"):
                if kind == "mesh" and msg["schema"] == schemas.BUNDLE and msg["peer"] in index:
                    self.bundles.append((msg["header"]["stamp"], index[robot], index[msg["peer"]], msg["size"]))
                continue  # deliveries: the ground truth is what was published
            if kind == "state" and robot in index:
                self.state_records += 1
                states[msg["header"]["stamp"]][index[robot]] = msg["pose"] + msg["twist"] + [float(msg.get("local", False))]
            elif kind == "local" and robot in index:
                self.local_commands.append((msg["header"]["stamp"], index[robot], bool(msg["fallback"])))
            elif kind == "nominal" and robot in index:
                nominals.append((msg["header"]["stamp"], index[robot], msg["target"]))
            elif kind == "status":
                self.status.append(msg)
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
