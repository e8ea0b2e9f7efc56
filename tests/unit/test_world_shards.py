"""The world process with coordinator shards (node logic over a MemoryBus, no processes): it
takes the Schedules on coord/schedule into its gate, a lockstep tick whose sharded commands
arrive before their Schedule waits for it and then goes on, and a command from a shard that does
not own its robot at its tick is refused and counted in the world's status."""

from __future__ import annotations

import dataclasses
import queue
import threading
from pathlib import Path

from distrecon.nodes.base import Clock
from distrecon.nodes.world import WorldNode
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
WORLD = load_world(ROOT / "worlds" / "patrol5.toml", overrides={"engine": "kinematic", "runtime.aux": "direct"})
WORLD = dataclasses.replace(WORLD, duration=2 * WORLD.control.dt)  # ticks 0, 1 and the final 2
OWNER = [0, 0, 1, 1, 1]


def test_a_lockstep_world_waits_for_the_schedule_of_its_sharded_commands_and_refuses_a_non_owners():
    hub = MemoryHub()
    node = WorldNode(WORLD, MemoryBus(hub), Clock("lockstep"), require=())
    me = MemoryBus(hub)
    states: queue.Queue = queue.Queue()
    me.subscribe("robot/*/state", lambda key, payload: states.put(schemas.Decoder.for_world(WORLD).decode(payload)))
    world = threading.Thread(target=node.run, daemon=True)
    world.start()
    try:
        def tick_states(k):  # the team's states of tick k (a re-published tick's again: skipped)
            got = {}
            while len(got) < WORLD.n:
                msg = states.get(timeout=10)
                assert msg["header"]["seq"] <= k
                if msg["header"]["seq"] == k:
                    got[msg["header"]["robot"]] = msg
            return got

        def commands(k, shards):
            for rid, shard in zip(WORLD.ids, shards):
                me.publish(keys.cmd(rid), schemas.encode(schemas.command(rid, k, k * WORLD.control.dt, "unicycle",
                                                                         [0.1, 0.0], k, shard=shard)))

        def schedule(k):
            me.publish(keys.schedule(), schemas.encode(schemas.schedule(k, k * WORLD.control.dt, k, None, [], [],
                                                                        OWNER, 2, WORLD.ids)))

        tick_states(0)
        commands(0, OWNER)  # every one before its Schedule: they wait, tick 0 with them
        tick_states(0)  # the world re-published tick 0 (resend_after): it still waits
        assert node.counters["schedule_waits"] == WORLD.n and node.gate.n_waiting == WORLD.n
        schedule(0)
        assert all(m["applied"][0] == 0 for m in tick_states(1).values())  # every command of tick 0 acted
        schedule(1)
        commands(1, [1, *OWNER[1:]])  # r1's from shard 1, which does not own it: refused
        commands(1, [0])  # its owner's
        assert all(m["applied"][0] == 1 for m in tick_states(2).values())
        world.join(10)
        assert not world.is_alive()
        assert (node.counters["rejected.not_owner"], node.counters["schedules"]) == (1, 2)
    finally:
        node.stop.set()
        world.join(10)
