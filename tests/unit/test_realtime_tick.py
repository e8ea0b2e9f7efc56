"""The realtime coordinator's readiness rule (nodes.coordinator._realtime_tick) over a
MemoryBus: a tick whose states are all in is planned at once from each robot's newest nominal
(runtime.nominal_grace = 0, the default), or waits up to nominal_grace for the same tick's."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest

from distrecon.nodes.base import Clock
from distrecon.nodes.coordinator import CoordinatorNode
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]


def _node(grace: float) -> CoordinatorNode:
    world = load_world(ROOT / "worlds" / "patrol5.toml")
    world = dataclasses.replace(world, runtime=dataclasses.replace(world.runtime, aux="direct", nominal_grace=grace))
    node = CoordinatorNode(world, MemoryBus(MemoryHub()), Clock("realtime"))
    node.epoch = node.core.instance = time.time() - 10.0  # the run is 10 s old
    return node


def _tick(node: CoordinatorNode, k: int, nominals: bool) -> None:
    """Every robot's state of world tick k, stamped now on the run's clock (and its nominal)."""
    t = time.time() - node.epoch
    for r in node.world.robots:
        pose = [*r.start, 0.0] if len(r.start) == 2 else list(r.start)
        node.on_message(keys.state(r.id), schemas.encode(schemas.robot_state(r.id, k, t, pose, [0, 0, 0])))
        if nominals:
            node.on_message(keys.nominal(r.id), schemas.encode(schemas.nominal(r.id, k, t, [0.1, 0.0], pose[:2])))


def test_a_tick_is_planned_as_soon_as_its_states_are_in_from_the_newest_nominals():
    node = _node(grace=0.0)
    _tick(node, 1, nominals=True)
    assert node._realtime_tick(None) is None and node.core.tick == 1
    _tick(node, 2, nominals=False)  # the agents' answers to tick 2 are still on their way
    assert node._realtime_tick(None) is None and node.core.tick == 2
    assert node.core.nominal_seq.tolist() == [1] * 5  # planned from tick 1's: a tick old, not missing
    status = node.core.answer[-1][1]
    assert status["missing_nominal"] == [] and status["u_nom"][0] == pytest.approx([0.1, 0.0])


def test_with_a_grace_a_tick_waits_for_its_own_nominals_and_no_longer(monkeypatch):
    # only the grace decides here: not the gather window after a tick's first state, nor a
    # tick overdue after the last (either would end the wait on a machine that stalls)
    monkeypatch.setattr("distrecon.nodes.coordinator.GATHER", 1e9)
    node = _node(grace=0.5)
    _tick(node, 1, nominals=False)
    complete_at = node._realtime_tick(None)
    assert complete_at is not None and node.core.tick == -1  # states in, nominals not: waiting
    _tick(node, 1, nominals=True)
    assert node._realtime_tick(complete_at) is None and node.core.tick == 1
    node._last_compute = float("inf")
    _tick(node, 2, nominals=False)
    complete_at = node._realtime_tick(None)
    assert node.core.tick == 1
    assert node._realtime_tick(complete_at - 0.6) is None and node.core.tick == 2  # the grace is over
