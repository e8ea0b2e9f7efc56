"""The command gate answers a world's questions itself (cores/world.py): the command in force,
whether the watchdog or the local layer holds a robot, when that next changes with no message
arriving (a bridge's watchdog fires then), which robots the watchdog just changed, and the state
to publish. Known answers on patrol5 (cmd_timeout 0.5 s)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from distrecon.cores.world import CommandGate
from distrecon.protocol import schemas
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
UNI = load_world(ROOT / "worlds" / "patrol5.toml", overrides={"engine": "kinematic"})
SI = load_world(ROOT / "worlds" / "patrol5.toml", overrides={
    "engine": "kinematic", "local.enabled": True, "robots.*.dynamics": "single_integrator"})


def test_a_robot_never_commanded_is_held_at_zero_with_no_deadline():
    gate = CommandGate(UNI)
    assert gate.held(0) and gate.command(0) == (0.0, 0.0) and gate.next_deadline(0) == math.inf
    assert gate.watchdog(100.0) == [] and gate.counters["watchdog_stops"] == 0


def test_the_next_deadline_is_the_watchdogs_or_the_commands_validity_whichever_comes_first():
    gate = CommandGate(UNI)
    assert UNI.runtime.cmd_timeout == 0.5
    gate.offer(schemas.command("r1", 200, 10.0, "unicycle", [0.2, 0.1], 200), now=10.0)
    gate.offer(schemas.command("r2", 200, 10.0, "unicycle", [0.2, 0.1], 200, valid_until=10.2), now=10.0)
    assert not gate.held(0) and gate.command(0) == (0.2, 0.1)
    assert gate.next_deadline(0) == 10.5 and gate.next_deadline(1) == 10.2
    assert gate.watchdog(10.2) == []  # at the deadline itself the command still acts
    assert gate.watchdog(10.2 + 1e-6) == [1] and gate.command(1) == (0.0, 0.0) and gate.held(1)
    assert gate.next_deadline(1) == math.inf and gate.counters["watchdog_expired"] == 1
    assert gate.watchdog(10.5 + 1e-6) == [0] and gate.watchdog(11.0) == []  # each stop is a change once
    assert gate.counters["watchdog_stops"] == 2


def test_a_local_command_taking_over_and_lapsing_are_changes_each_with_its_deadline():
    gate = CommandGate(SI)
    gate.offer(schemas.command("r1", 0, 0.0, "single_integrator", [0.5, 0.0], 0), now=0.0)
    gate.offer_local(schemas.local_command("r1", 9, 0.45, "single_integrator", [0.0, 0.3], 0.7, "solved", False), 0.45)
    assert gate.watchdog(0.45) == [] and gate.command(0) == (0.5, 0.0) and gate.next_deadline(0) == 0.5
    assert gate.watchdog(0.6) == [0] and gate.held(0) and gate.command(0) == (0.0, 0.3)  # the local one took over
    assert gate.next_deadline(0) == 0.7 and gate.watchdog(0.65) == []
    assert gate.watchdog(0.71) == [0] and gate.command(0) == (0.0, 0.0) and gate.next_deadline(0) == math.inf
    assert (gate.counters["local_takeovers"], gate.counters["watchdog_stops"]) == (1, 1)


def test_the_state_to_publish_carries_what_the_gate_knows():
    gate = CommandGate(SI)
    pose, twist = [1.0, 2.0, 0.5], [0.1, 0.0, 0.0]
    assert gate.robot_state(2, 0, 0.0, pose, twist) == schemas.robot_state("r3", 0, 0.0, pose, twist, (-1, -1.0),
                                                                            (-1, -1.0), False)
    gate.offer(schemas.command("r3", 20, 1.0, "single_integrator", [0.1, 0.0], 20), now=1.02)
    gate.offer(schemas.command("r3", 19, 0.95, "single_integrator", [0.1, 0.0], 19), now=1.03)  # reordered: heard not
    assert gate.robot_state(2, 21, 1.05, pose, twist) == schemas.robot_state("r3", 21, 1.05, pose, twist, (20, 1.02),
                                                                             (20, 1.02), False)
    gate.offer_local(schemas.local_command("r3", 30, 1.5, "single_integrator", [0.0, 0.2], 1.8, "solved", False), 1.5)
    gate.watchdog(1.6)
    state = gate.robot_state(2, 32, 1.6, pose, twist)
    assert state["applied"] == [-1, 1.02] and state["heard"] == [20, 1.02] and state["local"] is True


@pytest.mark.parametrize("valid_until", [None, 10.1])
def test_the_watchdog_fires_just_past_the_next_deadline(valid_until):
    """What a bridge relies on: waking at next_deadline (plus a millisecond) is never too early."""
    gate = CommandGate(UNI)
    gate.offer(schemas.command("r4", 3, 10.0, "unicycle", [0.3, 0.0], 3, valid_until=valid_until), now=10.0)
    due = gate.next_deadline(3)
    assert gate.watchdog(due - 1e-3) == [] and gate.watchdog(due + 1e-3) == [3]
