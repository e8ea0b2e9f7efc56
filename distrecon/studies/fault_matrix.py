"""`distrecon bench faults`: the realtime fault matrix, and the largest aux latency that keeps
the guarantee.

Every cell is one `up --clock realtime` run of a world under a fault file (or none), with the
channel process in the loop (a world that ships with real radios, `aux = "direct"`, is run with
the channel so that the fault applies). Per cell: the exit code, safety (min pair distance vs
R_s), windows satisfied / judged, every missed edge with the scheduled faults that cut a robot of
it off (a fault that leaves the team no time for the deadline says so per edge, see
`analysis.metrics.outcome`), QP solves, fallbacks (ticks and robot-ticks braked, as a share of
solves), recoveries, the world's deadline misses and loop latency, and the prediction horizon.
Cells run one at a time (realtime runs must not share the two cores with each other).
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from pathlib import Path

from distrecon.world.generate import patrol_world, to_toml
from distrecon.world.shipped import WORLDS_DIR

log = logging.getLogger(__name__)

FAULTS = ("none", "loss10", "loss30", "burst", "latency200", "outage5s", "partition10s", "latency500")
# name -> (world file or "generated:<n>", overrides)
MATRIX_WORLDS = {
    "patrol5": ("patrol5.toml", {}),
    "patrol5-kinematic": ("patrol5.toml", {"engine": "kinematic"}),
    "obstacles": ("obstacles.toml", {}),
    "lab3": ("lab3.toml", {"runtime.aux": "channel"}),
    "team10": ("generated:10", {"runtime.aux": "channel"}),
}


def _world_path(spec: str, tmp: Path) -> Path:
    if spec.startswith("generated:"):
        n = int(spec.split(":")[1])
        path = tmp / f"team{n}.toml"
        if not path.exists():
            path.write_text(to_toml(patrol_world(n, seed=0, name=f"team{n}")))
        return path
    return WORLDS_DIR / spec


def run_cell(world_path: Path, overrides: dict, faults: str | None, out: Path) -> dict:
    """One realtime run through `up`; its figures of the matrix ({"skipped": why} when the fault
    file does not apply to the world, e.g. it partitions robots the world does not have)."""
    from distrecon import load_world
    from distrecon.launch.up import Up
    from distrecon.world.reader import WorldError

    try:
        world = load_world(world_path, faults=faults, overrides=overrides)
    except WorldError as exc:
        return {"skipped": str(exc)}
    up = Up(world, str(world_path), out, "realtime", overrides, progress=False, report=False, faults=faults)
    code = up.run()
    m = json.loads((out / "metrics.json").read_text())
    w, c, q = m["nodes"].get("world", {}), m["nodes"].get("coordinator", {}), m["qp"]
    missed = [{"window": win["index"], "edge": e["edge"], "cut_off": e.get("cut_off", [])}
              for win in m["windows"] if win["satisfied"] is False for e in win["edges"]
              if e["connected_at"] is None or e["connected_at"] >= win["deadline"] - 1e-9]
    solves = q["solves"] or 1
    return {
        "exit_code": code, "complete": m["run_complete"], "safe": m["safety_ok"],
        "min_pair_distance_m": m["min_pair_distance"], "safety_radius_m": m["safety_radius"],
        "windows_satisfied": m["windows_satisfied"], "windows_judged": m["windows_judged"],
        "missed_edges": missed,
        "missed_explained_by_fault": bool(missed) and all(e["cut_off"] for e in missed),
        "qp_solves": q["solves"], "world_ticks": round(m["duration_s"] * world.control.rate),
        "fallback_ticks": q["fallbacks"], "fallback_percent": 100.0 * q["fallbacks"] / solves,
        "fallback_robot_ticks": q.get("fallback_robot_ticks", 0), "recovery_ticks": q.get("recovery_ticks", 0),
        "deadline_misses": w.get("deadline_misses", 0), "watchdog_stops": w.get("watchdog_stops", 0),
        "expired_commands": w.get("rejected.expired", 0),
        "latency_p50_ms": w.get("latency_p50_ms"), "latency_p99_ms": w.get("latency_p99_ms"),
        "prediction": m.get("prediction"), "coordinator_ticks": c.get("ticks"),
        "wall_s": (m.get("run") or {}).get("wall_s"),
    }


def matrix(worlds=tuple(MATRIX_WORLDS), faults=FAULTS, seconds: float | None = None, progress=None) -> dict:
    """The matrix (world x fault) as a dict of JSON-able cells, and a summary of the targets:
    0 safety violations; fallback ticks <= 1% of solves; every judged window satisfied where
    no scheduled fault explains a miss."""
    cells: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in worlds:
            spec, overrides = MATRIX_WORLDS[name]
            path = _world_path(spec, tmp)
            ov = dict(overrides, **({"duration": seconds} if seconds else {}))
            for fault in faults:
                fpath = None if fault == "none" else str(WORLDS_DIR / "faults" / f"{fault}.toml")
                log.info("fault matrix: %s x %s", name, fault)
                cell = run_cell(path, ov, fpath, tmp / f"{name}-{fault}")
                cells[f"{name} x {fault}"] = cell
                if progress:
                    progress(name, fault, cell)
    ran = {k: c for k, c in cells.items() if "skipped" not in c}
    unexplained = [k for k, c in ran.items() if c["missed_edges"] and not c["missed_explained_by_fault"]]
    return {"machine": {"cpus": os.cpu_count()}, "cells": cells, "summary": {
        "cells": len(ran), "skipped": [k for k in cells if k not in ran],
        "unsafe_cells": [k for k, c in ran.items() if c["safe"] is False],
        "cells_over_1pct_fallbacks": [k for k, c in ran.items() if c["fallback_percent"] > 1.0],
        "cells_missing_windows_unexplained": unexplained,
        "cells_missing_windows_explained_by_fault": [k for k, c in ran.items() if c["missed_explained_by_fault"]],
    }}


def latency_sweep(latencies=(0.2, 0.35, 0.5, 0.75, 1.0), world: str = "patrol5", seconds: float | None = None) -> dict:
    """patrol5 (or another matrix world) with L seconds each way (jitter L / 4, 2% reorder):
    the largest L that stays safe and satisfies every judged window."""
    spec, overrides = MATRIX_WORLDS[world]
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = _world_path(spec, tmp)
        for L in latencies:
            ov = dict(overrides, **({"duration": seconds} if seconds else {}))
            for link in ("uplink", "downlink"):
                ov.update({f"channel.{link}.latency": L, f"channel.{link}.jitter": L / 4,
                           f"channel.{link}.reorder": 0.02})
            rows[f"{L:g}"] = run_cell(path, ov, None, tmp / f"lat{L:g}")
    largest = None
    for L in sorted(latencies):  # the guarantee holds up to the first latency at which it does not
        c = rows[f"{L:g}"]
        if not (c["safe"] and c["windows_satisfied"] == c["windows_judged"]):
            break
        largest = float(L)
    return {"world": world, "cells": rows, "largest_latency_keeping_the_guarantee_s": largest}
