"""The realtime readiness rule (cores.ticks.ready and newest_possible) with known answers,
time passed in; and the coordinator node that applies it, driven only through its message
handler and `realtime_step` over a MemoryBus.

A tick whose states are all in is planned at once from each robot's newest nominal
(runtime.nominal_grace = 0, the default), or waits up to nominal_grace for the same tick's;
one lost state makes it wait GATHER dt after its first; one robot's counter never decides the
team's tick, and a state whose seq is far ahead is refused and counted, the team going on.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from distrecon.cores.ticks import TEAM_SPREAD, Gathering, newest_possible, ready, team_tick
from distrecon.nodes.base import Clock
from distrecon.nodes.coordinator import CoordinatorNode
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
G = Gathering(dt=0.05, gather=0.025, grace=0.0, overdue=0.075)  # patrol5's: 20 Hz, GATHER 0.5, OVERDUE 1.5


def _ready(seqs, nominal=None, fresh=None, *, last=-1, final=1000, now=100.0, run_time=None, first_rx=None,
           complete_at=None, last_compute=-math.inf, g=G):
    seqs = np.asarray(seqs)
    return ready(seqs, np.asarray(nominal if nominal is not None else seqs - 1),
                 np.ones(len(seqs), bool) if fresh is None else np.asarray(fresh), last=last, final=final, now=now,
                 run_time=run_time, first_rx=first_rx or {}, complete_at=complete_at, last_compute=last_compute, g=g)


# --- the rule, known answers ---------------------------------------------------------------------

def test_a_tick_whose_states_are_all_in_is_computed_at_once_from_the_newest_nominals():
    r = _ready([3] * 5, nominal=[2] * 5, last=2, first_rx={3: 99.99})
    assert (r.tick, r.complete_at) == (3, None)


def test_with_a_grace_a_tick_waits_for_its_own_nominals_and_no_longer():
    # only the grace decides here: not the gather window, nor a tick overdue after the last
    g = dataclasses.replace(G, grace=0.5, gather=1e9, overdue=1e9)
    r = _ready([3] * 5, nominal=[2] * 5, last=2, now=10.0, last_compute=9.95, first_rx={3: 9.99}, g=g)
    assert (r.tick, r.pending, r.complete_at, r.wake) == (None, 3, 10.0, 10.5)  # states in, nominals not
    assert _ready([3] * 5, nominal=[3] * 5, last=2, now=10.1, complete_at=r.complete_at, g=g).tick == 3
    late = _ready([3] * 5, nominal=[2] * 5, last=2, now=10.6, complete_at=r.complete_at, g=g)
    assert late.tick == 3  # the grace is over: planned from the nominals of tick 2


def test_a_tick_missing_a_state_waits_gather_after_its_first_and_then_goes():
    seqs, first = [3, 3, 3, 3, 2], {3: 10.0}
    r = _ready(seqs, last=2, now=10.01, first_rx=first, last_compute=9.99)
    assert (r.tick, r.pending) == (None, 3) and r.wake == pytest.approx(10.025)
    assert _ready(seqs, last=2, now=10.03, first_rx=first, last_compute=9.99).tick == 3
    # a robot that is stale is not waited for
    assert _ready(seqs, fresh=[True] * 4 + [False], last=2, now=10.01, first_rx=first).tick == 3


def test_a_tick_is_overdue_overdue_s_after_the_last_one():
    r = _ready([4, 3, 3, 3, 3], last=3, now=10.07, last_compute=10.0, first_rx={})
    assert r.tick is None and r.wake == pytest.approx(10.075)
    assert _ready([4, 3, 3, 3, 3], last=3, now=10.08, last_compute=10.0, first_rx={}).tick == 4


def test_nothing_is_computed_twice_nor_past_the_runs_last_tick():
    assert _ready([3] * 5, last=3).tick is None
    assert _ready([1200] * 5, last=1198, final=1199).tick is None  # the final state needs no command


def test_one_robot_far_ahead_neither_decides_the_tick_nor_is_waited_for():
    """The old rule planned the highest seq any robot claimed: one state of tick 10^6 (inside
    the decoder's bound) and the team waited for a tick that never came."""
    assert team_tick(np.array([1_000_000, 3, 3, 3, 3]), np.ones(5, bool), None, G) == 3
    assert _ready([1_000_000, 3, 3, 3, 3], last=2).tick == 3  # it counts as in: its state is newer
    assert _ready([1_000_000, 3, 3, 3, 3], last=3).tick is None
    # within TEAM_SPREAD of the median a robot may lead (the links' jitter): the team waits for that tick
    assert team_tick(np.array([3 + TEAM_SPREAD, 3, 3, 3, 3]), np.ones(5, bool), None, G) == 3 + TEAM_SPREAD
    assert team_tick(np.array([4 + TEAM_SPREAD, 3, 3, 3, 3]), np.ones(5, bool), None, G) == 3


def test_the_runs_clock_caps_the_team_tick_and_says_when_to_look_again():
    # at run time 0.05 s + tolerance 0.05 s the newest tick that exists is 2
    assert team_tick(np.array([3, 3, 3, 3, 3]), np.ones(5, bool), 0.05, G) == 2
    r = _ready([3] * 5, last=2, now=50.0, run_time=0.05)
    assert r.tick is None and r.wake == pytest.approx(50.0 + 3 * 0.05 - 0.05 - 0.05)
    assert _ready([3] * 5, last=2, now=50.06, run_time=0.11).tick == 3


def test_without_states_or_fresh_robots_the_rule_waits_or_falls_back_to_every_known_robot():
    assert _ready([-1] * 5).tick is None
    assert team_tick(np.array([5, 5, 5, -1, -1]), np.zeros(5, bool), None, G) == 5  # all stale: the known ones


def test_the_newest_possible_tick_leads_the_runs_clock_by_the_state_timeout():
    assert newest_possible(0.05, 0.5, run_time=1.0) == 30  # tick 20 + 10
    assert newest_possible(0.05, 0.5, run_time=(7 + 1) * 0.05) == 18  # lockstep: the next tick + 10
    assert newest_possible(0.05, 0.01, run_time=1.0) == 21  # at least one tick
    assert newest_possible(0.05, 0.5, others=np.array([5, 9, -1, 7])) == 17  # no clock: the others' lower median
    assert newest_possible(0.05, 0.5, others=np.array([-1, -1])) is None
    assert newest_possible(0.05, 0.5, others=np.array([0, -1, -1, -1])) is None  # one robot is not the team's clock
    assert newest_possible(0.05, 0.5, others=np.array([0, 150, -1, -1])) == 160  # half known: their upper one + 10
    assert newest_possible(0.05, 0.5) is None


# --- the node ------------------------------------------------------------------------------------

def _node(clock: bool = True) -> CoordinatorNode:
    world = load_world(ROOT / "worlds" / "patrol5.toml")
    world = dataclasses.replace(world, runtime=dataclasses.replace(world.runtime, aux="direct"))
    node = CoordinatorNode(world, MemoryBus(MemoryHub()), Clock("realtime"))
    if clock:  # the run is 10 s old: the world says so
        node.on_message(keys.run_start(), schemas.encode(schemas.run_start(1, time.time() - 10.0, world.ticks,
                                                                           world.control.dt)))
    return node


def _run_time(node: CoordinatorNode) -> float:
    """The run's clock now, s (without one, the states' stamps do not matter: ages since receipt)."""
    return 10.0 if node.epoch is None else time.time() - node.epoch


def _state(rid: str, k: int, t: float, pose) -> tuple[str, bytes]:
    return keys.state(rid), schemas.encode(schemas.robot_state(rid, k, t, pose, [0, 0, 0]))


def _tick(node: CoordinatorNode, k: int, nominals: bool = False, skip: str | None = None) -> None:
    """Every robot's state of world tick k (but `skip`'s), stamped now on the run's clock."""
    t = _run_time(node)
    for r in node.world.robots:
        pose = [*r.start, 0.0] if len(r.start) == 2 else list(r.start)
        if r.id != skip:
            node.on_message(*_state(r.id, k, t, pose))
        if nominals:
            node.on_message(keys.nominal(r.id), schemas.encode(schemas.nominal(r.id, k, t, [0.1, 0.0], pose[:2])))


def test_the_node_plans_a_tick_as_soon_as_its_states_are_in_from_the_newest_nominals():
    node = _node()
    _tick(node, 100, nominals=True)
    assert node.realtime_step() == 100
    _tick(node, 101)  # the agents' answers to tick 101 are still on their way
    assert node.realtime_step() == 101
    status = node.core.answer[-1][1]
    assert status["missing_nominal"] == [] and status["u_nom"][0] == pytest.approx([0.1, 0.0])
    assert node.realtime_step() is None  # nothing new


def test_a_state_far_ahead_is_refused_counted_logged_once_and_the_team_goes_on(caplog):
    node = _node()
    _tick(node, 100)
    assert node.realtime_step() == 100
    with caplog.at_level(logging.WARNING, logger="distrecon.nodes.coordinator"):
        for _ in range(3):
            node.on_message(*_state("r3", 999_999, _run_time(node), [0.0, 0.0, 0.0]))
        node.on_message(*_state("r3", 101, 1e4, [0.0, 0.0, 0.0]))  # a tick that may come, a time that may not
    assert node.counters["rejected.seq_ahead"] == 3 and node.counters["rejected.stamp_ahead"] == 1
    assert len([r for r in caplog.records if "claiming tick 999999" in r.getMessage()]) == 1
    for k in range(101, 106):
        _tick(node, k)
        assert node.realtime_step() == k
    assert node.core.answer[-1][1]["stale"] == []  # r3's own states were taken all along


# --- every seq the decoder accepts ---------------------------------------------------------------

MAX_SEQ = schemas.Limits.for_world(load_world(ROOT / "worlds" / "patrol5.toml")).max_seq
FIRST = 150  # the team's first tick in the property test (the run's clock is at tick 200)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example(clock=False, liar=0, garbage=[(0, True, 0, 11.0)])  # found in CI: one first state of tick 0 stopped the team
@given(clock=st.booleans(), liar=st.integers(0, 4),
       garbage=st.lists(st.tuples(st.integers(0, 19), st.booleans(), st.integers(0, MAX_SEQ),
                                  st.floats(-1e5, 1e5)), max_size=10))
def test_no_seq_the_decoder_accepts_stops_the_team(clock, liar, garbage):
    """States of one robot with any seq up to the decoder's bound (and any stamp), before or
    after the team's states of a tick, through the node's real handler: every tick of the
    team is computed (or a later one, by at most TEAM_SPREAD) by the time its deadlines have
    passed, the others are never planned as stale, and every state beyond the run's plausible
    ticks is counted as refused."""
    node = _node(clock)
    rid = node.world.ids[liar]
    ahead = 0
    for step in range(20):
        k = FIRST + step
        for at, first, seq, stamp in garbage:
            if at == step and first:
                node.on_message(*_state(rid, seq, stamp, [1.0, 1.0, 0.0]))
        _tick(node, k)
        for at, first, seq, stamp in garbage:
            if at == step and not first:
                node.on_message(*_state(rid, seq, stamp, [1.0, 1.0, 0.0]))
        # far beyond any plausible tick: refused (but the first state of a run without a clock
        # has nothing to be judged by)
        ahead += sum(1 for at, first, seq, _ in garbage
                     if at == step and seq > 10 * FIRST and (clock or step > 0 or not first))
        if node.realtime_step() is None and node.core.tick < k:
            # waiting for the rest of a tick a robot is ahead in (TEAM_SPREAD): 0.1 s later (two
            # ticks, well inside the state timeout) every deadline of the rule has passed
            node.realtime_step(now=time.monotonic() + 0.1)
        assert k <= node.core.tick <= k + TEAM_SPREAD, (step, node.core.tick)
        stale = node.core.answer[-1][1]["stale"]
        assert set(stale) <= {rid}, stale
    assert node.counters["rejected.seq_ahead"] >= ahead
