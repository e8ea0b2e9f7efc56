"""Reports from saved runs: the pages and the summary, drawn from traces (this runs nothing).

A run directory (what `run` and `up` leave) gets `figures/` and `report.md`; a compare directory
(`studies.compare`: one run directory per policy, compare.json) gets the metrics side by side
and the paper's claims, checked; a sweep directory (`studies.sweep`: runs/, sweep.json) its
table and figures. `report(path)` re-draws whichever `path` is, with metrics recomputed from
the traces by the current code. `summary(metrics)` is the text `run` and `up` print.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from distrecon.analysis.claims import check_claims, claims_markdown, sweep_trends, trends_markdown
from distrecon.protocol.trace import TraceError
from distrecon.world.model import World

log = logging.getLogger(__name__)


def policy_dir(policy: str) -> str:
    """The run directory of a policy inside a compare directory (ptcbf:0.5 -> ptcbf_0.5)."""
    return policy.replace(":", "_")


# --- compare --------------------------------------------------------------------------------------


def redraw_compare(out: Path) -> dict:
    """Figures, snapshots, claims and report.md of a compare directory, from its traces."""
    from distrecon.analysis.metrics import write_metrics
    from distrecon.analysis.plots import Run, all_figures
    from distrecon.analysis.snapshots import render

    listed = read_json(out / "compare.json")
    policies = listed.get("policies") if isinstance(listed, dict) else None
    if not isinstance(policies, list) or not all(isinstance(p, str) for p in policies):
        raise TraceError(f"{out / 'compare.json'}: not a compare's results (no list of policies)")
    dirs = [out / policy_dir(p) for p in policies]
    if not dirs:
        raise TraceError(f"{out}: compare.json lists no run that completed")
    runs = [Run.load(d) for d in dirs]
    for d, run in zip(dirs, runs):
        write_metrics(d, _recomputed(d, run.metrics))
    figures = all_figures(runs, out / "figures")
    world = runs[0].trace.world
    for run in runs:
        end = run.metrics.get("duration_s")  # what ran, if a run ended early
        end = world.duration if end is None else end
        render(run.trace, [0.0, end / 2, end], out / policy_dir(run.label) / "figures")
    metrics = {r.label: r.metrics for r in runs}
    claims = check_claims(metrics)
    (out / "claims.json").write_text(json.dumps([c.as_dict() for c in claims], indent=2) + "\n")
    (out / "report.md").write_text(compare_markdown(world, metrics, claims, figures, out))
    return {"figures": [str(f) for f in figures], "claims": [c.as_dict() for c in claims]}


def read_json(path: Path):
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


def _faults_seen(m: dict) -> list[str]:
    """What the links and the robots' silences did to a run, in a line each (nothing for a run
    without either): the auxiliary layer's drops each way, the world's watchdog stops, and the
    robots planned around without a fresh state (the safety verdict is on the states recorded)."""
    lines = []
    aux = (m.get("links") or {}).get("aux") or {}
    ways = []
    for way in ("up", "down"):
        sent = sum(r.get(way, {}).get("sent", 0) for r in aux.values())
        dropped = sum(r.get(way, {}).get("dropped", 0) for r in aux.values())
        if dropped:
            ways.append(f"{way} {dropped} of {sent} ({100 * dropped / max(sent, 1):.0f}%)")
    if ways:
        lines.append("auxiliary layer dropped: " + ", ".join(ways))
    stops = ((m.get("nodes") or {}).get("world") or {}).get("watchdog_stops")
    if stops:
        lines.append(f"watchdog stops (a robot without a valid command stood still): {stops}")
    stale = m.get("stale_robots") or {}
    if stale:
        lines.append("robots planned around without a fresh state (their discs grown; safety is judged on the states "
                     "recorded): " + ", ".join(f"{rid} {g['seconds']:.1f} s (t = {g['from_s']:.1f}-{g['to_s']:.1f} s)"
                                               for rid, g in sorted(stale.items())))
    return lines


def _run_outcome(m: dict) -> list[str]:
    """The lines that say how the run went, before its numbers: the outcome (as the summary
    prints it: an early end, a truncated trace, a broken promise), the processes that did not
    exit cleanly and the restarts (`up`'s `run` record)."""
    from distrecon.analysis.metrics import outcome

    lines = [f"**{outcome(m)[1]}**", ""] + [f"{line[0].upper()}{line[1:]}.\n" for line in _faults_seen(m)]
    run = m.get("run") or {}
    failed = {name: how for name, how in (run.get("processes") or {}).items() if how != "exit code 0"}
    if failed:
        lines += ["Processes that did not exit cleanly: " + ", ".join(f"{name} ({how})" for name, how in failed.items())
                  + ".", ""]
    if run.get("restarts"):
        lines += ["Restarted: " + ", ".join(f"{name} {n} time{'s' if n != 1 else ''}"
                                           for name, n in run["restarts"].items()) + ".", ""]
    return lines


def run_report(run_dir: Path) -> Path:
    """figures/ and report.md for one run directory (what `up` leaves)."""
    from distrecon.analysis.plots import Run, all_figures

    run = Run.load(run_dir)
    figures = all_figures([run], run_dir / "figures")
    claims = [c for c in check_claims({run.label: run.metrics}) if c.held is not None]
    m = _recomputed(run_dir, run.metrics)  # with up's record of the processes and restarts
    run_id = (m.get("run") or {}).get("id")
    parts = [f"# Run `{run_dir.name}`: `{run.trace.world.name}` with {run.label}"
             + (f" (run id `{run_id}`)" if run_id and run_id != run_dir.name else ""), "", *_run_outcome(m),
             metrics_table({run.label: m})]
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


def redraw_sweep(out: Path) -> dict:
    from distrecon.analysis.plots import sweep_plot

    rows = read_json(out / "sweep.json")
    if not isinstance(rows, list) or not all(isinstance(r, dict) and {"n_robots", "window", "config"} <= set(r)
                                             for r in rows):
        raise TraceError(f"{out / 'sweep.json'}: not a sweep's results")
    failed = [r for r in rows if "error" in r]
    rows = [r for r in rows if "error" not in r]
    figures = sweep_plot(rows, out / "figures") if rows else []
    varied = sorted({k for r in rows + failed for k in r.get("vary", {})})
    lines = ["# Sweep: control deviation against team size and window length"
             + (f" and {', '.join(varied)}" if varied else ""), "",
             "Generated worlds (distrecon.world.generate.patrol_world: a jittered grid of homes 3 m apart, a small "
             "patrol triangle each, the union graph a spanning tree of the homes), two windows each; the "
             "template world's method parameters" + (", with the varied keys laid over them." if varied else "."), "",
             "| robots | window (s) | " + "".join(f"{k} | " for k in varied)
             + "config | control deviation (m/s) | windows satisfied | safe |",
             "|---|---|" + "---|" * len(varied) + "---|---|---|---|"]

    def cells(r) -> str:
        return "".join(f"{r.get('vary', {}).get(k, '-'):g} | " if k in r.get("vary", {}) else "- | " for k in varied)

    def order(r):
        return (r["n_robots"], r["window"], tuple(r.get("vary", {}).get(k, 0) for k in varied), r["config"])

    for r in sorted(rows, key=order):
        lines.append(f"| {r['n_robots']} | {r['window']:g} | {cells(r)}{r['config']} | "
                     f"{_f(r['mean_control_deviation'])} | "
                     f"{r['windows_satisfied']}/{r['windows_judged']} | {'yes' if r['safety_ok'] else 'NO'} |")
    for r in failed:
        lines.append(f"| {r['n_robots']} | {r['window']:g} | {cells(r)}{r['config']} | failed: {r['error']} | - | - |")
    trends = sweep_trends(rows)
    lines += ["", trends_markdown(trends)]
    lines += ["", "## Figures", ""] + [f"![{f.stem}]({f.relative_to(out)})" for f in figures]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return {"figures": [str(f) for f in figures], "rows": rows, "failed": failed,
            "trends": [c.as_dict() for c in trends]}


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


# --- the summary a run prints ----------------------------------------------------------------------


def summary(metrics: dict) -> str:
    """A readable summary of a metrics dict."""

    def t(x):
        return "   -   " if x is None else f"{x:7.2f}"

    lines = [f"world {metrics['world']}  policy {metrics['policy']}  robots {metrics['n_robots']}  "
             f"duration {metrics['duration_s']:.1f} s"]
    for w in metrics["windows"]:
        state = {True: "satisfied", False: "NOT satisfied", None: "open (run ended first)"}[w["satisfied"]]
        lines.append(f"window {w['index']}  [{w['start']:.2f}, {w['deadline']:.2f}] s  "
                     f"t_max_trigger {w['t_max_trigger']:.2f} s  {state}")
        lines.append("    edge        trigger     Tp   connect  within Tp  slack   / floor")
        for e in w["edges"]:
            within = {True: "yes", False: "NO", None: "-"}[e["within_tp"]]
            ratio = e.get("over_floor")
            lines.append(f"    {e['edge'][0]:>4}-{e['edge'][1]:<5} {t(e['triggered_at'])} {t(e['tp'])} "
                         f"{t(e['connected_at'])}  {within:>6}     {'yes' if e['slack_used'] else 'no ':<3}  "
                         + (f"{ratio:6.1f}x" if ratio is not None else "     -"))
    of = metrics.get("reconnection_over_floor")
    if of:
        lines.append(f"reconnection time / physical floor (d - R_c) / (a_i + a_j): median {of['median']:.1f}x, "
                     f"max {of['max']:.1f}x over {of['edges']} reconnections")
    if metrics.get("triggers_beyond_reach"):
        lines.append(f"{metrics['triggers_beyond_reach']} triggers farther apart than the task's reach "
                     f"(Tp_max did not cover them)")
    mp = metrics["min_pair_distance"]
    lines.append(f"safety: min pair distance {mp:.3f} m vs R_s {metrics['safety_radius']:.3f} m -> "
                 f"{'ok' if metrics['safety_ok'] else 'VIOLATED'}" if mp is not None
                 else "safety: single robot" if metrics.get("n_robots", 2) < 2 else "safety: no pair of robots recorded")
    lines += _faults_seen(metrics)
    joint = {True: "ok", False: "NOT MET", None: "not judged"}[metrics["joint_connectivity_ok"]]
    lines.append(f"joint connectivity: {joint}   windows satisfied: "
                 f"{metrics['windows_satisfied']}/{metrics['windows_judged']}")
    dev, dist = metrics["mean_control_deviation"], metrics["mean_distance_to_target"]
    lines.append(f"mean control deviation {dev:.3f} m/s   mean distance to target {dist:.3f} m"
                 if dev is not None and dist is not None else "no control ticks")
    q = metrics["qp"]
    if q["p50_ms"] is not None:
        lines.append(f"QP: {q['solves']} solves, p50 {q['p50_ms']:.2f} ms, p99 {q['p99_ms']:.2f} ms, "
                     f"{q['fallbacks']} fallbacks ({q.get('fallback_robot_ticks', 0)} robot-ticks braked), "
                     f"{q['slack_ticks']} ticks with slack, {q.get('recovery_ticks', 0)} with a recovery")
    pr = metrics.get("prediction")
    if pr:
        lines.append(f"prediction (realtime): horizon p50 {pr['horizon_p50_s'] * 1e3:.0f} ms, max "
                     f"{pr['horizon_max_s'] * 1e3:.0f} ms; margin max {pr['margin_max_m']:.3f} m; "
                     f"{pr['slowed_ticks']} ticks with a robot slowed")
    loop = metrics.get("loop")
    if loop:
        latency = loop.get("latency_p50_ms")
        lines.append(f"realtime loop: {loop['ticks_solved']} of {loop['ticks']} ticks solved, "
                     f"{loop['commands_expired']} of {loop['commands_sent']} commands expired, "
                     f"{loop['watchdog_stops']} watchdog stops"
                     + (f", latency p50 {latency:.0f} ms" if isinstance(latency, (int, float)) else ""))
    from distrecon.analysis.metrics import outcome

    lines.append(outcome(metrics)[1])
    return "\n".join(lines)
