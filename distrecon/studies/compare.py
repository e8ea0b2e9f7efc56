"""`distrecon compare`: every policy on the same world and seed, side by side.

A compare directory holds one run directory per policy (`<policy>/trace.mcap`, metrics.json),
compare.json (the policies that ran and those that failed), `figures/`, `report.md` and
claims.json (`analysis.pages.redraw_compare`). The runs go to a process pool.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from distrecon.analysis.pages import policy_dir, redraw_compare
from distrecon.errors import RunFailure
from distrecon.studies.pool import failed, pool_map


def _run_one(world_path: str, faults: str | None, overrides: dict, out: str) -> dict:
    """One in-process run (in a worker process)."""
    from distrecon import load_world
    from distrecon.launch.run import run

    world = load_world(world_path, faults=faults, overrides=overrides)
    faults_text = Path(faults).read_text() if faults else None
    return run(world, out, world_text=Path(world_path).read_text(), faults_text=faults_text, overrides=overrides)


def compare(world_path: str, policies: list[str], out: Path, *, faults: str | None = None,
            overrides: dict[str, Any] | None = None, workers=None, progress=False) -> dict:
    """Run every policy on the same world (with `overrides`, dotted keys) and seed; figures,
    table and claims into out."""
    out.mkdir(parents=True, exist_ok=True)
    base = dict(overrides or {})
    jobs = [(_run_one, world_path, faults, {**base, "reconnection.policy": p}, str(out / policy_dir(p)))
            for p in policies]
    results = pool_map(jobs, "policies", workers, progress)
    done = [p for p, r in zip(policies, results) if not isinstance(r, Exception)]
    bad = failed(policies, results)
    (out / "compare.json").write_text(json.dumps({"world": world_path, "policies": done, "failed": bad},
                                                 indent=2) + "\n")
    result = redraw_compare(out) if done else {"figures": [], "claims": []}
    if bad:
        raise RunFailure(f"compare: {', '.join(bad)} failed ({'; '.join(bad.values())}); "
                         f"the others are in {out} (compare.json)")
    return result
