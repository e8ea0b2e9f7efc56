"""The run's ticks, pure: which tick a state may claim, and which tick the realtime
coordinator computes now. Time is passed in; nothing here reads a clock.

Rules of this module:

* A state of tick k describes its robot at run time k dt: the world and the robot bridges
  number their ticks by the run's clock (k = floor(t / dt), a late tick skipped, not
  renumbered). A state that claims a tick more than `lead` s ahead of the run's clock is not a
  clock offset but a counter that jumped (a restart with another numbering, a bit flip,
  garbage inside the decoder's bounds): `newest_possible` says where that begins, and the
  processes refuse such a state and count it. `lead` is runtime.state_timeout: a state older
  than that is unknown, and one that far in the future cannot be judged either.
* `refusal` is the one rule by which the run takes or refuses a robot's state: the coordinator
  (nodes/coordinator.py), the recorder's resume point (nodes/recorder.py) and the trace's
  reader (analysis/series.py, whose states the metrics use) all ask it, each with the run's
  clock as it knows it. Beside a tick or stamp too far ahead, it refuses a state older than the
  robot's last accepted one: by tick (old_state) or by stamp, beyond a tick (stamp_behind:
  stamps are non-decreasing per robot, docs/world-contract.md).
* One robot's counter never decides the team's tick (`ready`): the tick to compute is the
  newest one a robot's state claims that is within TEAM_SPREAD ticks of the median robot's,
  and not ahead of the run's clock. A robot ahead of that counts as in (its newest state is
  at least as new as the tick needs); it does not make the team wait for a tick that no other
  robot will deliver.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

GATHER = 0.5  # of dt: how long a realtime tick waits for the rest of its states after the first
OVERDUE = 1.5  # of dt: a realtime tick is computed this long after the previous one at the latest
TEAM_SPREAD = 2  # ticks a robot's state may lead the median robot's and still set the team's tick (jitter)
CLOCK_TOLERANCE = 0.05  # s a state may seem to come from the future before the clocks are suspected


def newest_possible(dt: float, lead: float, run_time: float | None = None,
                    others: np.ndarray | None = None) -> int | None:
    """The newest tick a state may claim now, or None (any: nothing to judge by).

    dt: the tick, s. lead: s a state's tick may lead the run's clock (runtime.state_timeout).
    run_time: the run's clock now, s (in lockstep the time of the next tick, (k + 1) dt);
    without it, others: (M,) int, the newest ticks of the other robots (-1: none yet), whose
    lower median stands for the clock, a robot not heard of yet counting as unbounded: until
    half of them are known nothing judges (one robot's first state, a tick behind the team's,
    would otherwise refuse every other robot's states as ahead of it). Returns the tick of
    run_time + lead (a tick at least)."""
    lead_ticks = max(1, math.ceil(lead / dt - 1e-9))
    if run_time is not None:
        return math.floor(run_time / dt + 1e-9) + lead_ticks
    if others is None or len(others) == 0:
        return None
    others = np.asarray(others)
    median = np.sort(np.where(others >= 0, others, np.iinfo(np.int64).max))[(len(others) - 1) // 2]
    return None if median == np.iinfo(np.int64).max else int(median) + lead_ticks


def refusal(seq: int, stamp: float, dt: float, lead: float, *, run_time: float | None = None,
            others: np.ndarray | None = None, last_seq: int = -1, last_stamp: float | None = None) -> str | None:
    """Why the run refuses a robot's state, None if it takes it.

    seq: the state's tick; stamp: its time on the run's clock, s; dt, lead, run_time, others:
    as `newest_possible` (run_time: the run's clock now as the caller knows it, s; None:
    unknown); last_seq, last_stamp: the tick and stamp (s) of the robot's last accepted state
    (-1 / None: none). Returns "seq_ahead" (a tick beyond `newest_possible`), "stamp_ahead" (a
    time more than lead s, a tick at least, ahead of run_time), "old_state" (a tick older than
    the last's) or "stamp_behind" (a time more than a tick, dt, older than the last's: a world
    resumed on a new epoch stamps its resume tick again at k dt, a fraction of a millisecond
    before its predecessor's measured stamp of it), in that order. A last state that the clock
    now shows was ahead (taken when nothing could judge it: a robot's first state before the
    run's clock or any other robot's) does not stand against this one, so one bad first state
    cannot refuse a healthy robot's states for the rest of the run."""
    bound = newest_possible(dt, lead, run_time, others)
    if bound is not None and seq > bound:
        return "seq_ahead"
    if run_time is not None and stamp > run_time + max(lead, dt):
        return "stamp_ahead"
    if last_seq >= 0 and ((bound is not None and last_seq > bound) or (
            run_time is not None and last_stamp is not None and last_stamp > run_time + max(lead, dt))):
        last_seq, last_stamp = -1, None  # taken when nothing could judge it; the clock now refuses it
    if seq < last_seq:
        return "old_state"
    if last_seq >= 0 and last_stamp is not None and stamp < last_stamp - dt:
        return "stamp_behind"
    return None


REFUSALS = ("seq_ahead", "stamp_ahead", "old_state", "stamp_behind")  # `refusals`' codes 1..4


def refusals(seq: int, stamp: float, dt: float, lead: float, run_time: float, last_seq: np.ndarray,
             last_stamp: np.ndarray) -> np.ndarray:
    """`refusal` for one tick's states of every robot at once (a TeamState: one seq and one
    stamp, s), with the run's clock known (run_time, s): last_seq (N,) int and last_stamp (N,) s
    of each robot's last accepted state (-1: none). Returns (N,) int8: 0 where the state is
    taken, else 1 + the index of its reason in REFUSALS; robot i's code is `refusal`'s answer
    for it."""
    out = np.zeros(len(last_seq), np.int8)
    bound = newest_possible(dt, lead, run_time)
    if seq > bound:
        out[:] = 1
        return out
    if stamp > run_time + max(lead, dt):
        out[:] = 2
        return out
    last_seq = np.asarray(last_seq)
    set_aside = (last_seq >= 0) & ((last_seq > bound) | (np.asarray(last_stamp) > run_time + max(lead, dt)))
    last = np.where(set_aside, -1, last_seq)
    old = seq < last
    out[old] = 3
    out[~old & (last >= 0) & (stamp < np.asarray(last_stamp) - dt)] = 4
    return out


@dataclass(frozen=True)
class Gathering:
    """How long a realtime tick waits, s: dt the tick; gather after its first state for the
    rest of them; grace after its states for the same tick's nominals (runtime.nominal_grace);
    overdue after the previous computed tick at the latest; tolerance how far ahead of the
    run's clock a state's tick may seem (hosts' clocks)."""

    dt: float
    gather: float
    grace: float
    overdue: float
    tolerance: float = CLOCK_TOLERANCE

    @classmethod
    def for_world(cls, world) -> "Gathering":
        dt = world.control.dt
        return cls(dt, GATHER * dt, world.runtime.nominal_grace, OVERDUE * dt)


@dataclass(frozen=True)
class Readiness:
    """What `ready` decided. tick: the tick to compute now (None: not now); pending: the tick
    being gathered (None: none newer than the last computed); complete_at: when the pending
    tick's states were all in (the caller's time base, s; None once computed); wake: when to
    look again at the latest (s, None: on the next message)."""

    tick: int | None
    pending: int | None
    complete_at: float | None
    wake: float | None


def team_tick(seqs: np.ndarray, fresh: np.ndarray, run_time: float | None, g: Gathering) -> int | None:
    """The newest tick the team is at, None before any state: the newest tick a robot's state
    claims (seqs (N,) int, -1: none) within TEAM_SPREAD ticks of the fresh robots' lower
    median (fresh (N,) bool; every known robot if none is fresh), and, with the run's clock
    (run_time, s), not ahead of it by more than the tolerance."""
    seqs = np.asarray(seqs)
    known = seqs >= 0
    if not known.any():
        return None
    pool = np.sort(seqs[known & np.asarray(fresh, bool)])
    if len(pool) == 0:
        pool = np.sort(seqs[known])
    bound = int(pool[(len(pool) - 1) // 2]) + TEAM_SPREAD
    if run_time is not None:
        bound = min(bound, math.floor((run_time + g.tolerance) / g.dt + 1e-9))
    near = seqs[known & (seqs <= bound)]
    return int(near.max()) if len(near) else bound


def ready(seqs: np.ndarray, nominal_seqs: np.ndarray, fresh: np.ndarray, *, last: int, final: int,
          now: float, run_time: float | None, first_rx: Mapping[int, float], complete_at: float | None,
          last_compute: float, g: Gathering) -> Readiness:
    """The realtime readiness rule: which tick to compute now.

    seqs, nominal_seqs: (N,) int, each robot's newest accepted state and nominal tick (-1:
    none); fresh: (N,) bool, robots whose state is not stale; last: the last computed tick
    (-1: none); final: the last tick that needs commands; now: the caller's monotonic time, s;
    run_time: the run's clock now, s (None: unknown); first_rx: tick -> when (monotonic s) its
    first state arrived; complete_at: as returned by the previous call; last_compute: when
    (monotonic s) the last tick was computed.

    The pending tick k is `team_tick`. It is computed as soon as every fresh robot has a state
    of k or newer and either every fresh robot's nominal of k is in or `g.grace` s passed since
    then; or `g.gather` s after k's first state arrived (prediction covers what is older); or
    `g.overdue` s after the last computed tick."""
    k = team_tick(seqs, fresh, run_time, g)
    if k is None or k <= last or k > final:
        return Readiness(None, None, complete_at, _clock_wake(seqs, k, now, run_time, g))
    seqs, fresh = np.asarray(seqs), np.asarray(fresh, bool)
    all_in = bool(np.all(seqs[fresh] >= k))
    if all_in and complete_at is None:
        complete_at = now
    nominal_in = bool(np.all(np.asarray(nominal_seqs)[fresh] >= k))
    # the nominals are wishes, the states are facts: with grace = 0 (the default) a tick plans
    # from each robot's newest nominal (in the steady state the previous tick's)
    waited = complete_at is not None and now - complete_at >= g.grace
    first = first_rx.get(k)
    gathered = first is not None and now - first > g.gather
    overdue = last >= 0 and now - last_compute > g.overdue
    if (all_in and (nominal_in or waited)) or gathered or overdue:
        return Readiness(k, k, None, None)
    deadlines = [t for t in (None if first is None else first + g.gather,
                             last_compute + g.overdue if last >= 0 else None,
                             complete_at + g.grace if complete_at is not None else None,
                             _clock_wake(seqs, k, now, run_time, g)) if t is not None]
    return Readiness(None, k, complete_at, min(deadlines, default=None))


def _clock_wake(seqs: np.ndarray, k: int | None, now: float, run_time: float | None, g: Gathering) -> float | None:
    """When (now's time base, s) the run's clock allows tick k + 1, if the clock is what holds
    the team at k (a state claims a newer tick, and k is the newest the clock allows); else None."""
    if run_time is None or k is None or int(np.max(seqs)) <= k:
        return None
    if k != math.floor((run_time + g.tolerance) / g.dt + 1e-9):
        return None
    return now + max(0.0, (k + 1) * g.dt - g.tolerance - run_time)
