"""The coordinator process: the reconnection scheduler and the joint QP for the whole team
(cores/coordinator.py holds the logic).

It keeps the newest valid state, nominal and exchange report of every robot, as delivered to
the base (through the channel, or directly with `aux = "direct"`), runs one control tick per
world tick and publishes one `robot/<id>/cmd` per robot and a `coord/status` record.

* lockstep through the channel: tick k is computed when the channel has closed its uplink
  (ChannelTick(up, k)); states and nominals may be late or lost, and their age is simulated time
  since their stamp.
* lockstep direct: tick k is computed once the states of tick k of every robot and their
  nominals are in; a nominal that does not come (its agent is gone, or it is `nominal_wait` late)
  is zero, counted. A tick the world re-publishes is answered with the same commands.
* realtime: the readiness rule is `cores.ticks.ready` (time passed in): a tick is computed as
  soon as every fresh robot's state of the team's newest tick is in (with each robot's newest
  nominal: `runtime.nominal_grace` s may be given for the same tick's to come, default 0), or
  GATHER dt after the first of them arrived, at the latest OVERDUE dt after the previous one.
  The team's tick is the median robot's (within TEAM_SPREAD ticks) and never ahead of the
  run's clock: one robot's counter does not decide it. A state claiming a tick more than
  `runtime.state_timeout` ahead of the run's clock (`cores.ticks.newest_possible`; without a
  clock, of the other robots' median; in lockstep, of the next tick) is refused, counted as
  `rejected.seq_ahead` and logged at a limited rate, and so is one stamped that far ahead
  (`rejected.stamp_ahead`: it would pass for fresh until replaced). Ages are
  on the run's clock (the wall clock minus the run's epoch: the world's RunStart, or for robot
  bridges the recorder's epoch; hosts are expected to be synchronised, and a state stamped in
  the future is counted as `clock_future_states` and warned about), and each tick plans from
  `CoordinatorCore.plan_realtime`: poses predicted to when the commands act, margins, speed
  scales, command validity. Without any run clock it falls back to ages since receipt.

Stale robots (state older than `runtime.state_timeout`) stay in the QP at their last known
position, grown by how far they could have moved, commanded zero; missing nominals are zero.
Both are counted and named in the status record.

Shards (`--shard I/M`, M > 1, runtime.aux = "direct"; docs/design.md, section 8): every shard
hears every robot and commands its own. Shard 0 schedules: each tick it decides (the schedule
and the robots' shards, `CoordinatorCore.decide`) and publishes the Schedule before it solves;
it merges every shard's status of the tick (coord/shard/<i>/status) into coord/status once all
live shards' are in (in realtime, at the latest two ticks later, with the missing named). A
shard other than 0 computes a tick when its Schedule is in (lockstep: with the tick's states
and nominals; realtime: with the newest states it has), and on its own readiness with the last
schedule while shard 0 is gone. Robots of a shard that is gone (its liveliness) are nobody's:
the others plan around them as stale and keep every row with them whole; the world's watchdog
or the local layer takes them, and their shard takes them back when it returns.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections import deque

import numpy as np

from distrecon.cores.coordinator import CoordinatorCore
from distrecon.cores import ticks
from distrecon.cores.sharding import SCHEDULING, ShardRole, merge_statuses
from distrecon.cores.ticks import CLOCK_TOLERANCE
from distrecon.nodes.base import LATEST_VALUE, Clock, Node
from distrecon.protocol import keys, processes, schemas, team
from distrecon.stats import p50_p99_ms
from distrecon.transport.bus import Bus
from distrecon.world.model import World
from distrecon.world.policy import Policy

log = logging.getLogger(__name__)

RESUME_HORIZON = 2.0  # s a resumed coordinator assumes its predecessor's commands may act after a state
RIVAL_WAIT = 0.3  # s for the liveliness of an existing coordinator to reach us
REFUSAL_LOG_PERIOD = 5.0  # s between log lines about refused states (each is counted)
NOMINAL_WAIT = 2.0  # s of wall time a direct lockstep tick waits for a live agent's nominal
JOIN_WAIT = 10.0  # s a lockstep coordinator waits at start for every agent to appear
DRAIN_MAX = 5000  # messages a realtime coordinator takes in before it looks at the tick again
SCHEDULES_KEPT = 8  # Schedules a shard keeps while it has not computed their ticks
MERGE_LATE = 2  # ticks after which the scheduling shard merges a realtime tick without the shards missing
FINAL_MERGE_WAIT = 2.0  # s the scheduling shard waits at the run's end for the last ticks' shard statuses


class CoordinatorNode(Node):
    def __init__(self, world: World, bus: Bus, clock: Clock, policy: Policy | None = None, resume: bool = False,
                 batch_commands: bool = False, shard: ShardRole | None = None, team: bool = False):
        """team: send a tick's commands as one TeamCommand (protocol/team.py; up sets it when every
        receiver is a process of this run and no channel is in the loop)."""
        shard = shard if shard is not None and shard.m > 1 else None
        name = processes.COORDINATOR if shard is None else processes.coordinator_name(shard.index, shard.m)
        super().__init__(world, bus, name, latest=LATEST_VALUE if clock.realtime else frozenset())
        self.shard = shard
        self.resume = resume
        # a tick's commands and status as one batch (the transport's, when its session batches):
        # only when every receiver of robot/<id>/cmd is a process of this run, i.e. the world is
        # its simulator (`up` says so); robot bridges get one command each
        self.batch_commands = batch_commands
        self.clock = clock
        self.core = CoordinatorCore(world, policy, shard, team_commands=team and world.runtime.aux == "direct")
        self.policy = self.core.policy
        self.channel = world.runtime.aux == "channel"
        self.last_tick = world.ticks - 1  # the final state needs no command
        self.closed_up = -1
        self.ended = False
        self.started = time.monotonic()
        self._last_compute = -float("inf")
        self._answered_again = -float("inf")  # when a repeated lockstep tick was last answered again
        self.gathering = ticks.Gathering.for_world(world)
        self._ready = ticks.Readiness(None, None, None, None)  # the realtime rule's last answer
        self._refused_logged = -float("inf")
        self.first_rx: dict[int, float] = {}  # tick -> when its first state arrived
        self._stale = np.zeros(world.n, bool)  # the robots the last tick planned around without a fresh state
        self.timing = {"wait": deque(maxlen=2000), "compute": deque(maxlen=2000)}
        if self.channel:  # one subscription for all the channel delivers to us: markers in order
            self.subscribe(keys.aux_inbox(keys.BASE))
        else:
            for pattern in ("robot/*/state", "robot/*/nominal", "robot/*/exchange", keys.team_state(),
                            keys.team_nominal("*")):
                self.subscribe(pattern)
        self.subscribe(keys.run_end())
        self.subscribe(keys.run_start())
        self.schedules: dict[int, dict] = {}  # a following shard: tick -> the Schedule not yet computed
        self.pending: dict[int, dict[int, dict]] = {}  # the scheduling shard: tick -> shard -> its status
        self.merged = -1  # the newest tick merged into coord/status
        self.schedule_sent: tuple[str, dict] | None = None  # the scheduling shard's last Schedule
        self._blocker: int | None = None  # lockstep: the robot whose state of the coming tick was missing last
        self._states_in_tick = -1  # lockstep: the newest tick whose states were all in
        self._agent_names = [processes.agent_name(r) for r in world.ids]
        self._waiting_on: int | None = None  # lockstep: a robot whose live agent's nominal the tick waits for
        if shard is not None:
            self.subscribe(keys.shard_status("*") if shard.scheduling else keys.schedule())
        self.epoch: float | None = None  # the run's t = 0 on the wall clock (realtime)
        self._epoch_asked = -float("inf")
        self._clock_warned = -float("inf")

    # --- inputs -------------------------------------------------------------------------------
    def on_message(self, key: str, payload: bytes) -> None:
        kind, _ = keys.kind(key)
        now = time.monotonic()
        if kind in ("state", "team_state"):
            msg = self.decode(key, payload, schemas.ROBOT_STATE if kind == "state" else schemas.TEAM_STATE)
            if msg is None:
                return
            if (not self.channel and self.clock.kind == "lockstep" and msg["header"]["seq"] == self.core.tick
                    and self.core.answer):
                # the world repeats a tick we answered: answer again, once for the team's states
                # (answering each of N states with N commands buried a 1,000-robot run in N^2)
                if now - self._answered_again >= self.clock.resend_after / 2:
                    self._answered_again = now
                    self.count("ticks_republished")
                    self._answer_again()
                return
            if kind == "state":
                self._take_state(msg, now)
            else:
                self._take_team_state(msg, now)
        elif kind == "nominal":
            msg = self.decode(key, payload, schemas.NOMINAL)
            if msg is not None:
                self.core.on_nominal(msg, now)
        elif kind == "team_nominal":
            msg = self.decode(key, payload, schemas.TEAM_NOMINAL)
            if msg is not None:
                self.core.on_nominals(np.asarray(msg["robots"], np.int64), np.asarray(msg["seq"], np.int64),
                                      np.asarray(msg["stamp"], float), np.asarray(msg["u"], float).reshape(-1, 2), now)
        elif kind == "exchange":
            msg = self.decode(key, payload, schemas.EXCHANGE)
            if msg is not None:
                self.core.on_exchange(msg)
        elif kind == "tick":
            marker = self.decode(key, payload, schemas.CHANNEL_TICK)
            if marker is not None and marker["direction"] == "up":
                if marker["tick"] == self.core.tick and self.core.answer:
                    # the channel says a tick again that we answered (it restarted and lost our
                    # answer): say ours again, it is idempotent
                    self.count("ticks_republished")
                    self._answer_again()
                self.closed_up = max(self.closed_up, marker["tick"])
        elif kind == "schedule" and self.shard is not None:
            msg = self.decode(key, payload, schemas.SCHEDULE)
            if msg is not None and self._valid_schedule(msg):
                self.schedules[msg["tick"]] = msg
                while len(self.schedules) > SCHEDULES_KEPT:
                    self.schedules.pop(min(self.schedules))
        elif kind == "shard_status" and self.shard is not None:
            msg = self.decode(key, payload, schemas.COORD_STATUS)
            record = None if msg is None else msg.get("shard")
            if record is None or record["index"] != int(keys.kind(key)[1]) or record["m"] != self.shard.m:
                self.count("rejected.shard_status")
            elif record["index"] != SCHEDULING and msg["tick"] > self.merged:  # our own comes back too: not again
                self.pending.setdefault(msg["tick"], {})[record["index"]] = msg
                self._merge()
        elif kind == "end":
            self.ended = self.decode(key, payload, schemas.RUN_END) is not None
        elif kind == "start":
            msg = self.decode(key, payload, schemas.RUN_START)
            if msg is not None and msg["epoch"] != self.epoch:
                if self.epoch is not None:
                    log.info("coordinator: the run's epoch is now %.3f (was %.3f)", msg["epoch"], self.epoch)
                    self.core.new_clock()  # a resumed world: what was measured on the old clock is void
                self.epoch = self.core.instance = msg["epoch"]

    def _take_state(self, msg: dict, now: float) -> bool:
        """A decoded state into the core, unless it claims a tick or a time implausibly far
        ahead of the run's (refused, counted as rejected.seq_ahead / rejected.stamp_ahead,
        logged at a limited rate) or is older than the robot's last by tick or stamp
        (rejected.old_state / rejected.stamp_behind): the rule is cores.ticks.refusal."""
        i = self.core.index[msg["header"]["robot"]]
        seq, stamp = msg["header"]["seq"], msg["header"]["stamp"]
        run_time = self._run_time()
        dt, lead = self.world.control.dt, self.world.runtime.state_timeout
        # realtime without a clock yet: the other robots' ticks stand for it
        others = np.delete(self.core.state_seq, i) if run_time is None else None
        bound = ticks.newest_possible(dt, lead, run_time, others)
        reason = ticks.refusal(seq, stamp, dt, lead, run_time=run_time, others=others,
                               last_seq=int(self.core.state_seq[i]), last_stamp=float(self.core.state_stamp[i]))
        if reason in ("old_state", "stamp_behind"):
            self.count(f"rejected.{reason}")
            return False
        if reason is not None:
            self.count(f"rejected.{reason}")
            if now - self._refused_logged >= REFUSAL_LOG_PERIOD:
                self._refused_logged = now
                log.warning("coordinator: refused a state of %s claiming tick %d at t = %.3f s, beyond the newest "
                            "the run allows now (tick %s, t = %s s): a counter or clock that jumped (%d such states "
                            "refused so far; or this host's clock behind the robots': hosts' clocks must agree within "
                            "runtime.state_timeout)", self.world.ids[i], seq, stamp, bound,
                            "?" if run_time is None else f"{run_time + lead:.3f}",
                            self.counters["rejected.seq_ahead"] + self.counters["rejected.stamp_ahead"])
            return False
        if seq < self.core.state_seq[i]:  # a last state set aside (cores.ticks.refusal): the tick's count again
            self._states_in_tick = -1
        self.core.on_state(msg, now, judged=True)
        self._arrived(seq, now)
        return True

    def _arrived(self, seq: int, now: float) -> None:
        """A state of tick `seq` was taken at monotonic `now`: the tick's first arrival, for its wait."""
        self.first_rx.setdefault(seq, now)
        if len(self.first_rx) > 100:
            self.first_rx.pop(min(self.first_rx))

    def _take_team_state(self, msg: dict, now: float) -> None:
        """A decoded TeamState (protocol/team.py): every robot's state of one tick, each judged by
        `_take_state`'s rule and taken as it would take it, at once (cores.ticks.refusals); before
        the run's clock is known, robot by robot (each is judged against the others' ticks)."""
        run_time = self._run_time()
        if run_time is None:
            for i, rid in enumerate(self.world.ids):
                self._take_state(team.state_of(msg, i, rid), now)
            return
        seq, stamp = msg["header"]["seq"], msg["header"]["stamp"]
        dt, lead = self.world.control.dt, self.world.runtime.state_timeout
        codes = ticks.refusals(seq, stamp, dt, lead, run_time, self.core.state_seq, self.core.state_stamp)
        for code, n in zip(*np.unique(codes[codes > 0], return_counts=True)):
            self.count(f"rejected.{ticks.REFUSALS[code - 1]}", int(n))
        if codes.max(initial=0) in (1, 2) and now - self._refused_logged >= REFUSAL_LOG_PERIOD:
            self._refused_logged = now
            log.warning("coordinator: refused the team's states claiming tick %d at t = %.3f s, beyond the newest the "
                        "run allows now (t = %.3f s): a counter or clock that jumped", seq, stamp, run_time + lead)
        taken = np.flatnonzero(codes == 0)
        if not len(taken):
            return
        if (seq < self.core.state_seq[taken]).any():  # a last state set aside: the tick's count again
            self._states_in_tick = -1
        self.core.on_states(taken, seq, stamp, np.asarray(msg["pose"], float), np.asarray(msg["applied"], float),
                            np.asarray(msg["heard"], float), now)
        self._arrived(seq, now)

    def _run_time(self) -> float | None:
        """The run's time now, s, as a state's tick and stamp are judged by (cores.ticks.
        newest_possible): the run's clock in realtime (None before it is known), the next tick's
        time in lockstep."""
        if not self.clock.realtime:
            return (self.core.tick + 1) * self.world.control.dt
        return None if self.epoch is None else time.time() - self.epoch

    # --- shards -------------------------------------------------------------------------------
    def _valid_schedule(self, msg: dict) -> bool:
        """A Schedule this shard can follow: of this run's number of shards, every owner one of
        them, not older than the tick computed (else refused and counted)."""
        if msg["m"] != self.shard.m or max(msg["owner"]) >= self.shard.m:
            self.count("rejected.schedule_shards")
            return False
        if msg["tick"] <= self.core.tick:
            self.count("rejected.schedule_old")
            return False
        return True

    def _answer_again(self) -> None:
        """A tick we answered, said again (a world re-publishing it, a channel restarted): our
        answer again, idempotent; the scheduling shard's Schedule first (a world that lost it
        waits for it before it judges the shards' commands)."""
        if self.schedule_sent is not None and self.schedule_sent[1]["tick"] == self.core.tick:
            self.publish(*self.schedule_sent)
        self._send(self.core.answer)

    def _gone(self) -> set[int]:
        """The shards whose liveliness is not up (this one is)."""
        m = self.shard.m
        return {j for j in range(m) if j != self.shard.index and processes.coordinator_name(j, m) not in self.alive}

    def _merge(self, late: bool = False, final: bool = False) -> None:
        """The scheduling shard: publish coord/status for every pending tick whose live shards'
        statuses are all in (late: also for ticks MERGE_LATE behind the one computed, with what
        came; final: every tick left, at the run's end). Ticks go out in order."""
        gone = self._gone()
        for k in sorted(self.pending):
            got = self.pending[k]
            if SCHEDULING not in got:
                if final or k < self.core.tick:
                    del self.pending[k]  # a tick this shard did not compute (it resumed after it): nothing to merge into
                    continue
                break
            if not (final or (late and k <= self.core.tick - MERGE_LATE)
                    or all(j in got or j in gone for j in range(self.shard.m))):
                break
            del self.pending[k]
            self.merged = max(self.merged, k)
            if len(got) < self.shard.m:
                self.count("merged_without_shards")
            self.publish(keys.status(), merge_statuses(got, self.shard.m, self.world.ids, k, got[SCHEDULING]["header"]["stamp"]))

    def _await_last_statuses(self) -> None:
        """The scheduling shard at the run's end: the other shards' statuses of its last ticks
        come from other senders than the run's end, so they may come after it; they are awaited
        (merged as they complete) for at most FINAL_MERGE_WAIT s while their shards live."""
        deadline = time.monotonic() + FINAL_MERGE_WAIT
        while not self.stop.is_set() and time.monotonic() < deadline:
            self._merge()
            if not any(SCHEDULING in got for got in self.pending.values()):
                return
            ev = self.next_event(0.05)
            if ev is not None and ev[0] == "msg":
                self.isolated(self.on_message, ev[1], ev[2])

    def _follow_due(self) -> int | None:
        """A following shard: the newest tick whose Schedule is in and not yet computed."""
        due = [k for k in self.schedules if k > self.core.tick]
        return max(due) if due else None

    def _shard_inputs(self, k: int, t: float, stale_age: np.ndarray, missing: np.ndarray, poses) -> np.ndarray:
        """Before a shard's tick k at run time t: the robots of gone shards made stale
        (`CoordinatorCore.with_uncommanded`); the scheduling shard decides and publishes the
        Schedule, a following shard takes tick k's (or keeps the last). Returns stale_age."""
        core = self.core
        gone = self._gone()
        was = core.uncommanded
        core.uncommanded = np.isin(core.owner, sorted(gone)) if gone else np.zeros(self.world.n, bool)
        for j in sorted({int(x) for x in core.owner[core.uncommanded & ~was]}):
            log.warning("coordinator shard %d: shard %d is gone; planning around its robots as stale", self.shard.index, j)
        known = core.state_seq >= 0
        state_age = np.where(known, np.maximum(0.0, t - core.state_stamp), 0.0)
        stale_age = core.with_uncommanded(stale_age, state_age)
        if self.shard.scheduling:
            self.schedule_sent = core.decide(k, t, stale_age, missing, poses)
            self.publish(*self.schedule_sent)
        else:
            schedule = self.schedules.pop(k, None)
            for old in [j for j in self.schedules if j < k]:
                del self.schedules[old]
            if schedule is not None:
                core.follow(schedule)
            else:
                self.count("ticks_without_schedule")
        return stale_age

    # --- the tick -----------------------------------------------------------------------------
    def compute(self, k: int, t: float, stale_age: np.ndarray, missing: np.ndarray, poses=None, delay=None,
                plan=None) -> None:
        started = time.monotonic()
        first = self.first_rx.pop(k, None)
        if self.shard is not None:
            stale_age = self._shard_inputs(k, t, stale_age, missing, plan.poses if plan is not None else poses)
        out = self.core.step(k, t, stale_age, missing, poses, delay, plan)
        step = self.core.last_step
        if step.fallback:
            self.count("fallbacks")
            self.count("fallback_robot_ticks", len(step.fallback_robots))
        if step.recovery:
            self.count("recovery_ticks")
        stale = stale_age > 0
        if stale.any():
            self.count("stale_state_ticks")
        for i in np.flatnonzero(stale != self._stale):  # a robot falling silent, or heard again: logged once each
            if stale[i]:
                log.warning("coordinator: no fresh state from %s for %.2f s (tick %d): planning around its grown disc",
                            self.world.ids[i], stale_age[i], k)
            else:
                log.info("coordinator: %s is heard again (tick %d)", self.world.ids[i], k)
        self._stale = stale
        if missing.any():
            self.count("missing_nominal_ticks")
        self.count("ticks")
        self._send(out)
        if self.shard is not None and self.shard.scheduling:
            self.pending.setdefault(k, {})[SCHEDULING] = out[-1][1]
            self._merge(late=self.clock.realtime)
        # where a tick's time goes: waiting for its inputs, then computing and publishing
        if first is not None:
            self.timing["wait"].append(started - first)
        self.timing["compute"].append(time.monotonic() - started)
        if self.status_due():  # percentiles of up to 2000 ticks: once per status, not per tick
            self._timing_counters()

    def _timing_counters(self) -> None:
        for name, values in self.timing.items():
            if values:
                p = p50_p99_ms(values)
                self.counters[f"tick_{name}_ms_p50"], self.counters[f"tick_{name}_ms_p99"] = p["p50_ms"], p["p99_ms"]

    def _send(self, out) -> None:
        """A tick's commands and status, in order: one batch if `batch_commands`."""
        with self.bus.batch() if self.batch_commands else contextlib.nullcontext():
            for key, msg in out:
                self.publish(key, msg)

    def _states_in(self, k: int) -> bool:
        """Has every robot's state of tick k (or a later one) come? Asked after every message of a
        lockstep tick, so the robot that was missing last time is looked at first: a scan of the
        team (O(N), 2 N times a tick: at 1,000 robots 9 % of a shard's CPU) only once it came."""
        if self._states_in_tick == k:  # a robot's newest state never goes back: still all in
            return True
        seq = self.core.state_seq
        if self._blocker is not None and seq[self._blocker] < k:
            return False
        behind = np.flatnonzero(seq < k)
        self._blocker = int(behind[-1]) if len(behind) else None  # the last in world order: sent last
        if self._blocker is None:
            self._states_in_tick = k
        return self._blocker is None

    def _direct_lockstep_ready(self, waited_since: float | None) -> tuple[bool, np.ndarray]:
        """Is tick core.tick + 1 ready? Returns (ready, the nominal missing mask; None while not
        ready for want of a live agent's nominal)."""
        k = self.core.tick + 1
        if not self._states_in(k):  # a state ahead (accepted: newest_possible) is in
            return False, np.zeros(self.world.n, bool)
        if (self.shard is not None and not self.shard.scheduling and k not in self.schedules
                and processes.coordinator_name(SCHEDULING, self.shard.m) in self.alive):
            return False, np.zeros(self.world.n, bool)  # the scheduling shard's decisions first
        late = waited_since is not None and time.monotonic() - waited_since > NOMINAL_WAIT
        w = self._waiting_on
        if not late and w is not None and self.core.nominal_seq[w] != k and self._agent_names[w] in self.alive:
            return False, None  # still waiting for the same robot's nominal: no scan of the team
        missing = self.core.nominal_seq != k
        if not missing.any():
            return True, missing
        # ready once every robot still without its nominal has lost its agent: asked after every
        # nominal, so it stops at the first such robot whose agent lives (a scan of the team's
        # agents per message was a third of a 1,000-robot coordinator's CPU), remembered for next time
        self._waiting_on = next((i for i in reversed(np.flatnonzero(missing).tolist())
                                 if self._agent_names[i] in self.alive), None)
        return self._waiting_on is None or late, missing

    def _resume(self) -> None:
        """A restarted coordinator takes up the schedule where the recorded status left it:
        the window, the edges triggered, connected or done, and the tick to compute next."""
        states, status = self.resume_point()
        for msg in states.values():
            self._take_state(msg, time.monotonic())
        # the commands the coordinator before us sent are unknown: a robot may move on them for as
        # long as such a command can be valid (the worst case, until our own commands replace it)
        rt = self.world.runtime
        known = self.core.state_seq >= 0
        self.core.moving_until[known] = self.core.state_stamp[known] + rt.cmd_timeout + RESUME_HORIZON
        if status is not None:
            self.core.ctrl.scheduler.restore(status["window"], status["edges"], self.world.ids)
            self.core.tick = status["tick"]
            log.warning("coordinator resumed after tick %d (window %s)", status["tick"],
                        status["window"]["index"] if status["window"] else "-")
            self.count("resumed")

    def _learn_epoch(self) -> None:
        """Realtime: the run's epoch from the recorder when no world has announced one yet (a
        run of robot bridges keeps the recorder's clock); a RunStart replaces it. Asked again
        at most once a second until known (logged while unknown)."""
        if self.epoch is not None or time.monotonic() - self._epoch_asked < 1.0:
            return
        self._epoch_asked = time.monotonic()
        clock = self.run_clock_once(timeout=0.3) if processes.RECORDER in self.alive else None
        if clock is not None and self.epoch is None:
            self.epoch = self.core.instance = clock.epoch
        elif self.epoch is None:
            self.count("no_run_clock")
            log.warning("coordinator: the run's clock is not known yet (no RunStart, no recorder epoch): "
                        "ages since receipt, no prediction, commands a world with a clock refuses")

    def _rival(self) -> bool:
        """Is another coordinator already serving this run? Its liveliness token says so (the
        history of tokens arrives with our subscription: give it RIVAL_WAIT s). Two coordinators
        would command the same robots: the second one refuses to."""
        if self.announce_after and not self.wait_for(self.announce_after):
            return False
        deadline = time.monotonic() + RIVAL_WAIT
        while time.monotonic() < deadline and self.name not in self.alive:
            self.next_event(0.05)
        return self.name in self.alive

    def run(self) -> int:
        if self._rival():
            log.error("coordinator: another coordinator is serving run %s already; refusing to command its robots",
                      self.bus.run)
            self.count("rival_refused")
            return 1
        self.announce()
        if self.clock.realtime:
            self._learn_epoch()
        if self.resume:
            self._resume()
        elif self.clock.kind == "lockstep":
            # in lockstep an agent not yet seen would be taken for gone: give them time to appear
            agents = [processes.agent_name(r) for r in self.world.ids]
            if self.shard is not None:  # and the other shards: one not yet seen would be taken for gone
                agents += [n for n in processes.coordinator_names(self.shard.m) if n != self.name]
            if not self.wait_for(agents, on_message=self.on_message, timeout=JOIN_WAIT):
                if self.stop.is_set():
                    return 0
                log.warning("coordinator: starting without %s", ", ".join(a for a in agents if a not in self.alive))
        complete_at = None  # when the current tick's states were all in
        while not self.stop.is_set() and not self.ended:
            ev = self.next_event(self._wait(complete_at))
            if ev is not None and ev[0] == "msg":
                self.isolated(self.on_message, ev[1], ev[2])
            if self.clock.kind == "realtime":
                self._drain()
                if not self._follow_step():
                    self.realtime_step()
            elif self.channel:
                k = self.core.tick + 1
                if k <= self.last_tick and self.closed_up >= k:
                    t = k * self.world.control.dt
                    state_age, nominal_age = self.core.ages_by_stamp(t)
                    stale, missing = self.core.stale_and_missing(state_age, nominal_age)
                    self.compute(k, t, stale, missing, self.core.predict(k))
            else:
                k = self.core.tick + 1
                if k > self.last_tick:
                    continue
                if complete_at is None and self._states_in(k):
                    complete_at = time.monotonic()
                ready, missing = self._direct_lockstep_ready(complete_at)
                if ready:
                    if missing.any():
                        log.warning("tick %d: no nominal from %s; using zero velocity", k,
                                    ", ".join(self.world.ids[i] for i in np.flatnonzero(missing)))
                    # t_k = k dt (as the world stamps it): not a robot's stamp, which a robot may get wrong
                    self.compute(k, k * self.world.control.dt, np.zeros(self.world.n), missing)
                    complete_at = None
            if self.status_due():  # the newest stamp is a scan of the team: once per status, not per message
                self.publish_status(float(self.core.state_stamp.max()))
        if self.shard is not None and self.shard.scheduling:
            self._await_last_statuses()
            self._merge(final=True)  # the last ticks: with what came
        self._timing_counters()
        self.publish_status(float(self.core.state_stamp.max()), final=True)
        return 0

    def _follow_step(self) -> bool:
        """Realtime, a following shard: compute the newest tick whose Schedule is in, with the
        newest states. False when this shard decides its ticks itself (it schedules, or the
        scheduling shard is gone): then `realtime_step`."""
        if self.shard is None or self.shard.scheduling:
            return False
        if processes.coordinator_name(SCHEDULING, self.shard.m) not in self.alive:
            return False
        k = self._follow_due()
        if k is None or k > self.last_tick:
            return True
        now = time.monotonic()
        core = self.core
        self._learn_epoch()
        if self.epoch is None:
            return True  # no run clock: the scheduling shard's tick cannot be planned for
        run_now = time.time() - self.epoch
        state_age, nominal_age = core.ages_by_stamp(run_now)
        stale_age, missing = core.stale_and_missing(np.maximum(state_age, 0.0), nominal_age)
        self.compute(k, run_now, stale_age, missing, plan=core.plan_realtime(run_now, fresh=stale_age == 0))
        self._last_compute = now
        return True

    def _drain(self) -> None:
        """Realtime: take in everything already waiting before deciding about a tick (at most
        DRAIN_MAX messages, so that liveliness and the tick itself are never starved). A tick
        is planned from the newest state of each robot, so the readiness check runs once per
        batch, not once per message: at N = 100 (~300 messages a tick) a per-message check
        made the coordinator fall behind its inbox and never catch up (it then even heard
        run/end seconds late). Lockstep keeps one message per decision: the order of states
        and markers is what parity with `run` rests on."""
        for _ in range(DRAIN_MAX):
            ev = self.next_event(0.0)
            if ev is None:
                return
            if ev[0] == "msg":
                self.isolated(self.on_message, ev[1], ev[2])

    def _wait(self, complete_at: float | None) -> float:
        """How long the loop may wait for its next message (s): briefly while a complete tick
        waits for its nominals; in realtime, no longer than a pending tick's gather deadline (a
        tick that lost some of its states is computed at that deadline, not skipped when the
        next tick's first state wakes us: under 30% loss that was every other tick)."""
        if complete_at is not None:
            return 0.01
        if self.clock.kind == "realtime" and self._ready.wake is not None:
            return min(0.05, max(0.0, self._ready.wake - time.monotonic()) + 1e-3)
        return 0.05

    def realtime_step(self, now: float | None = None) -> int | None:
        """Realtime: one look at the tick (cores.ticks.ready, now: monotonic s, default the
        clock's): computes the team's tick if it is ready. Returns the tick computed, or None."""
        now = time.monotonic() if now is None else now
        dt = self.world.control.dt
        core = self.core
        if core.state_seq.max() <= core.tick:  # no state newer than the last tick: nothing can be due
            self._ready = ticks.Readiness(None, None, self._ready.complete_at, None)
            return None
        self._learn_epoch()
        run_now = None
        if self.epoch is not None:
            run_now = time.time() - self.epoch
            future = core.state_seq >= 0
            ahead_each = core.state_stamp[future] - run_now
            ahead = float(ahead_each.max(initial=0.0))
            if ahead > CLOCK_TOLERANCE:
                self.count("clock_future_states", int((ahead_each > CLOCK_TOLERANCE).sum()))
                if now - self._clock_warned > 5.0:
                    self._clock_warned = now
                    log.warning("coordinator: a state is stamped %.3f s in the future of the run's clock: are the "
                                "hosts' clocks synchronised (chrony, PTP)?", ahead)
            state_age, nominal_age = core.ages_by_stamp(run_now)
            state_age = np.maximum(state_age, 0.0)
        else:
            state_age, nominal_age = core.ages_by_receipt(now, self.started)
        stale_age, missing = core.stale_and_missing(state_age, nominal_age)
        self._ready = ticks.ready(core.state_seq, core.nominal_seq, stale_age == 0, last=core.tick,
                                  final=self.last_tick, now=now, run_time=run_now, first_rx=self.first_rx,
                                  complete_at=self._ready.complete_at, last_compute=self._last_compute,
                                  g=self.gathering)
        k = self._ready.tick
        if k is None:
            return None
        start = time.perf_counter()
        if run_now is not None:
            self.compute(k, run_now, stale_age, missing, plan=core.plan_realtime(run_now, fresh=stale_age == 0))
        else:  # no run clock: the states' ages since receipt, as a margin
            self.compute(k, float(core.state_stamp.max()), stale_age, missing,
                         delay=np.where(stale_age > 0, 0, state_age))
        if time.perf_counter() - start > dt:
            self.count("overruns")
        self._last_compute = now
        return k


def main(world: World, bus: Bus, clock: Clock, policy: Policy | None = None, resume: bool = False,
         announce_after=(), batch_commands: bool = False, shard: ShardRole | None = None, team: bool = False) -> int:
    node = CoordinatorNode(world, bus, clock, policy, resume, batch_commands, shard, team)
    node.announce_after = list(announce_after)
    node.install_signal_handlers()
    return node.run()
