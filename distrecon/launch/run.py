"""The in-process runner: a whole run in one process, driving the same logic as the processes.

Each tick k (t = k dt), exactly as the processes do it in lockstep through the channel:
the world's states; each agent's messages (agent.AgentCore); the channel closes the uplink
(channel.LockstepChannel: the link model, the mesh); the coordinator's tick
(cores.coordinator.CoordinatorCore) on what was delivered; the channel closes the downlink;
the world applies the delivered commands through its gate (cores.world.CommandGate, with the
watchdog) and advances dt with its engine. Every message goes to the trace, encoded as on the wire, so
`metrics.compute_metrics` serves both, and `run` and `up` give the same trace (a test).

With `shards` = M > 1 (runtime.aux = "direct" only), the coordinator's tick is M shards' as the
shard processes do it: the scheduling shard decides (Schedule), every other shard takes the
decisions as they arrive on the wire, each solves its robots, and the scheduling shard merges
their statuses (cores.sharding).
"""

from __future__ import annotations

import logging
from pathlib import Path

from tqdm import tqdm

from distrecon.analysis.metrics import compute_metrics, write_metrics
from distrecon.cores.agent import AgentCore
from distrecon.cores.channel import LockstepChannel
from distrecon.cores.coordinator import CoordinatorCore
from distrecon.cores.sharding import SCHEDULING, ShardRole, check_shards, merge_statuses
from distrecon.cores.world import CommandGate
from distrecon.engines import make_engine
from distrecon.errors import UsageError
from distrecon.protocol import keys, schemas
from distrecon.analysis.scene import SceneDeriver
from distrecon.protocol.trace import TRACE_NAME, Trace, TraceWriter, meta_message, open_trace
from distrecon.world.model import World

log = logging.getLogger(__name__)


KEEP_BYTES = 512 * 1024 * 1024  # a trace up to this size is read back from memory, a larger one from its file


def run(world: World, out_dir: str | Path, *, world_text: str, faults_text: str | None = None,
        overrides: dict | None = None, progress: bool = False, shards: int = 1) -> dict:
    """Simulate `world` and write out_dir/trace.mcap and out_dir/metrics.json; `world_text`,
    `faults_text` and `overrides` are what `world` was loaded from (recorded in the trace so
    that it rebuilds `world`); shards: the coordinator's (M). Returns the metrics."""
    return run_trace(world, out_dir, world_text=world_text, faults_text=faults_text, overrides=overrides,
                     progress=progress, shards=shards)[0]


def check_sharded(world: World, shards: int) -> int:
    """shards, if `world` can run with that many coordinator shards; UsageError (one line) else."""
    try:
        check_shards(shards, world.n)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if shards > 1 and world.runtime.aux != "direct":
        raise UsageError(f"--shards {shards} needs runtime.aux = \"direct\" (the channel process models one "
                         "coordinator's link; try --set runtime.aux=direct)")
    return shards


def run_trace(world: World, out_dir: str | Path, *, world_text: str, faults_text: str | None = None,
              overrides: dict | None = None, progress: bool = False, shards: int = 1) -> tuple[dict, Trace]:
    """`run`, also returning the trace it wrote, opened (held in memory when it fits: plots
    and snapshots of the run read it without parsing the file again)."""
    check_sharded(world, shards)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policy = world.reconnection.policy
    engine = make_engine(world)
    gate = CommandGate(world, lockstep=True)  # the lockstep world's
    channel = LockstepChannel(world)
    cores = [CoordinatorCore(world, policy, ShardRole(i, shards) if shards > 1 else None) for i in range(shards)]
    agents = [AgentCore(world, rid) for rid in world.ids]
    ids = world.ids
    dt = world.control.dt
    ticks = world.ticks
    bar = tqdm(total=ticks, desc=f"{world.name} [{policy}]", unit="tick", disable=not progress,
               leave=False, mininterval=0.5)
    meta = meta_message(world, world_text, faults_text, overrides, clock="lockstep")
    with TraceWriter(out / TRACE_NAME, ids, flush_period=None, limits=schemas.Limits.for_world(world),
                     derive=SceneDeriver(world), keep_bytes=KEEP_BYTES) as tw:
        tw.write("meta", meta)

        def publish(key: str, msg: dict) -> None:
            tw.write(key, msg)
            if key == keys.schedule():  # straight to the world, as a world process subscribes to it
                gate.on_schedule(msg, t)  # t: the tick being computed (run_trace's loop)
            channel.offer(key, msg, schemas.encode(msg))

        decoder = schemas.Decoder.for_world(world)

        def deliver(batch, t: float) -> None:
            """What the channel delivered: to the trace, and to its receivers."""
            for key, payload in batch:
                msg = decoder.decode(payload)
                tw.write(key, msg)
                kind, robot = keys.kind(key)
                if kind == "state":
                    for core in cores:
                        core.on_state(msg, t)
                elif kind == "nominal":
                    for core in cores:
                        core.on_nominal(msg, t)
                elif kind == "exchange":
                    for core in cores:
                        core.on_exchange(msg)
                elif kind == "cmd":
                    gate.offer(msg, t)
                elif kind == "plan":
                    agents[world.index(robot)].on_plan(msg)
                elif kind == "mesh":
                    agents[world.index(key.split("/")[2])].on_mesh(msg)  # aux/agent/<to>/mesh/<from>

        for k in range(ticks + 1):
            t = k * dt
            states = [schemas.robot_state(rid, k, t, engine.poses[i], engine.velocities[i], gate.applied(i), gate.heard(i),
                                          bool(gate.on_local[i])) for i, rid in enumerate(ids)]
            for rid, msg in zip(ids, states):
                publish(keys.state(rid), msg)
            if k == ticks:
                break  # the final state closes the run: no control tick answers it
            for agent, state in zip(agents, states):
                for key, msg in agent.step(state):
                    publish(key, msg)
                    if keys.kind(key)[0] == "local":  # the robot's own link: straight to its world
                        gate.offer_local(msg, t)
            deliver(channel.close_up(k, t), t)
            if shards == 1:
                coordinator = cores[0]
                state_age, nominal_age = coordinator.ages_by_stamp(t)
                stale, missing = coordinator.stale_and_missing(state_age, nominal_age)
                for key, msg in coordinator.step(k, t, stale, missing, coordinator.predict(k)):
                    publish(key, msg)
            else:
                sharded_tick(cores, k, t, publish, decoder)
            deliver(channel.close_down(k, t), t)
            engine.step(gate.commands(t), dt)
            bar.update(1)
        world_counters = dict(gate.counters, states_published=(ticks + 1) * len(ids))  # as the world process counts
        for node, counters in (("channel", channel.counters()), ("world", world_counters)):
            tw.write(keys.node_status(node), schemas.node_status(node, node, 1, ticks * dt, counters, final=True))
    bar.close()
    engine.close()
    trace = open_trace(out / TRACE_NAME)  # the world and meta as a reader rebuilds them from the file
    trace.memory = tw.kept
    metrics = compute_metrics(trace)
    write_metrics(out, metrics)
    return metrics, trace


def sharded_tick(cores: list[CoordinatorCore], k: int, t: float, publish, decoder) -> None:
    """Tick k (t s) of M coordinator shards in lockstep, as their processes do it: the
    scheduling shard decides and publishes the Schedule, each other shard takes it as it
    arrives (decoded from its wire bytes), every shard solves and publishes its commands and
    status, and the scheduling shard merges the statuses into coord/status."""
    statuses: dict[int, dict] = {}
    for core in cores:
        state_age, nominal_age = core.ages_by_stamp(t)
        stale, missing = core.stale_and_missing(state_age, nominal_age)
        if core.shard.index == SCHEDULING:
            key, schedule = core.decide(k, t, stale, missing)
            publish(key, schedule)
            wire = decoder.decode(schemas.encode(schedule))
        else:
            core.follow(wire)
        for key, msg in core.step(k, t, stale, missing):
            publish(key, msg)
            if keys.kind(key)[0] == "shard_status":
                statuses[core.shard.index] = msg if core.shard.index == SCHEDULING else \
                    decoder.decode(schemas.encode(msg))
    publish(keys.status(), merge_statuses(statuses, len(cores), cores[0].world.ids, k, t))
