"""The in-process runner: a world file simulated in one process, with its engine (kinematic
robots, or PyBullet).

Each tick k (t = k dt): the world's poses are recorded, each robot's patrol gives u_nom, the
controller gives the commands, and the kinematic world integrates them over dt. The trace holds
the same messages the distributed system exchanges, so `metrics.compute_metrics` serves both.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from distrecon import keys, schemas
from distrecon.config import World
from distrecon.controller import Controller
from distrecon.metrics import compute_metrics
from distrecon.patrol import team_routes, team_step
from distrecon.trace import TRACE_NAME, TraceWriter, meta_message, open_trace
from distrecon.unicycle import control_points
from distrecon.world_node import make_engine

log = logging.getLogger(__name__)


def run(world: World, out_dir: str | Path, *, world_text: str, progress: bool = False) -> dict:
    """Simulate `world` (with its overrides applied) and write out_dir/trace.msgpack and
    out_dir/metrics.json. Returns the metrics."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policy = world.reconnection.policy
    ctrl = Controller(world, policy)
    sim = make_engine(world)
    routes = team_routes(world.robots, world.patrol)
    ids = world.ids
    dt = world.control.dt
    ticks = int(round(world.duration * world.control.rate))
    modes = [r.dynamics for r in world.robots]
    bar = tqdm(total=ticks, desc=f"{world.name} [{policy}]", unit="tick", disable=not progress,
               leave=False, mininterval=0.5)
    with TraceWriter(out / TRACE_NAME) as tw:
        tw.write("meta", meta_message(world, world_text, policy))
        for k in range(ticks + 1):
            t = k * dt
            for i, rid in enumerate(ids):
                tw.write(keys.state(rid), schemas.robot_state(rid, k, t, sim.poses[i], sim.velocities[i]))
            if k == ticks:
                break  # the final state closes the run: no control tick answers it
            p = control_points(sim.poses, ctrl.l_robot)
            u_nom, targets = team_step(routes, p)
            for i, rid in enumerate(ids):
                tw.write(keys.nominal(rid), schemas.nominal(rid, k, t, u_nom[i], targets[i]))
            step = ctrl.step(t, sim.poses, u_nom)
            tw.write(keys.status(), schemas.coord_status(k, t, k, str(policy), ctrl.scheduler.window,
                                                         u_nom, step, ids))
            for i, rid in enumerate(ids):
                tw.write(keys.cmd(rid), schemas.command(rid, k, t, modes[i], step.commands[i], k))
            sim.step(step.commands, dt)
            bar.update(1)
    bar.close()
    sim.close()
    metrics = compute_metrics(open_trace(out / TRACE_NAME))
    write_metrics(out, metrics)
    return metrics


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
        lines.append("    edge        trigger     Tp   connect  within Tp  slack")
        for e in w["edges"]:
            within = {True: "yes", False: "NO", None: "-"}[e["within_tp"]]
            lines.append(f"    {e['edge'][0]:>4}-{e['edge'][1]:<5} {t(e['triggered_at'])} {t(e['tp'])} "
                         f"{t(e['connected_at'])}  {within:>6}     {'yes' if e['slack_used'] else 'no'}")
    mp = metrics["min_pair_distance"]
    lines.append(f"safety: min pair distance {mp:.3f} m vs R_s {metrics['safety_radius']:.3f} m -> "
                 f"{'ok' if metrics['safety_ok'] else 'VIOLATED'}" if mp is not None else "safety: single robot")
    lines.append(f"joint connectivity: {metrics['joint_connectivity_ok']}   windows satisfied: "
                 f"{metrics['windows_satisfied']}/{metrics['windows_judged']}")
    dev, dist = metrics["mean_control_deviation"], metrics["mean_distance_to_target"]
    lines.append(f"mean control deviation {dev:.3f} m/s   mean distance to target {dist:.3f} m"
                 if dev is not None and dist is not None else "no control ticks")
    q = metrics["qp"]
    if q["p50_ms"] is not None:
        lines.append(f"QP: {q['solves']} solves, p50 {q['p50_ms']:.2f} ms, p99 {q['p99_ms']:.2f} ms, "
                     f"{q['fallbacks']} fallbacks, {q['slack_ticks']} ticks with slack")
    return "\n".join(lines)
