"""Metrics of a run, computed from its trace alone (never from in-process state).

Ground truth comes from the world's RobotState messages: whether an edge was realised (robot
centres within R_c), the minimum pair distance, the distance to the patrol target. The
coordinator's CoordStatus messages say what it decided: windows, triggers, Tp, slack, the
commanded u against u_nom, QP times. A window is satisfied only if every required edge was
within R_c at a state stamp inside [window start, deadline) (half-open, as the paper's windows;
a cycle also ends where the next one starts); `within_tp` compares that ground-truth time with
the trigger time plus the law's deadline.

The control deviation is measured on the QP's control-point velocities (before the wheel
guard-clip, which the wheel rows make a no-op up to solver tolerance), the distance to target
from the robot centre to its waypoint (the patrol steers the control point, l ahead).

Times are simulation seconds (the stamps); null where an event did not happen.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from distrecon.analysis.series import Series
from distrecon.control.controller import speed_bounds
from distrecon.errors import EXIT_BROKEN_PROMISE
from distrecon.protocol.trace import Trace
from distrecon.stats import p50_p99_ms

SLACK_TOL = 1e-6  # row units; matches controller.SLACK_TOL
SAFETY_TOL = 1e-6  # m: min pair distance may fall this far below R_s (solver tolerance)


STILL_SPEED = 1e-3  # m/s: a robot slower than this stands still
MAX_SWITCHES = 1000  # switches to and from the local layer listed in metrics (all are counted)


def compute_metrics(trace: Trace) -> dict:
    """The metrics dict written to metrics.json (see the README for every key)."""
    world = trace.world
    s = Series(trace)
    ids = world.ids
    n = world.n
    dt = world.control.dt
    run_end = float(s.stamps[-1]) if len(s.stamps) else 0.0
    R_c, R_s = world.comm_range, world.safety.radius

    # --- ground truth per state stamp ---------------------------------------------------------
    edges = world.union_edges
    valid = ~np.isnan(s.centres).any(axis=(1, 2)) if len(s.stamps) else np.zeros(0, bool)
    if edges and len(s.stamps):
        e = np.array(edges)
        gap = np.linalg.norm(s.centres[:, e[:, 0]] - s.centres[:, e[:, 1]], axis=2)  # (T, E)
        in_range = (gap <= R_c) & valid[:, None]
    else:
        gap = np.zeros((len(s.stamps), len(edges)))
        in_range = np.zeros((len(s.stamps), len(edges)), bool)
    min_pair = math.inf
    comm_pairs: list[np.ndarray] = []
    for k in range(len(s.stamps)):
        if not valid[k] or n < 2:
            comm_pairs.append(np.zeros((0, 2), np.int64))
            continue
        tree = cKDTree(s.centres[k])
        dist, _ = tree.query(s.centres[k], k=2)
        min_pair = min(min_pair, float(dist[:, 1].min()))
        comm_pairs.append(tree.query_pairs(R_c, output_type="ndarray"))

    # --- windows and the coordinator's decisions ----------------------------------------------
    windows: dict[int, dict] = {}
    triggers: dict[tuple[int, tuple[str, str]], dict] = {}
    slack_used: dict[tuple[int, tuple[str, str]], float] = defaultdict(float)  # reconnection rows
    hold_slack: dict[tuple[int, tuple[str, str]], float] = defaultdict(float)
    current = None
    for msg in s.status:
        for ev in msg["events"]:
            if ev.get("kind") == "window_start":
                windows[ev["window"]] = {"start": ev["t"], "t_max_trigger": ev["t_max_trigger"],
                                         "deadline": ev["deadline"],
                                         # replan = "window": the edges this window requires
                                         "required": {tuple(e) for e in ev["required"]} if "required" in ev else None,
                                         "lost": list(ev.get("lost", []))}
                current = ev["window"]
            elif ev.get("kind") == "trigger":
                triggers[(ev["window"], tuple(ev["edge"]))] = ev
        if current is None and msg.get("window"):
            current = msg["window"]["index"]
        if current is not None:
            for rec in msg["edges"]:
                key = (current, tuple(rec["edge"]))
                if rec["slack"] > SLACK_TOL:
                    slack_used[key] = max(slack_used[key], rec["slack"])
                if rec.get("hold_slack", 0.0) > SLACK_TOL:
                    hold_slack[key] = max(hold_slack[key], rec["hold_slack"])
    order = sorted(windows)
    cyclic = world.reconnection.window.mode == "cyclic"
    for pos, k in enumerate(order):
        # periodic windows end at their deadline; a cycle ends when the next one starts
        nxt = windows[order[pos + 1]]["start"] if pos + 1 < len(order) else run_end
        windows[k]["end"] = nxt if cyclic else windows[k]["deadline"]

    out_windows = []
    closing = speed_bounds(world)[1]  # (N,) m/s each robot reaches in every direction
    for pos, k in enumerate(order):
        w = windows[k]
        start, deadline = w["start"], w["deadline"]
        complete = deadline <= run_end + 0.5 * dt
        last = pos == len(order) - 1
        # contacts are looked for over the whole window (a cycle may run past its deadline),
        # and count for `satisfied` before the deadline only
        in_window = (s.stamps >= start - 1e-9) & ((s.stamps < w["end"] - 1e-9) | (cyclic and last))
        before_deadline = in_window & (s.stamps < deadline - 1e-9)
        edge_out = []
        for q, (i, j) in enumerate(edges):
            name = (ids[i], ids[j])
            if w["required"] is not None and name not in w["required"]:
                continue  # a candidate this window's plan left out
            trig = triggers.get((k, name))
            contact = in_window & in_range[:, q]
            if cyclic and pos > 0:
                # a cycle's contact is new once the pair was apart in it, or at/after its trigger
                apart = np.cumsum(in_window & ~in_range[:, q]) > 0
                after = s.stamps >= (trig["t"] if trig else math.inf) - 1e-9
                contact &= apart | after
            hits = np.flatnonzero(contact)
            connected_at = float(s.stamps[hits[0]]) if len(hits) else None
            rec = _edge_record(name, trig, connected_at, run_end, slack_used.get((k, name), 0.0),
                               hold_slack.get((k, name), 0.0))
            rec["floor_s"], rec["over_floor"] = _floor(rec, world.comm_radius_ctrl, float(closing[i] + closing[j]))
            rec["closing_speed_near_boundary"] = _closing_near_boundary(s.stamps, gap[:, q], rec, R_c)
            rec["cut_off"] = _cut_off(world, name, start, deadline)
            # realised while a robot of it ran on its local layer: without the base
            rec["without_base"] = bool(len(hits) and (s.on_local[hits[0], i] or s.on_local[hits[0], j]))
            edge_out.append(rec)
        realised = [e["connected_at"] is not None and e["connected_at"] < deadline - 1e-9 for e in edge_out]
        satisfied = True if all(realised) else (False if complete else None)
        if w["required"] is not None and not w["required"]:
            satisfied = None  # re-planned to nothing (no two live robots joined by a candidate): not judged
        union_ok = None
        if satisfied is not None:
            union_ok = _union_connected(n, [comm_pairs[t] for t in np.flatnonzero(before_deadline)])
        out_windows.append({"index": k, "start": start, "end": w["end"], "deadline": deadline,
                            "t_max_trigger": w["t_max_trigger"], "complete": bool(complete),
                            "satisfied": satisfied, "union_graph_connected": union_ok, "edges": edge_out})
        if w["required"] is not None:  # replan = "window": the robots lost at its start, and live ones
            covered = {x for pair in w["required"] for x in pair}  # no candidate joins to another live one
            out_windows[-1]["left_out"] = w["lost"]
            out_windows[-1]["unjoined"] = [x for x in ids if x not in covered and x not in w["lost"]] if n > 1 else []

    judged = [w for w in out_windows if w["satisfied"] is not None]
    joint = all(w["union_graph_connected"] for w in judged) if judged else None

    # --- task and control ---------------------------------------------------------------------
    deviation = [float(np.mean(np.linalg.norm(np.array(m["u_nom"]) - np.array(m["u"]), axis=1)))
                 for m in s.status if len(m["u"]) == n]
    dist_target = []
    for k in range(len(s.stamps)):
        d = np.linalg.norm(s.centres[k] - s.targets[k], axis=1)
        if np.isfinite(d).any():
            dist_target.append(float(np.nanmean(d)))
    solve_ms = [m["qp"]["solve_ms"] for m in s.status if m["qp"].get("solve_ms", 0) > 0]
    links = _links(world, s.nodes.get("channel", {}))
    aoi = _age_of_information(world, s, out_windows)
    data = _data_per_contact(world, s, comm_pairs)
    return {
        "world": world.name,
        "policy": str(trace.policy),
        "n_robots": n,
        "duration_s": run_end,
        "duration_planned_s": world.duration,  # what the run was configured for (duration_s: what the states reached)
        "windows": out_windows,
        "windows_satisfied": sum(1 for w in out_windows if w["satisfied"]),
        "windows_judged": len(judged),
        "joint_connectivity_ok": joint,
        "min_pair_distance": None if min_pair == math.inf else min_pair,
        "safety_radius": R_s,
        "safety_ok": None if min_pair == math.inf else bool(min_pair >= R_s - SAFETY_TOL),
        "mean_control_deviation": float(np.mean(deviation)) if deviation else None,
        "mean_distance_to_target": float(np.mean(dist_target)) if dist_target else None,
        "qp": _qp(s, solve_ms),
        "prediction": _prediction(s),
        "rejected_messages": dict(getattr(trace, "rejected", {}) or {}),
        "nodes": s.nodes,
        "reconnection_over_floor": _over_floor(out_windows),
        "stale_state_ticks": sum(1 for m in s.status if m.get("stale")),
        "stale_robots": _stale_robots(world, s),
        "unobserved_robots": _unobserved(world, s, run_end),
        "clock": trace.meta.get("clock"),
        "loop": _loop(world, s, run_end) if trace.meta.get("clock") == "realtime" else None,
        # triggers farther apart than the task's reach (control.reach): Tp_max did not cover them
        "triggers_beyond_reach": sum(1 for m in s.status for e in m["events"]
                                     if e.get("kind") == "trigger" and e.get("beyond_reach") is True),
        "missing_nominal_ticks": sum(1 for m in s.status if m.get("missing_nominal")),
        "links": links,
        "local": dict(_local(world, s), edges_without_base=[
            {"window": w["index"], "edge": e["edge"], "connected_at": e["connected_at"]}
            for w in out_windows for e in w["edges"] if e["without_base"]]),
        "age_of_information": aoi,
        "data": data,
        # the fraction of state stamps at which the communication graph itself is connected
        # (MCCST's promise: at all times; the reconnection methods give it up between contacts)
        "connected_fraction": float(np.mean([_union_connected(n, [comm_pairs[k]]) for k in np.flatnonzero(valid)]))
        if valid.any() else None,
        # judged at the first stamp at which every robot's state is known (realtime and bridge
        # runs start with some robots unseen)
        "initially_connected": _union_connected(n, [comm_pairs[k] for k in np.flatnonzero(valid)[:1]])
        if valid.any() else None,
        # the states reached the run's duration: claims compare complete runs only
        "run_complete": bool(run_end >= world.duration - 0.5 * dt),
        # the trace ended without its footer (a killed recorder, a full disk): read up to there
        "trace_truncated": bool(getattr(trace, "truncated", False)),
        "states_unrecorded": _states_unrecorded(s),
        # robot states in the trace the run would refuse (cores.ticks.refusal: a seq or stamp
        # implausibly far ahead, or older than the robot's last), left out of every figure above
        "states_refused": sum(s.refused.values()),
        "states_refused_reasons": dict(sorted(s.refused.items())),
        # what produced the run (the trace's meta record; empty for traces older than this field)
        "versions": dict(trace.meta.get("versions", {})),
    }


def _stale_robots(world, s: Series) -> dict:
    """Per robot the coordinator planned around without a fresh state (its status's `stale`):
    seconds (its stale ticks x dt), and the first and last such tick's time (s). A robot whose
    state stopped (a dead bridge, a robot off the network) is one the trace cannot judge after
    its last state: the safety verdict is on the states recorded."""
    out: dict = {}
    for m in s.status:
        for rid in m.get("stale") or ():
            t = m["header"]["stamp"]
            g = out.setdefault(rid, {"seconds": 0.0, "from_s": t, "to_s": t})
            g["seconds"] += world.control.dt
            g["to_s"] = t
    return out


DARK_AT_END = 0.5  # s: a robot whose last recorded state is older than this at the run's end was not seen again


def _unobserved(world, s: Series, run_end: float) -> dict:
    """Per robot the trace did not see to the run's end (a dead bridge, a robot off the
    network): the stamp of its last recorded state (s; None: never seen). Only what the trace
    lacks: a robot the coordinator planned around as stale but whose states were recorded is
    not one (`stale_robots` says that)."""
    if not len(s.stamps):
        return {}
    return {rid: (None if math.isnan(last) else float(last)) for rid, last in zip(world.ids, s.last_state)
            if math.isnan(last) or last < run_end - DARK_AT_END}


def kept_real_time(ticks: int, solved: int, sent: int, expired: int, max_share: float) -> dict:
    """The realtime verdict, from figures alone: of `ticks` control ticks due, `solved` got a
    coordinator solution; of `sent` commands (one per robot per solved tick), `expired` reached
    their robot after their valid_until. The loop kept real time when neither the share of
    ticks unsolved nor that of commands expired exceeds max_share (runtime.max_unsolved_share)."""
    unsolved = max(0, ticks - solved) / ticks if ticks > 0 else 0.0
    expired_share = min(max(expired, 0), sent) / sent if sent > 0 else 0.0  # a counter is any int a peer sent
    return {"unsolved_share": unsolved, "expired_share": expired_share,
            "kept_real_time": bool(unsolved <= max_share and expired_share <= max_share)}


def _loop(world, s: Series, run_end: float) -> dict:
    """How the realtime loop kept up: the ticks due up to the run's end (commands for ticks
    0..K-1, K = (run_end - in flight) / dt: the states of the last ticks were still on the
    channel's modelled uplink, latency + jitter, when the run ended), those the coordinator
    solved (its status records), the commands that reached the world or a bridge expired, the
    watchdog stops, the world's loop latency (state published to command acting, ms), and the
    verdict (kept_real_time)."""
    up = world.channel.uplink
    in_flight = up.latency + up.jitter if world.runtime.aux == "channel" else 0.0
    due = max(0, int(round((run_end - in_flight) / world.control.dt)))
    solved = sum(1 for m in s.status if 0 <= m["tick"] < due)
    gates = [c for name, c in s.nodes.items() if isinstance(c, dict) and (name == "world" or name.startswith("bridge/"))]

    def total(key: str) -> int:
        return int(sum(c.get(key, 0) for c in gates if isinstance(c.get(key, 0), (int, float))))

    sent, expired = solved * world.n, total("rejected.expired")
    limit = world.runtime.max_unsolved_share
    world_counters = s.nodes.get("world") if isinstance(s.nodes.get("world"), dict) else {}
    return {"ticks": due, "ticks_solved": solved, "commands_sent": sent, "commands_expired": expired,
            "watchdog_stops": total("watchdog_stops"), "latency_p50_ms": world_counters.get("latency_p50_ms"),
            "max_unsolved_share": limit, **kept_real_time(due, solved, sent, expired, limit)}


def _states_unrecorded(s: Series) -> int | None:
    """Robot states published (the world's and bridges' final `states_published` counters)
    that the trace lacks; None when no process reported the count. 0 in a whole lockstep trace;
    more means the recorder lost messages (a Zenoh transport closed under load, say). A
    restarted world's counter starts again, so this can only undercount."""
    published = [c["states_published"] for c in s.nodes.values()
                 if isinstance(c, dict) and isinstance(c.get("states_published"), int)]
    return max(0, sum(published) - s.state_records) if published else None


def _links(world, counters: dict) -> dict:
    """Per robot and direction of the auxiliary layer, and summed over the mesh: messages
    sent, delivered, dropped (by reason) and duplicated, from the channel's counters."""
    out: dict = {}
    mesh: dict = defaultdict(int)
    for key, value in counters.items():
        parts = key.split(".")
        if parts[0] == "link" and len(parts) >= 4:
            rid, direction, what = parts[1], parts[2], ".".join(parts[3:])
            out.setdefault(rid, {}).setdefault(direction, {})[what] = int(value)
        elif parts[0] == "mesh" and len(parts) >= 3:
            mesh[".".join(parts[2:])] += int(value)
    for rid in out:
        for d in out[rid].values():
            d["dropped"] = sum(v for k, v in d.items() if k.startswith("dropped."))
    return {"aux": out, "mesh": dict(mesh)} if out or mesh else {}


def _age_of_information(world, s: "Series", windows: list[dict]) -> dict:
    """Age of information for every ordered pair (a, b): at each inventory of b, the time since
    the newest item from a that b holds was created (since the start, if it holds none); its
    maximum over the run and per window, and whether every robot's data reached every other.

    Per complete window also `within_window`: the fraction of ordered pairs (a, b) for which b
    holds, at the window's end, an item of a created in the window (a's data reached b inside
    the window, along a time-respecting path of contacts), and `age_at_end_max_s`. With one
    contact per union edge per window this cannot be 1 on a tree with a path of two edges or
    more unless contacts overlap (docs/design.md 1.9)."""
    n, ids = world.n, world.ids
    if not s.inventories:
        return {}
    worst = np.zeros((n, n))
    per_window = {w["index"]: np.zeros((n, n)) for w in windows}
    at_end = {w["index"]: np.full((n, n), -1.0) for w in windows if w["complete"]}  # newest[a] b held at the end
    latest: dict[int, list] = {}
    for stamp, b, newest in s.inventories:
        latest[b] = newest
        for w in windows:
            if w["index"] in at_end and stamp < w["end"] - 1e-9:
                at_end[w["index"]][:, b] = newest  # the last inventory of b before the end wins
        for a in range(n):
            if a == b:
                continue
            age = stamp - (newest[a] if newest[a] >= 0 else 0.0)
            worst[a, b] = max(worst[a, b], age)
            for w in windows:
                if w["start"] - 1e-9 <= stamp < w["end"] - 1e-9:
                    per_window[w["index"]][a, b] = max(per_window[w["index"]][a, b], age)
    windows_by = {w["index"]: w for w in windows}
    reached = all(latest.get(b) is not None and latest[b][a] >= 0 for a in range(n) for b in range(n) if a != b)
    return {
        "max_s": float(worst.max()),
        "pairs_max_s": {ids[a]: {ids[b]: float(worst[a, b]) for b in range(n) if b != a} for a in range(n)},
        "windows": [{"index": k, "max_s": float(m.max()), **_within_window(at_end.get(k), windows_by[k])}
                    for k, m in per_window.items()],
        "all_data_reached_everyone": bool(reached),
    }


def _within_window(held: np.ndarray | None, w: dict) -> dict:
    """held: (N, N) creation time of the newest item of a that b held at the window's end (-1:
    none), None for an incomplete window."""
    if held is None:
        return {}
    off = ~np.eye(len(held), dtype=bool)
    age = np.where(held >= 0, w["end"] - held, w["end"])
    return {"within_window": float((held[off] >= w["start"] - 1e-9).mean()) if off.any() else 1.0,
            "age_at_end_max_s": float(age[off].max()) if off.any() else 0.0}


def _data_per_contact(world, s: "Series", comm_pairs: list[np.ndarray]) -> dict:
    """Contacts are the intervals a pair spends within R_c (ground truth: comm_pairs[k], the
    (P, 2) pairs i < j in range at stamp k); the data delivered in a contact is the bytes of the
    bundles the pair exchanged during it. Memory and time grow with the pairs in range, not N^2."""
    if not len(s.stamps):
        return {}
    contacts = []  # (pair, start stamp, end stamp)
    open_since: dict[tuple[int, int], int] = {}
    for k, pairs in enumerate(comm_pairs):
        now = {(int(i), int(j)) for i, j in pairs}
        for pair in [p for p in open_since if p not in now]:
            contacts.append((pair, s.stamps[open_since.pop(pair)], s.stamps[k - 1]))
        for pair in now:
            open_since.setdefault(pair, k)
    contacts += [(pair, s.stamps[k], s.stamps[-1]) for pair, k in open_since.items()]
    exchanged: dict[tuple[int, int], list[tuple[float, int]]] = defaultdict(list)
    for stamp, a, b, size in s.bundles:
        exchanged[(min(a, b), max(a, b))].append((stamp, size))
    dt = world.control.dt
    volumes = [sum(size for stamp, size in exchanged.get(pair, ()) if t0 - dt - 1e-9 <= stamp <= t1 + 1e-9)
               for pair, t0, t1 in contacts]
    total = int(sum(size for *_, size in s.bundles))
    return {"contacts": len(contacts), "bytes_delivered": total,
            "bytes_per_contact_mean": float(np.mean(volumes)) if volumes else 0.0,
            "bytes_per_contact_max": float(max(volumes)) if volumes else 0.0,
            "contacts_with_data": int(sum(1 for v in volumes if v > 0))}


def _local(world, s: Series) -> dict:
    """The local safety layer and what it saved: per robot, the time it ran on its local layer
    and the time it stood still (planar speed below STILL_SPEED: a watchdog stop, a brake, a
    target held), the switches to local (takeovers), the agents' local solves and fallbacks."""
    dt = world.control.dt
    ids = world.ids
    speed = np.linalg.norm(s.twists[:, :, :2], axis=2) if len(s.stamps) else np.zeros((0, world.n))
    still = (speed < STILL_SPEED).sum(axis=0) * dt if len(s.stamps) else np.zeros(world.n)
    on = s.on_local
    takeovers = int((on[1:] & ~on[:-1]).sum() + on[:1].sum()) if len(on) else 0
    handbacks = int((on[:-1] & ~on[1:]).sum()) if len(on) else 0
    changed = np.argwhere(np.diff(on.astype(np.int8), axis=0, prepend=0) != 0) if len(on) else np.zeros((0, 2), int)
    switches = [{"t": float(s.stamps[k]), "robot": ids[i], "to": "local" if on[k, i] else "central"}
                for k, i in changed[:MAX_SWITCHES]]
    return {"enabled": world.local.enabled,
            "time_local_s": {rid: float(on[:, i].sum() * dt) for i, rid in enumerate(ids)},
            "stood_still_s": {rid: float(still[i]) for i, rid in enumerate(ids)},
            "stood_still_total_s": float(np.sum(still)),
            "takeovers": takeovers, "handbacks": handbacks,
            "switches": switches,  # the first MAX_SWITCHES, in time order
            "solves": len(s.local_commands),
            "fallbacks": sum(1 for c in s.local_commands if c[2])}


def _qp(s: Series, solve_ms: list[float]) -> dict:
    """Solves, times, fallbacks (ticks where some robot was braked, and robot-ticks braked),
    recoveries (ticks with a violated barrier being recovered, rows by kind) and slack.
    `assemble_solve_s`: the controller's assembly of the QP and PIQP's solve, summed over the
    ticks (s): a lower bound of the controller's time (its input checks, the QP's validation
    and the tick's report are not in it)."""
    recovery_rows: dict[str, int] = defaultdict(int)
    for m in s.status:
        for kind, count in (m["qp"].get("recovery") or {}).items():
            recovery_rows[kind] += int(count)
    return {
        "solves": len(s.status),
        **p50_p99_ms(solve_ms, scale=1.0),
        "fallbacks": sum(1 for m in s.status if m["qp"].get("fallback")),
        "fallback_robot_ticks": sum(len(m["qp"].get("fallback_robots") or ()) for m in s.status),
        "cluster_solves": sum(1 for m in s.status if m["qp"].get("clusters")),
        "recovery_ticks": sum(1 for m in s.status if m["qp"].get("recovery")),
        "recovery_rows": dict(recovery_rows),
        "slack_ticks": sum(1 for m in s.status if m["qp"].get("slack_total", 0.0) > SLACK_TOL),
        "assemble_solve_s": sum(m["qp"].get("assemble_ms", 0.0) + m["qp"]["solve_ms"] for m in s.status) / 1e3,
    }


def _prediction(s: Series) -> dict | None:
    """Realtime: how far ahead the coordinator predicted (s), the largest margin (m), the ticks
    with a robot slowed for its uncertainty; None in lockstep."""
    rec = [m["prediction"] for m in s.status if isinstance(m.get("prediction"), dict)]
    if not rec:
        return None
    horizon = [r.get("horizon_max", 0.0) for r in rec]
    return {"ticks": len(rec), "horizon_p50_s": float(np.median(horizon)), "horizon_max_s": float(max(horizon)),
            "margin_max_m": float(max(r.get("margin_max", 0.0) for r in rec)),
            "slowed_ticks": sum(1 for r in rec if r.get("slowed"))}


def _cut_off(world, edge: tuple[str, str], start: float, deadline: float) -> list[str]:
    """The scheduled faults (faults file: outages and partitions) that cut a robot of the edge off
    the auxiliary layer inside [start, deadline): "r4 partition 35.0-45.0 s", one each. An edge
    missed with one is a window the fault did not leave the team time for."""
    out = []
    ch = world.channel
    spans = [(o.robot, "outage", o.start, o.end) for o in ch.outages]
    spans += [(r, "partition", p.start, p.end) for p in ch.partitions for r in p.robots]
    for robot, what, a, b in spans:
        if robot in edge and a < deadline and b > start:
            out.append(f"{robot} {what} {a:g}-{b:g} s")
    return out


def outcome(metrics: dict) -> tuple[int, str]:
    """(exit code, one line) of a run that finished: 0 when it reached its duration, stayed safe,
    satisfied every judged window and, in real time, kept real time (`kept_real_time`);
    EXIT_BROKEN_PROMISE otherwise (1 is kept for a process that failed, 2 for bad input)."""
    problems = []
    loop = metrics.get("loop") or {}
    if loop and not loop["kept_real_time"]:
        problems.append(_not_real_time(loop))
    if not metrics.get("run_complete"):
        planned = metrics.get("duration_planned_s")
        problems.append(f"the run ended at {metrics.get('duration_s', 0):.2f} s"
                        + (f" of {planned:g} s" if isinstance(planned, (int, float)) else "") + ", before its duration"
                        + (" (the trace is truncated)" if metrics.get("trace_truncated") else ""))
    lost = metrics.get("states_unrecorded") or 0
    clock = metrics.get("clock") or (metrics.get("run") or {}).get("clock")
    if lost and clock == "lockstep":  # realtime: reported, not judged
        problems.append(f"the trace lacks {lost} of the robot states the world published (the recorder lost "
                        f"them: see its log)")
    if metrics.get("safety_ok") is False:
        problems.append(f"safety violated (min pair distance {metrics['min_pair_distance']:.3f} m < R_s "
                        f"{metrics['safety_radius']:.3f} m)")
    missed = [w for w in metrics.get("windows", []) if w["satisfied"] is False]
    if missed:
        parts = []
        for w in missed:
            late = [e for e in w["edges"] if e["connected_at"] is None or e["connected_at"] >= w["deadline"] - 1e-9]
            names = ", ".join(f"{e['edge'][0]}-{e['edge'][1]}" + (f" (cut off: {'; '.join(e['cut_off'])})"
                                                                  if e.get("cut_off") else "") for e in late)
            parts.append(f"window {w['index']}: {names}")
        problems.append(f"{len(missed)} of {metrics['windows_judged']} windows missed ({'; '.join(parts)})")
    left = [f"window {w['index']} left {', '.join(w['left_out'])} out" for w in metrics.get("windows", [])
            if w.get("left_out")]  # replan = "window": judged over the robots live at its start
    # robots whose states the trace lacks to the end (a dead bridge, a robot off the network):
    # the trace has not seen where they went, so "safe" is as far as it has seen
    dark = [f"{rid} from t = {last:.1f} s" if last is not None else f"{rid} never"
            for rid, last in sorted((metrics.get("unobserved_robots") or {}).items())]
    safe = f"safe as recorded ({', '.join(dark)} unobserved to the end)" if dark else "safe"
    refused = metrics.get("states_refused") or 0
    left_out = (f"; {refused} robot state{'s' if refused != 1 else ''} of the trace left out, as the run refuses them ("
                + ", ".join(f"{k} {v}" for k, v in (metrics.get("states_refused_reasons") or {}).items()) + ")"
                if refused else "")
    if not problems:
        return 0, f"outcome: complete, {safe}, every judged window satisfied" + (
            f" (re-planned: {'; '.join(left)}, lost at its start)" if left else "") + left_out
    return EXIT_BROKEN_PROMISE, "outcome: " + "; ".join(problems) + left_out


def _not_real_time(loop: dict) -> str:
    """The outcome's words for a realtime loop that did not keep real time, with its figures."""
    latency = loop.get("latency_p50_ms")
    return (f"the loop did not keep real time: {loop['ticks'] - loop['ticks_solved']} of {loop['ticks']} ticks "
            f"unsolved ({_percent(loop['unsolved_share'])}), {loop['commands_expired']} of {loop['commands_sent']} "
            f"commands expired ({_percent(loop['expired_share'])}; at most {_percent(loop['max_unsolved_share'])} "
            f"each: runtime.max_unsolved_share), {loop['watchdog_stops']} watchdog stops"
            + (f", loop latency p50 {_duration_ms(latency)}" if isinstance(latency, (int, float)) else ""))


def _percent(share: float) -> str:
    """A share (0..1) as a percentage that reads 0% only when it is 0 and 100% only when it is
    1 (a breach of a 0% limit must show): 0.0013 -> "0.13%", 0.25 -> "25%", 0.996 -> "99.6%"."""
    pct = 100 * share
    if 0 < pct < 0.01:
        return "<0.01%"
    if 0 < pct < 1:
        return f"{pct:.2g}%"
    if 99 < pct < 100:
        return f"{min(pct, 99.9):.1f}%"
    return f"{pct:.0f}%"


def _duration_ms(ms: float) -> str:
    """A duration given in ms, in ms under 1 s ("3.2 ms"), else in s ("1.25 s")."""
    return f"{ms:.1f} ms" if ms < 1e3 else f"{ms / 1e3:.2f} s"


def _edge_record(name, trig, connected_at, run_end, slack, hold_slack) -> dict:
    """One edge of one window. within_tp: the ground-truth contact came no later than the
    trigger plus the law's deadline; None if never triggered, realised before its trigger, or
    the run ended before the deadline without a contact."""
    tau = trig["t"] if trig else None
    tp = trig["tp"] if trig else None
    if trig is None or (connected_at is not None and connected_at < tau - 1e-9):
        within = None
    elif connected_at is None:
        within = None if tau + tp > run_end + 1e-9 else False
    else:
        within = connected_at <= tau + tp + 1e-9
    return {
        "edge": list(name), "triggered_at": tau, "h_at_trigger": trig["h"] if trig else None,
        "weight_at_trigger": trig.get("weight") if trig else None, "tp": tp,
        "connected_at": connected_at,
        "reconnection_time": connected_at - tau if (trig and connected_at is not None and connected_at >= tau) else None,
        "within_tp": within,
        "slack_used": slack > 0.0, "max_slack": slack,
        "hold_slack_used": hold_slack > 0.0,
    }


def _over_floor(windows: list[dict]) -> dict | None:
    """Median and largest reconnection time over its physical floor, over the triggered edges
    that reconnected (None without any): how far the law's deadline keeps robots from their best."""
    ratios = [e["over_floor"] for w in windows for e in w["edges"] if e.get("over_floor") is not None]
    if not ratios:
        return None
    return {"median": float(np.median(ratios)), "max": float(np.max(ratios)), "edges": len(ratios)}


NEAR_BOUNDARY = 0.5  # m: "near the boundary" is the last NEAR_BOUNDARY before R_c


def _closing_near_boundary(stamps: np.ndarray, gap: np.ndarray, rec: dict, R_c: float) -> float | None:
    """Mean closing speed (m/s) of a triggered reconnection over its last NEAR_BOUNDARY m before
    R_c (robot centres, from the trigger to the contact): where the paper says FT-CBF weakens.
    None without a trigger followed by a contact, or without two states in that band."""
    tau, at = rec["triggered_at"], rec["connected_at"]
    if tau is None or at is None or at < tau:
        return None
    k = np.flatnonzero((stamps >= tau - 1e-9) & (stamps <= at + 1e-9) & (gap <= R_c + NEAR_BOUNDARY))
    if len(k) < 2 or stamps[k[-1]] <= stamps[k[0]]:
        return None
    return float((gap[k[0]] - gap[k[-1]]) / (stamps[k[-1]] - stamps[k[0]]))


def _floor(rec: dict, R_c: float, closing_speed: float) -> tuple[float | None, float | None]:
    """(floor_s, over_floor): the physical minimum (d - R_c) / (a_i + a_j) of a reconnection from
    the trigger's separation d (control points; a the speed each reaches in every direction, as
    validate's), and the measured reconnection time over it. None where either is unknown."""
    h = rec["h_at_trigger"]
    if h is None or h >= 0 or closing_speed <= 0:
        return None, None
    floor = (math.sqrt(R_c**2 - h) - R_c) / closing_speed
    took = rec["reconnection_time"]
    return floor, (took / floor if took is not None and floor > 0 else None)


def _union_connected(n: int, pair_sets: list[np.ndarray]) -> bool:
    """Is the union over time of these communication graphs connected? (Definition 2)"""
    if n <= 1:
        return True
    pairs = np.concatenate([p for p in pair_sets if len(p)]) if any(len(p) for p in pair_sets) \
        else np.zeros((0, 2), np.int64)
    if len(pairs) == 0:
        return False
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, _ = connected_components(graph, directed=False)
    return count == 1


def write_metrics(out_dir: Path, metrics: dict) -> Path:
    path = Path(out_dir) / "metrics.json"
    path.write_text(json.dumps(metrics, indent=2, default=_json_default) + "\n")
    return path


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.bool_):
        return bool(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
