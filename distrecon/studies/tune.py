"""`distrecon tune WORLD`: the parameter advisor (`control.advisor`), then the best candidates
measured.

The advisor ranks (c, rho, alpha, m) by the deadline the speed limits can guarantee; what a
candidate costs the task (the control deviation) and whether the team keeps its windows with
several edges active at once is only known by running it. `tune` runs the world's own
parameters and the `simulate` best candidates in process (kinematic engine unless told), and
reports both: the trade-off is the user's to choose. `write` puts the chosen candidate (the
best measured one that kept every window safely, by deviation) into a world file.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import tomli_w

from distrecon.control.advisor import MARGIN, Candidate, advise, current
from distrecon.studies.pool import pool_map
from distrecon.world.load import parse_world
from distrecon.world.model import World
from distrecon.world.overrides import apply as apply_overrides

SHOWN = 5  # candidates predicted in the table (at least), whether run or not


def _measure(world_text: str, source: str, out: str) -> dict:
    from distrecon.launch.run import run

    world = parse_world(tomllib.loads(world_text), source=source)  # assets resolve beside the original
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "world.toml").write_text(world_text)
    m = run(world, out, world_text=world_text)
    floor = m.get("reconnection_over_floor") or {}
    return {"windows_satisfied": m["windows_satisfied"], "windows_judged": m["windows_judged"],
            "safety_ok": m["safety_ok"], "mean_control_deviation": m["mean_control_deviation"],
            "over_floor_median": floor.get("median"), "over_floor_max": floor.get("max"),
            "slack_ticks": m["qp"]["slack_ticks"], "triggers_beyond_reach": m["triggers_beyond_reach"]}


def _row(name: str, k: Candidate) -> dict:
    return {"name": name, **dataclasses.asdict(k), "predicted_over_floor": k.over_floor}


def kept_its_promise(row: dict) -> bool:
    """Safe, and every judged window satisfied (the measurement, not the prediction)."""
    m = row.get("measured") or {}
    return bool(m.get("safety_ok")) and m.get("windows_judged", 0) > 0 and \
        m["windows_satisfied"] == m["windows_judged"]


def tune(world: World, data: dict, source: str, out: Path, *, simulate: int = 3, margin: float | None = None,
         engine: str = "kinematic", workers: int | None = None, progress: bool = False) -> dict:
    """The advisor's ranking and, for the world's parameters and the `simulate` best candidates
    whose window fits, a run each under out/runs/<name>/. data: the world file's TOML table
    (overrides laid over it), source: its path.
    Returns {"rows": [...], "chosen": name or None}."""
    ranked = advise(world, MARGIN if margin is None else margin)
    fits = [k for k in ranked if k.window_ok][:max(simulate, SHOWN)]
    rows = [_row("current", current(world))] + [_row(f"candidate{q + 1}", k) for q, k in enumerate(fits)]
    if isinstance(data.get("pybullet"), dict) and "robot" in data["pybullet"]:  # the model, wherever the file goes
        data = apply_overrides(data, {"pybullet.robot": str(world.pybullet.robot_path(world.source).resolve())})
    texts = []  # each row's world file as `write` gives it; its runs use `engine`
    for row in rows:
        over = {"reconnection.c": row["c"], "reconnection.rho": row["rho"], "reconnection.alpha": row["alpha"],
                "reconnection.m": row["m"]}
        texts.append(tomli_w.dumps(apply_overrides(data, over, f"tune {row['name']}")))
    if simulate > 0:
        run_rows = rows[:simulate + 1]  # the world's own parameters and the `simulate` best
        jobs = [(_measure, tomli_w.dumps(apply_overrides(tomllib.loads(text), {"engine": engine})), source,
                 str(out / "runs" / row["name"])) for row, text in zip(run_rows, texts)]
        for row, result in zip(run_rows, pool_map(jobs, "tune", workers, progress)):
            row["measured"] = None if isinstance(result, Exception) else result
            if isinstance(result, Exception):
                row["error"] = f"{type(result).__name__}: {result}"
    good = [(row, text) for row, text in zip(rows, texts) if row["name"] != "current" and kept_its_promise(row)]
    good.sort(key=lambda rt: rt[0]["measured"]["mean_control_deviation"] or 0.0)
    chosen = good[0] if good else None
    return {"rows": rows, "ranked": len(ranked), "chosen": chosen[0]["name"] if chosen else None,
            "chosen_text": chosen[1] if chosen else None}


def table(result: dict) -> str:
    """The trade-off as text: prediction and, where run, measurement per row."""
    head = ("name          c      rho  alpha  m   Tp_max   recon  /floor | windows  safe  deviation  "
            "/floor med  max   slack")
    lines = [head]
    for r in result["rows"]:
        m = r.get("measured") or {}
        measured = (f"{m['windows_satisfied']}/{m['windows_judged']:<5} {'yes' if m['safety_ok'] else 'NO ':<4} "
                    f"{m['mean_control_deviation'] or 0:9.3f}  {m['over_floor_median'] or 0:9.1f} "
                    f"{m['over_floor_max'] or 0:5.1f} {m['slack_ticks']:6d}" if m else
                    ("  (failed: " + r["error"] + ")" if r.get("error") else "  (not run)"))
        lines.append(f"{r['name']:<12} {r['c']:6.3f} {r['rho']:4.2f} {r['alpha']:5.2f} {r['m']:2d} {r['tp_max']:7.2f} "
                     f"{r['reconnect_s']:7.2f} {r['predicted_over_floor']:6.1f}x | {measured}")
    lines.append("Tp_max: the guaranteed deadline from the task's reach; recon: an unobstructed reconnection from "
                 "there; /floor: over the physical minimum (d - R_c) / (a_i + a_j)")
    ran = any(r.get("measured") for r in result["rows"])
    lines.append(f"chosen: {result['chosen']} (safe, every window kept, least deviation)" if result["chosen"] else
                 "chosen: none (no candidate run kept every window safely)" if ran else
                 "chosen: none (nothing was run: a choice is made on measurements, --simulate K)")
    return "\n".join(lines)
