"""The figures people expect, drawn from traces (matplotlib, headless).

Every function takes `Run`s (a label, the trace's Series and its metrics) and writes one PNG.
For case study 1 (few robots, one edge): the spatio-temporal weight, h_c, the distance of the
pair against R_c and the mean speed over time, one line per policy. For case study 2: the
trajectories in the arena per policy, the mean distance to the patrol target and the mean
control deviation over time, and the cumulative triggered and reconnected edges.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from distrecon.analysis.series import Series  # noqa: E402
from distrecon.protocol.trace import Trace, TraceError, open_trace  # noqa: E402

log = logging.getLogger(__name__)

DPI = 120


@dataclass
class Run:
    label: str
    trace: Trace
    series: Series
    metrics: dict

    @classmethod
    def load(cls, path: str | Path, label: str | None = None) -> "Run":
        """A run from its trace alone: the metrics are computed again, with today's code."""
        from distrecon.analysis.metrics import compute_metrics

        trace = open_trace(path)
        series = Series(trace)
        if not len(series.stamps):
            raise TraceError(f"{trace.path}: no robot state recorded (the run ended before its first tick)")
        return cls(label or str(trace.policy), trace, series, compute_metrics(trace))


def _status_series(run: Run, edge: tuple[str, str], field: str) -> tuple[np.ndarray, np.ndarray]:
    t, y = [], []
    for msg in run.series.status:
        for rec in msg["edges"]:
            if tuple(rec["edge"]) == edge:
                value = rec.get(field)
                t.append(msg["header"]["stamp"])
                y.append(np.nan if value is None else value)
    return np.array(t), np.array(y, dtype=float)


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _first_edge(runs: list[Run]) -> tuple[str, str]:
    world = runs[0].trace.world
    a, b = world.union_edges[0]
    return world.ids[a], world.ids[b]


def edge_weight(runs: list[Run], out: Path) -> Path:
    """w_ij(t) of the first union edge (eq. 17); clipped for display where phi blows up."""
    edge = _first_edge(runs)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for run in runs:
        t, w = _status_series(run, edge, "weight")
        ax.plot(t, np.clip(w, -200, 200), label=run.label)
    ax.axhline(0, color="k", lw=0.6)
    ax.set(xlabel="t (s)", ylabel=f"w {edge[0]}-{edge[1]}", title="Spatio-temporal weight")
    ax.legend(fontsize=8)
    return _save(fig, out / "edge_weight.png")


def barrier(runs: list[Run], out: Path) -> Path:
    """h_c(t) of the first union edge's control points."""
    edge = _first_edge(runs)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for run in runs:
        t, h = _status_series(run, edge, "h")
        ax.plot(t, h, label=run.label)
    ax.axhline(0, color="k", lw=0.6)
    ax.set(xlabel="t (s)", ylabel="h_c = R_c^2 - d^2 (m^2)", title=f"Communication barrier {edge[0]}-{edge[1]}")
    ax.legend(fontsize=8)
    return _save(fig, out / "h_c.png")


def pair_distance(runs: list[Run], out: Path) -> Path:
    """Distance between the first union edge's robots (ground truth) against R_c."""
    world = runs[0].trace.world
    i, j = world.union_edges[0]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for run in runs:
        s = run.series
        ax.plot(s.stamps, np.linalg.norm(s.centres[:, i] - s.centres[:, j], axis=1), label=run.label)
    ax.axhline(world.comm_range, color="k", ls="--", lw=0.8, label="R_c")
    ax.set(xlabel="t (s)", ylabel="distance (m)", title=f"Inter-robot distance {world.ids[i]}-{world.ids[j]}")
    ax.legend(fontsize=8)
    return _save(fig, out / "distance.png")


def mean_speed(runs: list[Run], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for run in runs:
        s = run.series
        speed = np.linalg.norm(s.twists[:, :, :2], axis=2).mean(axis=1)
        ax.plot(s.stamps, speed, label=run.label)
    ax.set(xlabel="t (s)", ylabel="mean speed (m/s)", title="Average speed")
    ax.legend(fontsize=8)
    return _save(fig, out / "mean_speed.png")


def _status_time(run: Run, fn) -> tuple[np.ndarray, np.ndarray]:
    t = np.array([m["header"]["stamp"] for m in run.series.status])
    return t, np.array([fn(m) for m in run.series.status], dtype=float)


def control_deviation(runs: list[Run], out: Path) -> Path:
    """(1/N) sum_i ||u_nom_i - u*_i|| over time."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for run in runs:
        t, dev = _status_time(run, lambda m: np.mean(np.linalg.norm(np.array(m["u_nom"]) - np.array(m["u"]), axis=1)))
        ax.plot(t, dev, label=run.label, lw=0.9)
    ax.set(xlabel="t (s)", ylabel="mean ||u_nom - u*|| (m/s)", title="Control deviation")
    ax.legend(fontsize=8)
    return _save(fig, out / "control_deviation.png")


def distance_to_target(runs: list[Run], out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for run in runs:
        s = run.series
        d = np.nanmean(np.linalg.norm(s.centres - s.targets, axis=2), axis=1)
        ax.plot(s.stamps, d, label=run.label)
    ax.set(xlabel="t (s)", ylabel="mean distance to target (m)", title="Distance to patrol target")
    ax.legend(fontsize=8)
    return _save(fig, out / "distance_to_target.png")


def edge_progress(runs: list[Run], out: Path) -> Path:
    """Cumulative triggered (dashed) and reconnected (solid) required edges."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for k, run in enumerate(runs):
        color = f"C{k}"
        trig, conn = [], []
        for msg in run.series.status:
            for ev in msg["events"]:
                if ev.get("kind") == "trigger":
                    trig.append(ev["t"])
                elif ev.get("kind") == "connected":
                    conn.append(ev["t"])
        end = run.series.stamps[-1] if len(run.series.stamps) else 0.0
        for times, style, what in ((trig, "--", "triggered"), (conn, "-", "reconnected")):
            times = sorted(times)
            ax.step([0.0, *times, end], [0, *range(1, len(times) + 1), len(times)], where="post", ls=style,
                    color=color, label=f"{run.label} {what}")
    ax.set(xlabel="t (s)", ylabel="edges (cumulative)", title="Triggered and reconnected edges")
    ax.legend(fontsize=7)
    return _save(fig, out / "edge_progress.png")


def trajectories(runs: list[Run], out: Path) -> Path:
    """The arena with every robot's path, one panel per policy."""
    world = runs[0].trace.world
    cols = min(3, len(runs))
    rows = (len(runs) + cols - 1) // cols
    (x0, x1), (y0, y1) = world.arena.x, world.arena.y
    aspect = (y1 - y0) / (x1 - x0)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * cols * aspect / cols * rows + 0.6 * rows),
                             squeeze=False)
    for ax, run in zip(axes.flat, runs):
        s = run.series
        for o in world.arena.obstacles:
            ax.add_patch(plt.Circle(o.center, o.radius, color="tab:orange", alpha=0.6))
        for i, rid in enumerate(world.ids):
            ax.plot(s.centres[:, i, 0], s.centres[:, i, 1], lw=0.9, color=f"C{i}", label=rid)
            ax.plot(*s.centres[0, i], "o", color=f"C{i}", ms=4)
            ax.plot(*s.centres[-1, i], "s", color=f"C{i}", ms=5)
            for p in world.robots[i].waypoints:
                ax.plot(*p, "x", color=f"C{i}", ms=4, alpha=0.5)
        ax.set(xlim=(x0, x1), ylim=(y0, y1), aspect="equal", title=run.label)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(runs):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6, loc="upper right")
    return _save(fig, out / "trajectories.png")


def sweep_plot(rows: list[dict], out: Path) -> list[Path]:
    """Mean control deviation against team size and against window length, with the spread
    (min to max) across configurations; with varied world keys (`sweep --vary`), one curve per
    combination of their values, and one more figure per key: deviation against its value."""
    paths = []

    def varied(r) -> str:
        return ", ".join(f"{k} = {v:g}" for k, v in sorted(r.get("vary", {}).items()))

    def curves(ax, rows, x_key, group_of, label_of):
        for k, group in enumerate(sorted({group_of(r) for r in rows}, key=str)):
            xs = sorted({r[x_key] for r in rows if group_of(r) == group})
            mean, lo, hi = [], [], []
            for x in xs:
                vals = [r["mean_control_deviation"] for r in rows if r[x_key] == x and group_of(r) == group
                        and r["mean_control_deviation"] is not None]
                mean.append(np.mean(vals) if vals else np.nan)
                lo.append(np.min(vals) if vals else np.nan)
                hi.append(np.max(vals) if vals else np.nan)
            ax.plot(xs, mean, "o-", color=f"C{k % 10}", label=label_of(group))
            ax.fill_between(xs, lo, hi, color=f"C{k % 10}", alpha=0.2)

    for x_key, other, name, xlabel in (("n_robots", "window", "deviation_vs_robots.png", "robots"),
                                       ("window", "n_robots", "deviation_vs_window.png", "window length T (s)")):
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        curves(ax, rows, x_key, lambda r, o=other: (r[o], varied(r)),
               lambda g, o=other: f"{o} = {g[0]}" + (f", {g[1]}" if g[1] else ""))
        ax.set(xlabel=xlabel, ylabel="mean control deviation (m/s)")
        ax.legend(fontsize=7)
        paths.append(_save(fig, out / name))
    for key in sorted({k for r in rows for k in r.get("vary", {})}):
        flat = [{**r, key: r["vary"][key]} for r in rows if key in r.get("vary", {})]
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        curves(ax, flat, key, lambda r: r["n_robots"], lambda g: f"robots = {g}")
        ax.set(xlabel=key, ylabel="mean control deviation (m/s)")
        ax.legend(fontsize=7)
        paths.append(_save(fig, out / f"deviation_vs_{key.replace('*', 'all').replace('.', '_')}.png"))
    return paths


CASE1 = [edge_weight, barrier, pair_distance, mean_speed]
CASE2 = [trajectories, distance_to_target, control_deviation, edge_progress]


PER_EDGE = {edge_weight, barrier, pair_distance}  # figures of the union graph's edges


def all_figures(runs: list[Run], out: Path) -> list[Path]:
    """Every figure for these runs (of one world) into out/; a world with no union graph (a
    safety filter around a task, nothing to reconnect) has no per-edge figures."""
    out.mkdir(parents=True, exist_ok=True)
    has_edges = bool(runs and runs[0].trace.world.union_edges)
    return [fn(runs, out) for fn in CASE1 + CASE2 if has_edges or fn not in PER_EDGE]
