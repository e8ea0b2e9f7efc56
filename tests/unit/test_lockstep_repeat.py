"""A lockstep tick repeated by the world is answered again once, not once per state (issue 33).

At N = 1,000 a lockstep tick's answer took longer than the world's resend_after; the world
repeated the team's states and the coordinator answered each of the N states with its N
commands: N^2 messages a repeat, a run stuck at tick 29 with 10^6 commands refused as of the
wrong tick. Node logic over a MemoryBus (no processes)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from distrecon.nodes.base import Clock
from distrecon.nodes.coordinator import CoordinatorNode
from distrecon.nodes.world import RESEND_MAX, RESEND_SLOWER
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]


def test_a_repeated_lockstep_tick_is_answered_again_once_for_the_whole_team():
    world = load_world(ROOT / "worlds" / "patrol5.toml")
    world = dataclasses.replace(world, runtime=dataclasses.replace(world.runtime, aux="direct"))
    hub = MemoryHub()
    node = CoordinatorNode(world, MemoryBus(hub), Clock("lockstep"))
    sent: list[str] = []
    MemoryBus(hub).subscribe("robot/*/cmd", lambda key, payload: sent.append(key))
    k = 7
    answer = [(keys.cmd(r), schemas.command(r, k, k * 0.05, "unicycle", [0.1, 0.0], k)) for r in world.ids]
    node.core.tick, node.core.answer = k, answer

    def repeat():
        for r in world.robots:
            state = schemas.robot_state(r.id, k, k * 0.05, [*r.start[:2], 0.0], [0, 0, 0])
            node.on_message(keys.state(r.id), schemas.encode(state))

    repeat()  # the world re-publishes the team's states of tick k: one answer again, n commands
    assert len(sent) == world.n and node.counters["ticks_republished"] == 1
    node._answered_again -= Clock().resend_after  # the world's next repeat, resend_after later
    repeat()
    assert len(sent) == 2 * world.n and node.counters["ticks_republished"] == 2


def test_the_worlds_repeat_waits_longer_than_a_slow_tick_and_is_bounded():
    assert RESEND_SLOWER > 1.0  # a repeat never comes before a tick as slow as the last had its answer
    assert Clock().resend_after < RESEND_MAX <= 10.0  # a lost tick is still asked again within seconds
