"""The command gate answers a world's questions itself (cores/world.py): the command in force,
whether the watchdog or the local layer holds a robot, when that next changes with no message
arriving (a bridge's watchdog fires then), which robots the watchdog just changed, and the state
to publish; with coordinator shards, which shard may command a robot at a tick (the Schedules).
Known answers on patrol5 (cmd_timeout 0.5 s), and properties over what a decoder accepts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from distrecon.cores.world import SCHEDULES_KEPT, WAITING_PER_ROBOT, CommandGate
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


# --- shards: a command from a shard that does not own its robot at its tick is refused ----------
DECODER = schemas.Decoder.for_world(UNI)


def schedule(tick, owner, m=2):
    """The scheduling shard's Schedule of `tick` (owner: each robot's shard), as a world decodes it."""
    return DECODER.check(schemas.schedule(tick, tick * 0.05, tick, None, [], [], list(owner), m, UNI.ids),
                         schemas.SCHEDULE)


def cmd(robot, tick, shard=None, v=(0.2, 0.0), valid_until=None):
    return DECODER.check(schemas.command(robot, tick, tick * 0.05, "unicycle", list(v), tick, valid_until=valid_until,
                                         shard=shard), schemas.COMMAND)


def test_a_command_acts_only_from_the_shard_owning_its_robot_at_its_tick():
    gate = CommandGate(UNI)
    assert gate.on_schedule(schedule(10, [0, 1, 0, 1, 0]), 0.5) == [] and gate.counters["schedules"] == 1
    assert gate.offer(cmd("r2", 10, shard=0), 0.5) is None and gate.counters["rejected.not_owner"] == 1
    assert gate.held(1) and gate.command(1) == (0.0, 0.0)  # nothing acts
    assert gate.offer(cmd("r2", 10, shard=1), 0.5) == 1 and gate.command(1) == (0.2, 0.0)
    assert gate.offer(cmd("r1", 10, shard=0), 0.5) == 0 and gate.counters["rejected.not_owner"] == 1


def test_a_schedule_of_another_run_instance_is_refused_as_its_commands_are():
    gate = CommandGate(UNI)
    gate.instance = 1_800_000_000.0  # realtime: the world's run epoch
    other = DECODER.check(schemas.schedule(3, 0.15, 3, None, [], [], [1, 1, 1, 1, 1], 2, UNI.ids,
                                           instance=1_700_000_000.0), schemas.SCHEDULE)
    assert gate.on_schedule(other, 0.15) == [] and gate.counters["rejected.schedule_instance"] == 1
    assert gate.on_schedule(schedule(3, [1, 1, 1, 1, 1]), 0.15) == []  # one that says no instance: not ours either
    assert gate.counters["rejected.schedule_instance"] == 2 and not gate.owners
    ours = DECODER.check(schemas.schedule(3, 0.15, 3, None, [], [], [1, 1, 1, 1, 1], 2, UNI.ids,
                                          instance=gate.instance), schemas.SCHEDULE)
    gate.on_schedule(ours, 0.15)
    assert gate.counters["schedules"] == 1


def test_a_hand_over_moves_the_right_to_command_at_the_schedules_tick():
    gate = CommandGate(UNI)
    gate.on_schedule(schedule(10, [0, 0, 0, 1, 1]), 0.5)
    gate.on_schedule(schedule(11, [1, 0, 0, 1, 1]), 0.5)  # r1: shard 0 -> 1 at tick 11
    assert gate.offer(cmd("r1", 10, shard=0), 0.5) == 0  # its owner at tick 10, though 11 is known
    assert gate.offer(cmd("r1", 11, shard=0), 0.55) is None and gate.counters["rejected.not_owner"] == 1
    assert gate.offer(cmd("r1", 11, shard=1, v=(0.1, 0.0)), 0.55) == 0 and gate.command(0) == (0.1, 0.0)
    gate.on_schedule(schedule(14, [0, 0, 0, 1, 1]), 0.7)  # no Schedule of 12, 13 came: 11's holds there
    assert gate.offer(cmd("r1", 13, shard=1), 0.65) == 0 and gate.offer(cmd("r1", 14, shard=1), 0.7) is None
    assert gate.counters["rejected.not_owner"] == 2


def test_realtime_judges_a_command_newer_than_every_schedule_by_the_newest_and_refuses_one_before_any():
    gate = CommandGate(UNI)
    assert gate.offer(cmd("r4", 3, shard=0), 0.15) is None and gate.counters["rejected.unscheduled"] == 1
    gate.on_schedule(schedule(5, [0, 0, 0, 1, 1]), 0.25)
    assert gate.offer(cmd("r4", 8, shard=1), 0.4) == 3  # the scheduling shard gone: the last Schedule stands
    assert gate.offer(cmd("r4", 9, shard=0), 0.45) is None and gate.counters["rejected.not_owner"] == 1
    assert gate.offer(cmd("r5", 4, shard=1), 0.45) is None  # older than every Schedule: nobody can say
    assert gate.counters["rejected.unscheduled"] == 2 and not gate.waiting


def test_lockstep_keeps_a_sharded_command_waiting_for_its_schedule_and_then_judges_it_as_if_it_came_first():
    gate = CommandGate(UNI, lockstep=True)
    t = 0.5
    assert gate.offer(cmd("r2", 10, shard=1), t) is None and gate.offer(cmd("r3", 10, shard=1), t) is None
    assert gate.counters["schedule_waits"] == 2 and gate.held(1) and gate.heard(1) == (10, t)  # it arrived
    assert gate.on_schedule(schedule(9, [0, 1, 0, 1, 0]), t) == []  # not theirs: they wait on
    assert gate.on_schedule(schedule(10, [0, 1, 0, 1, 0]), t) == [1]  # r2's acts; r3's is not shard 1's
    assert gate.command(1) == (0.2, 0.0) and gate.held(2) and gate.counters["rejected.not_owner"] == 1
    assert not gate.waiting and gate.offer(cmd("r4", 10, shard=1), t) == 3  # known: judged at once
    assert gate.offer(cmd("r1", 11), t) == 0 and gate.counters["schedule_waits"] == 2  # no shard: as ever


def test_a_waiting_command_gives_way_to_a_newer_one_of_its_robot_and_shard_and_waiting_is_bounded():
    gate = CommandGate(UNI, lockstep=True)
    gate.offer(cmd("r1", 4, shard=0), 0.2)
    gate.offer(cmd("r1", 5, shard=0, v=(0.1, 0.0)), 0.25)  # takes 4's place
    gate.offer(cmd("r1", 3, shard=0), 0.25)  # older than the one waiting: refused
    gate.offer(cmd("r1", 5, shard=1), 0.25)  # another shard's waits beside it (one of them is not the owner)
    assert gate.counters["rejected.superseded"] == 2 and gate.n_waiting == 2
    assert gate.on_schedule(schedule(5, [0, 0, 0, 0, 0]), 0.25) == [0] and gate.command(0) == (0.1, 0.0)
    assert gate.last_tick[0] == 5 and gate.counters["rejected.not_owner"] == 1
    for shard in range(100):
        gate.offer(cmd("r2", 6, shard=shard), 0.3)
    assert gate.n_waiting == WAITING_PER_ROBOT * UNI.n and gate.counters["rejected.waiting_full"] == 100 - gate.n_waiting


def test_schedules_that_cannot_be_are_refused_and_counted_and_the_table_is_bounded():
    gate = CommandGate(UNI)
    raw = schemas.schedule(1, 0.05, 1, None, [], [], [0, 1, 0, 1], 2, UNI.ids)  # four owners for five robots
    assert gate.on_schedule(raw, 0.05) == [] and gate.counters["rejected.schedule_robots"] == 1
    gate.on_schedule(schedule(1, [0, 2, 0, 1, 0]), 0.05)
    assert gate.counters["rejected.schedule_owner"] == 1 and gate.owner_at(1) is None
    gate.on_schedule(schedule(1, [0, 1, 0, 1, 0]), 0.05)
    gate.on_schedule(schedule(2, [0, 1, 0, 1, 2], m=3), 0.1)  # another m than the run's
    gate.on_schedule(schedule(1, [1, 1, 0, 1, 0]), 0.1)  # tick 1 again, otherwise: the first stays
    gate.on_schedule(schedule(1, [0, 1, 0, 1, 0]), 0.1)
    assert (gate.counters["rejected.schedule_m"], gate.counters["rejected.schedule_conflict"],
            gate.counters["schedules_repeated"]) == (1, 1, 1)
    assert gate.owner_at(1).tolist() == [0, 1, 0, 1, 0] and gate.owner_at(0) is None and gate.shards == 2
    for k in range(2, 200):
        gate.on_schedule(schedule(k, [k % 2] * 5), k * 0.05)
    assert len(gate.owners) == len(gate.owner_ticks) == SCHEDULES_KEPT and gate.owner_ticks[0] == 200 - SCHEDULES_KEPT
    gate.on_schedule(schedule(100, [0] * 5), 10.0)
    assert gate.counters["rejected.schedule_old"] == 1
    assert gate.offer(cmd("r1", 120, shard=0), 6.0) is None and gate.counters["rejected.unscheduled"] == 1
    assert gate.offer(cmd("r1", 180, shard=0), 9.0) == 0 and gate.offer(cmd("r1", 181, shard=0), 9.05) is None


# --- properties (Hypothesis): every message a decoder accepts -------------------------------
LIMITS = schemas.Limits.for_world(UNI)
small_tick = st.integers(0, 12)
tick_any = st.one_of(small_tick, st.integers(0, LIMITS.max_seq))
shard_any = st.one_of(st.integers(0, 2), st.integers(0, LIMITS.max_list))
schedules = st.builds(
    lambda tick, m, owner: ("schedule", schemas.schedule(tick, 0.0, tick, None, [], [], owner, m, UNI.ids)),
    tick_any, st.one_of(st.integers(1, 3), st.integers(1, LIMITS.max_list)),
    st.lists(shard_any, min_size=UNI.n, max_size=UNI.n))
commands = st.builds(
    lambda robot, tick, shard, v, valid: ("cmd", schemas.command(robot, tick, 0.0, "unicycle", v, tick,
                                                                 valid_until=valid, shard=shard)),
    st.sampled_from(UNI.ids), tick_any, st.one_of(st.none(), shard_any),
    st.lists(st.floats(-LIMITS.max_speed, LIMITS.max_speed), min_size=2, max_size=2),
    st.one_of(st.none(), st.floats(0.0, 2.0)))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(schedules, commands), max_size=60), st.booleans())
def test_any_schedules_and_commands_a_decoder_accepts_are_judged_bounded_and_accounted_for(events, lockstep):
    """Whatever arrives: no crash; the tables stay bounded; every command offered ends accepted,
    refused (counted once) or waiting; an accepted sharded command's shard owns its robot at its
    tick (or, realtime and newer than every Schedule, in the newest)."""
    gate, offered, accepted = CommandGate(UNI, lockstep=lockstep), 0, 0
    now = 0.0
    for kind, msg in events:
        msg = DECODER.check(msg, schemas.SCHEDULE if kind == "schedule" else schemas.COMMAND)
        now += 0.05
        if kind == "schedule":
            accepted += len(gate.on_schedule(msg, now))
            continue
        offered += 1
        i = gate.offer(msg, now)
        if i is None:
            continue
        accepted += 1
        if msg.get("shard") is not None:
            newest = gate.owner_ticks[-1]
            owner = gate.owner_at(msg["tick"]) if msg["tick"] <= newest else gate.owners[newest]
            assert not lockstep or msg["tick"] <= newest
            assert owner is not None and owner[i] == msg["shard"]
    refused = sum(v for k, v in gate.counters.items() if k.startswith("rejected.") and ".schedule_" not in k)
    assert offered == accepted + refused + gate.n_waiting == accepted + refused + sum(map(len, gate.waiting.values()))
    assert len(gate.owners) == len(gate.owner_ticks) <= SCHEDULES_KEPT and gate.n_waiting <= WAITING_PER_ROBOT * UNI.n
    assert gate.owner_ticks == sorted(set(gate.owner_ticks))
    assert np.isfinite(gate.commands(now)).all()


def state_of(gate):
    return (gate.current.tolist(), gate.last_tick.tolist(), gate.heard_tick.tolist(), gate.stopped.tolist(),
            {k: v for k, v in gate.counters.items() if k != "schedule_waits"})


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.lists(st.integers(0, 2), min_size=UNI.n, max_size=UNI.n),
                          st.lists(st.tuples(st.sampled_from(UNI.ids), st.integers(0, 2)), max_size=8),
                          st.integers(0, 8)), min_size=1, max_size=8))
def test_lockstep_judges_alike_whenever_the_ticks_schedule_comes(ticks):
    """Lockstep `up` as `run`: each tick's commands (any robots, any shards) with its Schedule
    anywhere among them, or before them (as launch/run.py delivers it), leave the gate the same."""
    first, late = CommandGate(UNI, lockstep=True), CommandGate(UNI, lockstep=True)
    for k, (owner, sent, at) in enumerate(ticks):
        t = k * UNI.control.dt
        msgs = [cmd(robot, k, shard=shard) for robot, shard in sent]
        first.on_schedule(schedule(k, owner, m=3), t)
        got_first = [first.offer(m, t) for m in msgs]
        got_late = [late.offer(m, t) for m in msgs[:at]]
        got_late += late.on_schedule(schedule(k, owner, m=3), t)
        got_late += [late.offer(m, t) for m in msgs[at:]]
        assert sorted(i for i in got_first if i is not None) == sorted(i for i in got_late if i is not None)
        assert not late.waiting and state_of(first) == state_of(late)
        first.commands(t + UNI.control.dt), late.commands(t + UNI.control.dt)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(schedules, commands), max_size=40), st.booleans())
def test_commands_without_a_shard_are_judged_as_without_schedules(events, lockstep):
    """M = 1: a coordinator's commands carry no shard, and Schedules (any) change nothing of theirs."""
    plain, fed = CommandGate(UNI, lockstep=lockstep), CommandGate(UNI, lockstep=lockstep)
    now = 0.0
    for kind, msg in events:
        now += 0.05
        if kind == "schedule":
            fed.on_schedule(DECODER.check(msg, schemas.SCHEDULE), now)
            continue
        msg = DECODER.check({k: v for k, v in msg.items() if k != "shard"}, schemas.COMMAND)
        assert plain.offer(msg, now) == fed.offer(msg, now)
        assert plain.commands(now).tolist() == fed.commands(now).tolist()
    assert dict(plain.counters) == {k: v for k, v in fed.counters.items() if "schedule" not in k}
