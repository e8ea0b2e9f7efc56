"""The in-process runner: a whole run in one process, driving the same logic as the processes.

Each tick k (t = k dt), exactly as the processes do it in lockstep through the channel:
the world's states; each agent's messages (agent.AgentCore); the channel closes the uplink
(channel.LockstepChannel: the link model, the mesh); the coordinator's tick
(coordination.CoordinatorCore) on what was delivered; the channel closes the downlink; the world
applies the delivered commands through its gate (gate.CommandGate, with the watchdog) and
advances dt with its engine. Every message goes to the trace, encoded as on the wire, so
`metrics.compute_metrics` serves both, and `run` and `up` give the same trace (a test).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from distrecon import keys, schemas
from distrecon.agent import AgentCore
from distrecon.channel import LockstepChannel
from distrecon.config import World
from distrecon.coordination import CoordinatorCore
from distrecon.gate import CommandGate
from distrecon.metrics import compute_metrics
from distrecon.trace import TRACE_NAME, TraceWriter, meta_message, open_trace
from distrecon.world_node import make_engine

log = logging.getLogger(__name__)


def run(world: World, out_dir: str | Path, *, world_text: str, faults_text: str | None = None,
        progress: bool = False) -> dict:
    """Simulate `world` (with its overrides and faults applied) and write out_dir/trace.mcap
    and out_dir/metrics.json. Returns the metrics."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policy = world.reconnection.policy
    engine = make_engine(world)
    gate = CommandGate(world)
    channel = LockstepChannel(world)
    coordinator = CoordinatorCore(world, policy)
    agents = [AgentCore(world, rid) for rid in world.ids]
    ids = world.ids
    dt = world.control.dt
    ticks = world.ticks
    bar = tqdm(total=ticks, desc=f"{world.name} [{policy}]", unit="tick", disable=not progress,
               leave=False, mininterval=0.5)
    with TraceWriter(out / TRACE_NAME, ids) as tw:
        tw.write("meta", meta_message(world, world_text, policy, faults_text))

        def publish(key: str, msg: dict) -> None:
            tw.write(key, msg)
            channel.offer(key, msg, schemas.encode(msg))

        decoder = schemas.Decoder(ids)

        def deliver(batch, t: float) -> None:
            """What the channel delivered: to the trace, and to its receivers."""
            for key, payload in batch:
                msg = decoder.decode(payload)
                tw.write(key, msg)
                kind, robot = keys.kind(key)
                if kind == "state":
                    coordinator.on_state(msg, t)
                elif kind == "nominal":
                    coordinator.on_nominal(msg, t)
                elif kind == "exchange":
                    coordinator.on_exchange(msg)
                elif kind == "cmd":
                    gate.offer(msg, t)
                elif kind == "mesh":
                    agents[world.index(key.split("/")[2])].on_mesh(msg)  # aux/agent/<to>/mesh/<from>

        for k in range(ticks + 1):
            t = k * dt
            states = [schemas.robot_state(rid, k, t, engine.poses[i], engine.velocities[i]) for i, rid in enumerate(ids)]
            for rid, msg in zip(ids, states):
                publish(keys.state(rid), msg)
            if k == ticks:
                break  # the final state closes the run: no control tick answers it
            for agent, state in zip(agents, states):
                for key, msg in agent.step(state):
                    publish(key, msg)
            deliver(channel.close_up(k, t), t)
            state_age, nominal_age = coordinator.ages_by_stamp(t)
            stale, missing = coordinator.stale_and_missing(state_age, nominal_age)
            for key, msg in coordinator.step(k, t, stale, missing, coordinator.predict(k)):
                publish(key, msg)
            deliver(channel.close_down(k, t), t)
            engine.step(gate.commands(t), dt)
            bar.update(1)
        for node, counters in (("channel", channel.counters()), ("world", dict(gate.counters))):
            tw.write(keys.node_status(node), schemas.node_status(node, node, 1, ticks * dt, counters, final=True))
    bar.close()
    engine.close()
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
