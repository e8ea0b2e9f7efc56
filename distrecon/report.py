"""Experiments and their reports: `compare` (policies side by side), `sweep` (team sizes and
window lengths), `report` (re-draw everything from saved traces).

A compare directory holds one run directory per policy (`<policy>/trace.mcap`, metrics.json),
`figures/` and `report.md` (the metrics side by side and the paper's claims, checked). A sweep
directory holds `runs/<n>-<T>-<config>/`, `sweep.json`, `figures/` and `report.md`. Runs are
independent: they go to a process pool, as many at a time as there are cores.
"""

from __future__ import annotations

import json
import logging
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from distrecon.claims import check_claims, claims_markdown
from distrecon.config import World, parse_world
from distrecon.errors import RunFailure
from distrecon.generate import patrol_world, to_toml
from distrecon.policies import Policy
from distrecon.trace import TraceError

log = logging.getLogger(__name__)


def _policy_dir(policy: str) -> str:
    return policy.replace(":", "_")


def _run_one(world_path: str, world_text: str, faults: str | None, policy: str, out: str, overrides: dict) -> dict:
    """One in-process run (in a worker process)."""
    from distrecon.config import load_world
    from distrecon.runner import run

    world = load_world(world_path, faults=faults).with_overrides(policy=Policy.parse(policy), **overrides)
    faults_text = Path(faults).read_text() if faults else None
    return run(world, out, world_text=world_text, faults_text=faults_text)


def _pool_map(jobs: list[tuple], desc: str, workers: int | None, progress: bool) -> list:
    """Each job's result, or the exception it raised (logged): one failing run does not lose
    the others."""
    workers = workers or os.cpu_count() or 1
    results: list = [None] * len(jobs)
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        futures = {pool.submit(*job): k for k, job in enumerate(jobs)}
        with tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress) as bar:
            for f in as_completed(futures):
                k = futures[f]
                try:
                    results[k] = f.result()
                except Exception as exc:  # noqa: BLE001 - reported with the run it belongs to
                    log.error("%s: run %s failed: %s", desc, jobs[k][-2], exc)
                    results[k] = exc
                bar.update(1)
    return results


def _failed(names, results: list) -> dict[str, str]:
    """name -> error, for the jobs (named in order) that raised."""
    return {str(name): f"{type(r).__name__}: {r}" for name, r in zip(names, results) if isinstance(r, Exception)}


# --- compare --------------------------------------------------------------------------------------


def compare(world_path: str, policies: list[str], out: Path, *, faults: str | None = None, duration=None,
            seed=None, engine=None, workers=None, progress=False) -> dict:
    """Run every policy on the same world and seed; figures, table and claims into out."""
    out.mkdir(parents=True, exist_ok=True)
    text = Path(world_path).read_text()
    overrides = {k: v for k, v in (("duration", duration), ("seed", seed), ("engine", engine)) if v is not None}
    jobs = [(_run_one, world_path, text, faults, p, str(out / _policy_dir(p)), overrides) for p in policies]
    results = _pool_map(jobs, "policies", workers, progress)
    done = [p for p, r in zip(policies, results) if not isinstance(r, Exception)]
    failed = _failed(policies, results)
    (out / "compare.json").write_text(json.dumps({"world": world_path, "policies": done, "failed": failed},
                                                 indent=2) + "\n")
    result = redraw_compare(out) if done else {"figures": [], "claims": []}
    if failed:
        raise RunFailure(f"compare: {', '.join(failed)} failed ({'; '.join(failed.values())}); "
                         f"the others are in {out} (compare.json)")
    return result


def redraw_compare(out: Path) -> dict:
    """Figures, snapshots, claims and report.md of a compare directory, from its traces."""
    from distrecon.plots import Run, all_figures
    from distrecon.runner import write_metrics
    from distrecon.snapshots import render

    dirs = [out / _policy_dir(p) for p in _read_json(out / "compare.json")["policies"]]
    if not dirs:
        raise TraceError(f"{out}: compare.json lists no run that completed")
    runs = [Run.load(d) for d in dirs]
    for d, run in zip(dirs, runs):
        write_metrics(d, _recomputed(d, run.metrics))
    figures = all_figures(runs, out / "figures")
    world = runs[0].trace.world
    for run in runs:
        end = world.duration
        render(run.trace, [0.0, end / 2, end], out / _policy_dir(run.label) / "figures")
    metrics = {r.label: r.metrics for r in runs}
    claims = check_claims(metrics)
    (out / "claims.json").write_text(json.dumps([c.as_dict() for c in claims], indent=2) + "\n")
    (out / "report.md").write_text(compare_markdown(world, metrics, claims, figures, out))
    return {"figures": [str(f) for f in figures], "claims": [c.as_dict() for c in claims]}


def _read_json(path: Path):
    """A results file of ours, or TraceError saying what is wrong with it."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise TraceError(f"{path}: unreadable ({exc})") from None


def _recomputed(run_dir: Path, metrics: dict) -> dict:
    """Metrics recomputed from the trace, keeping what only the run itself could write
    (`up`'s "run" section: processes, restarts, wall time)."""
    try:
        old = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError):
        old = {}
    return {**{k: v for k, v in old.items() if k not in metrics}, **metrics}


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def _f(x, digits=3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def metrics_table(metrics: dict[str, dict]) -> str:
    lines = ["| policy | windows satisfied | reconnection time mean / max (s) | within Tp | slack used | "
             "control deviation (m/s) | distance to target (m) | min pair distance (m) | safe | QP p50 (ms) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for policy, m in metrics.items():
        edges = [e for w in m["windows"] for e in w["edges"]]
        times = [e["reconnection_time"] for e in edges if e["reconnection_time"] is not None]
        within = [e["within_tp"] for e in edges if e["within_tp"] is not None]
        slack = sum(1 for e in edges if e["slack_used"])
        lines.append(
            f"| {policy} | {m['windows_satisfied']}/{m['windows_judged']} | {_f(_mean(times), 2)} / "
            f"{_f(max(times) if times else None, 2)} | {sum(within)}/{len(within)} | {slack}/{len(edges)} | "
            f"{_f(m['mean_control_deviation'])} | {_f(m['mean_distance_to_target'])} | {_f(m['min_pair_distance'])} | "
            f"{'yes' if m['safety_ok'] else 'NO'} | {_f(m['qp']['p50_ms'], 2)} |")
    return "\n".join(lines) + "\n"


def edges_table(metrics: dict[str, dict]) -> str:
    lines = ["| policy | window | edge | triggered (s) | Tp (s) | connected (s) | within Tp | slack |",
             "|---|---|---|---|---|---|---|---|"]
    for policy, m in metrics.items():
        for w in m["windows"]:
            for e in w["edges"]:
                within = {True: "yes", False: "**no**", None: "-"}[e["within_tp"]]
                lines.append(f"| {policy} | {w['index']} | {e['edge'][0]}-{e['edge'][1]} | {_f(e['triggered_at'], 2)} | "
                             f"{_f(e['tp'], 2)} | {_f(e['connected_at'], 2)} | {within} | "
                             f"{'yes' if e['slack_used'] else 'no'} |")
    return "\n".join(lines) + "\n"


def compare_markdown(world: World, metrics: dict, claims, figures, out: Path) -> str:
    parts = [f"# `{world.name}`: policies compared", "",
             f"{world.n} robots, {world.duration:g} s, seed {world.seed}, engine {world.engine}; "
             f"R_c = {world.comm_range:g} m, c = {world.reconnection.c:g}, rho = {world.reconnection.rho:g}, "
             f"alpha = {world.reconnection.alpha:g}.", "", metrics_table(metrics), claims_markdown(claims, world.name),
             "## Figures", ""]
    parts += [f"![{Path(f).stem}]({Path(f).relative_to(out)})" for f in figures]
    parts += ["", "## Every edge of every window", "", edges_table(metrics)]
    return "\n".join(parts) + "\n"


# --- single runs -------------------------------------------------------------------------------------


def run_report(run_dir: Path) -> Path:
    """figures/ and report.md for one run directory (what `up` leaves)."""
    from distrecon.plots import Run, all_figures

    run = Run.load(run_dir)
    figures = all_figures([run], run_dir / "figures")
    claims = [c for c in check_claims({run.label: run.metrics}) if c.held is not None]
    m = run.metrics
    parts = [f"# Run `{run_dir.name}`: `{run.trace.world.name}` with {run.label}", "", metrics_table({run.label: m})]
    if claims:
        parts.append(claims_markdown(claims, run.trace.world.name))
    aoi = m.get("age_of_information") or {}
    if aoi:
        parts.append(f"Age of information: at most {aoi['max_s']:.1f} s; every robot's data reached every other: "
                     f"{aoi['all_data_reached_everyone']}.\n")
    parts += ["## Figures", ""] + [f"![{f.stem}]({f.relative_to(run_dir)})" for f in figures]
    snaps = sorted((run_dir / "figures").glob("snapshot_*.png"))
    parts += [f"![{s.stem}]({s.relative_to(run_dir)})" for s in snaps]
    parts += ["", "## Edges", "", edges_table({run.label: m})]
    path = run_dir / "report.md"
    path.write_text("\n".join(parts) + "\n")
    return path


# --- sweep ------------------------------------------------------------------------------------------


def sweep_world(template: World, n: int, window: float, config: int, engine: str) -> dict:
    """A generated world of n robots with the template's method and robots' parameters."""
    d = patrol_world(n, seed=config, union="tree", spacing=3.0, window=window, windows=2,
                     rate=template.control.rate, name=f"sweep-n{n}-T{window:g}-c{config}")
    rc = template.reconnection
    d["reconnection"].update({"c": rc.c, "rho": rc.rho, "alpha": rc.alpha, "m": rc.m, "policy": str(rc.policy)})
    d["communication"]["range"] = template.comm_range
    d["safety"] = {"radius": template.safety.radius, "gamma": template.safety.gamma, "class_k": template.safety.class_k}
    d["engine"] = engine
    return d


def _sweep_one(world_text: str, out: str) -> dict:
    from distrecon.runner import run

    world = parse_world(tomllib.loads(world_text), source=str(Path(out) / "world.toml"))
    (Path(out)).mkdir(parents=True, exist_ok=True)
    (Path(out) / "world.toml").write_text(world_text)
    m = run(world, out, world_text=world_text)
    return {"n_robots": world.n, "window": world.reconnection.window.length,
            "mean_control_deviation": m["mean_control_deviation"], "windows_satisfied": m["windows_satisfied"],
            "windows_judged": m["windows_judged"], "safety_ok": m["safety_ok"],
            "mean_distance_to_target": m["mean_distance_to_target"], "qp_p50_ms": m["qp"]["p50_ms"]}


def sweep(world_path: str, robots: list[int], windows: list[float], configs: int, out: Path, *,
          engine: str = "kinematic", workers=None, progress=False) -> dict:
    from distrecon.config import load_world

    template = load_world(world_path)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for n in robots:
        for T in windows:
            for c in range(configs):
                d = sweep_world(template, n, T, c, engine)
                jobs.append((_sweep_one, to_toml(d), str(out / "runs" / f"n{n}-T{T:g}-c{c}")))
    results = _pool_map(jobs, "sweep", workers, progress)
    rows = []
    for (n, T, c), result, job in zip(((n, T, c) for n in robots for T in windows for c in range(configs)),
                                      results, jobs):
        run = str(Path(job[2]).relative_to(out))
        row = {"n_robots": n, "window": T, "error": _failed([run], [result])[run]} \
            if isinstance(result, Exception) else result
        rows.append({**row, "config": c, "run": run})
    (out / "sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
    result = redraw_sweep(out)
    failed = _failed((job[2] for job in jobs), results)
    if failed:
        raise RunFailure(f"sweep: {len(failed)} of {len(jobs)} runs failed ({'; '.join(failed.values())}); "
                         f"sweep.json marks them")
    return result


def redraw_sweep(out: Path) -> dict:
    from distrecon.plots import sweep_plot

    rows = _read_json(out / "sweep.json")
    if not isinstance(rows, list) or not all(isinstance(r, dict) and {"n_robots", "window", "config"} <= set(r)
                                             for r in rows):
        raise TraceError(f"{out / 'sweep.json'}: not a sweep's results")
    failed = [r for r in rows if "error" in r]
    rows = [r for r in rows if "error" not in r]
    figures = sweep_plot(rows, out / "figures") if rows else []
    lines = ["# Sweep: control deviation against team size and window length", "",
             "Generated worlds (distrecon.generate.patrol_world: a jittered grid of homes 3 m apart, a small "
             "patrol triangle each, the union graph a spanning tree of the homes), two windows each; the "
             "template world's method parameters.", "",
             "| robots | window (s) | config | control deviation (m/s) | windows satisfied | safe |", "|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["n_robots"], r["window"], r["config"])):
        lines.append(f"| {r['n_robots']} | {r['window']:g} | {r['config']} | {_f(r['mean_control_deviation'])} | "
                     f"{r['windows_satisfied']}/{r['windows_judged']} | {'yes' if r['safety_ok'] else 'NO'} |")
    for r in failed:
        lines.append(f"| {r['n_robots']} | {r['window']:g} | {r['config']} | failed: {r['error']} | - | - |")
    lines += ["", "## Figures", ""] + [f"![{f.stem}]({f.relative_to(out)})" for f in figures]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return {"figures": [str(f) for f in figures], "rows": rows, "failed": failed}


# --- report -----------------------------------------------------------------------------------------


def report(path: Path) -> list[Path]:
    """Re-draw every figure of a run, compare or sweep directory from its saved traces (or of
    every run directory in a folder of them); the report.md files written."""
    if not path.is_dir():
        raise TraceError(f"{path}: not a directory")
    if (path / "sweep.json").exists():
        redraw_sweep(path)
        return [path / "report.md"]
    if (path / "compare.json").exists():
        redraw_compare(path)
        return [path / "report.md"]
    if any(path.glob("trace.*")):
        return [run_report(path)]  # a damaged trace says so: the error is not swallowed
    runs = [d for d in sorted(path.iterdir()) if d.is_dir() and any(d.glob("trace.*"))]
    if not runs:
        raise TraceError(f"{path}: no trace, compare.json or sweep.json here")
    return [run_report(d) for d in runs]  # a folder of runs (up's runs/): each on its own
