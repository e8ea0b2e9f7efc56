"""Sub-team coordinators, the process side's pure parts: a shard's role, and the merge of the
shards' statuses of one tick into the team's CoordStatus (docs/design.md, section 8).

    role = ShardRole.parse("2/4", n_robots=1000)   # shard 2 of 4; ValueError in one line
    merged = merge_statuses(statuses, role.m, world.ids, seq=k, stamp=t)

Shard 0 is the scheduling shard: it decides the tick's schedule (windows, triggers, weights)
and the robots' shards, publishes them (Schedule) before it solves, and merges every shard's
status into the team's record (coord/status), so that the channel, the recorder, the metrics
and the live view read one record per tick as they do with one coordinator. Every other shard
waits for the Schedule of a tick, applies it (`Scheduler.restore`) and solves its robots.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from distrecon.control.shards import SPLITS
from distrecon.protocol import schemas

SCHEDULING = 0  # the shard that decides the schedule and merges the statuses


@dataclass(frozen=True)
class ShardRole:
    """Shard `index` of `m` (0 <= index < m <= the team's robots); split: how a row across the
    cut is shared (`control.shards.SPLITS`)."""

    index: int
    m: int
    split: str = "half"

    @property
    def scheduling(self) -> bool:
        return self.index == SCHEDULING

    @property
    def name_suffix(self) -> str:
        return f"{self.index}"

    @classmethod
    def parse(cls, text: str, n_robots: int, split: str = "half") -> "ShardRole":
        """'I/M' -> ShardRole(I, M); ValueError (one line) for anything else, a shard index out
        of range, or more shards than robots."""
        head, sep, tail = str(text).partition("/")
        if not (sep and head.strip().isdigit() and tail.strip().isdigit()):
            raise ValueError(f"--shard must be I/M (this process is shard I of M, 0 <= I < M), got {text!r}")
        return cls.of(int(head), int(tail), n_robots, split)

    @classmethod
    def of(cls, index: int, m: int, n_robots: int, split: str = "half") -> "ShardRole":
        check_shards(m, n_robots)
        if not 0 <= index < m:
            raise ValueError(f"shard index {index} is out of range for {m} shards (0 to {m - 1})")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        return cls(index, m, split)


def check_shards(m: int, n_robots: int) -> int:
    """m, if a team of n_robots can be cut into m shards (1 <= m <= n_robots); ValueError else."""
    if not 1 <= m <= n_robots:
        raise ValueError(f"--shards {m}: a team of {n_robots} robots takes 1 to {n_robots} shards")
    return m


def merge_statuses(statuses: dict[int, dict], m: int, ids, seq: int, stamp: float) -> dict:
    """The team's CoordStatus of one tick from the shards' (statuses: shard index -> its
    CoordStatus, each with its `shard` record; the scheduling shard's must be among them: its
    window, edges' states and events are the tick's). Per robot (u_nom, u, down_ms) from the
    shard that commanded it (zero where no status came); QP figures: solved only if every shard
    solved (else the first failure, named by shard), the slowest shard's times (they run in
    parallel), rows, slack and recoveries summed, robot lists joined; each edge's slack summed
    over the shards (a row across the cut takes slack on both sides). shard: index -1, the
    robots of the shards that reported, cut and share slack summed, the shards missing."""
    first = statuses[SCHEDULING]
    n = len(ids)
    index = {rid: i for i, rid in enumerate(ids)}
    u_nom, u, down = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n)  # arrays: built into the message in one call
    rows, recovery = Counter(), Counter()
    status, fallback, solve_ms, assemble_ms, slack, clusters = "solved", False, 0.0, 0.0, 0.0, 0
    recovering, braked, stale, missing_nominal, slowed, robots = [], [], set(), set(), [], []
    edge_slack = [[0.0, 0.0] for _ in first["edges"]]
    cut, share_slack, horizon, margin, predicted = 0, 0.0, 0.0, 0.0, False
    for k in sorted(statuses):
        s = statuses[k]
        mine = [index[r] for r in s["shard"]["robots"]]
        robots.extend(s["shard"]["robots"])
        prediction = s.get("prediction")
        u_nom[mine], u[mine] = np.asarray(s["u_nom"], float)[mine], np.asarray(s["u"], float)[mine]
        if prediction:
            down[mine] = np.asarray(prediction["down_ms"], float)[mine]
        qp = s["qp"]
        if qp["status"] != "solved" and status == "solved":
            status = f"shard {k}: {qp['status']}"
        fallback |= qp["fallback"]
        solve_ms, assemble_ms = max(solve_ms, qp["solve_ms"]), max(assemble_ms, qp.get("assemble_ms", 0.0))
        rows.update(qp.get("rows", {}))
        recovery.update(qp.get("recovery", {}))
        slack += qp.get("slack_total", 0.0)
        clusters += qp.get("clusters", 0)
        recovering += qp.get("recovering", [])
        braked += qp.get("fallback_robots", [])
        stale |= set(s.get("stale", [])) & set(s["shard"]["robots"])
        missing_nominal |= set(s.get("missing_nominal", [])) & set(s["shard"]["robots"])
        for e, rec in zip(edge_slack, s["edges"]):
            e[0] += rec.get("slack", 0.0)
            e[1] += rec.get("hold_slack", 0.0)
        cut += s["shard"]["cut"]
        share_slack += s["shard"]["share_slack"]
        if prediction:
            predicted = True
            horizon, margin = max(horizon, prediction["horizon_max"]), max(margin, prediction["margin_max"])
            slowed += [r for r in prediction["slowed"] if r in set(s["shard"]["robots"])]
    edges = [dict(rec, slack=e[0], hold_slack=e[1]) for rec, e in zip(first["edges"], edge_slack)]
    by_id = sorted(robots, key=index.__getitem__)
    world_order = lambda names: sorted(names, key=index.__getitem__)  # noqa: E731
    return schemas.message(
        schemas.COORD_STATUS, schemas.header("coordinator", seq, stamp), tick=first["tick"], policy=first["policy"],
        window=first.get("window"), u_nom=u_nom, u=u,
        qp={"status": status, "fallback": fallback, "solve_ms": solve_ms, "assemble_ms": assemble_ms,
            "rows": dict(rows), "slack_total": slack, "backend": first["qp"].get("backend", ""),
            "recovery": dict(recovery), "recovering": world_order(set(recovering)),
            "fallback_robots": world_order(set(braked)), "clusters": clusters},
        edges=edges, hold_edges=first.get("hold_edges", []), events=first.get("events", []),
        stale=world_order(stale), missing_nominal=world_order(missing_nominal),
        prediction={"horizon_max": horizon, "margin_max": margin, "slowed": world_order(set(slowed)),
                    "down_ms": down} if predicted else None,
        shard=dict({"index": -1, "m": m, "robots": by_id, "cut": cut, "share_slack": share_slack},
                   **({"missing": gone} if (gone := [k for k in range(m) if k not in statuses]) else {})))
