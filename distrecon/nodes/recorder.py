"""The recorder process: every message of the run, as received, into DIR/trace.mcap.

Besides the JSON channels it writes the Foxglove scene channels (analysis.scene.SceneDeriver:
frame transforms, a 3D scene, events as log messages), derived from the states and statuses it
records.

Every message is validated and written under its relative key (the invalid ones on /rejected,
with their bytes and the reason; what a key asks of its messages and what the recorder does with
them are worked out once per key, TraceWriter._route and `_role`); the first record is the TraceMeta of the world file, the
faults file and the run's overrides. When the
world's `run/end` arrives the recorder drains what is still in flight (until 1 s passes without
a message, at most 30 s), closes the trace and exits. On SIGINT/SIGTERM it writes what it had
received (at most STOP_DRAIN s) and closes the trace.
Under `up` it takes in a tick's messages in gulps (`--gulp`, Node.next_burst): it waits a moment
after the first message of a quiet inbox, then records everything waiting at once, off the cores
while the loop's critical path runs.
In realtime it serves the run's epoch (t = 0 on its wall clock until a world announces its own
with RunStart, then the world's: robot bridges and restarted processes keep it), and ends a
run of robot bridges at its duration (bridges end only their own participation), and a run whose
world never ended it END_DEADLINE s after its duration.

It serves the resume point of restarted processes (`recorder/last`): each robot's newest state
that the run would accept (valid, and taken by cores.ticks.refusal, the coordinator's rule:
neither a tick nor a stamp beyond what the run's clock allows, nor older than the robot's last
by tick or stamp), and the coordinator's newest valid status (judged likewise). What it records is
everything; what it offers to resume from is never garbage that crossed the wire. A world's
TeamState (protocol/team.py) stands for every robot's state of its tick: the newest it takes
(judged by the same rule, once for the team) is kept as it came, and its rows are made only when
the resume point is asked for, where each robot's newest state of either form stands.
"""

from __future__ import annotations

import logging
import sys
import time
from collections import Counter
from pathlib import Path

from distrecon.analysis.scene import SceneDeriver
from distrecon.cores.ticks import newest_possible, refusal
from distrecon.nodes.base import Clock, Node
from distrecon.protocol import keys, processes, schemas, team
from distrecon.protocol.trace import TRACE_NAME, TraceWriteError, TraceWriter, meta_message
from distrecon.transport.bus import Bus
from distrecon.world.model import World

log = logging.getLogger(__name__)

# s a thread waits for the GIL before the one holding it must let go (Python's default: 5 ms).
# Zenoh's receive threads run our callbacks and need the GIL for each; while the recorder's loop
# works through a backlog, they got it once per 5 ms, ~200 callbacks a second, against ~4,500
# puts a second from the channel in an overloaded run (100 robots at 40 Hz). The channel's
# queue towards the recorder filled, its blocking puts waited 0.35-1.1 s, and the whole loop with
# them (every robot stopped by the world's watchdog; docs/performance.md, issue 33). Realtime only
SWITCH_INTERVAL = 0.0002

# after run/end the recorder drains until DRAIN_QUIET s pass without a message, at most DRAIN_MAX
# s: messages of other senders may arrive after the world's run/end (each link is ordered, the
# links are not), late by as much as a loaded recorder lags (measured: a lockstep parity run
# beside another test lost the channel's last 18 deliveries with 0.3 s / 3 s)
DRAIN_QUIET = 1.0  # s
DRAIN_MAX = 30.0  # s
END_DEADLINE = 30.0  # s after the duration (realtime): the recorder ends a run its world never ended
END_GRACE = 1.0  # s after the duration: the recorder ends a run of robot bridges (its own)
BATCH = 2000  # messages recorded before the loop looks at its clock and status again
STOP_DRAIN = 4.0  # s a stopped recorder spends writing what is still waiting (up waits 5 s after SIGINT)


class RecorderNode(Node):
    def __init__(self, world: World, bus: Bus, out_dir: str | Path, world_text: str, clock: Clock = Clock(),
                 faults_text: str | None = None, overrides: dict | None = None, owns_run: bool = False):
        super().__init__(world, bus, processes.RECORDER)
        self.clock = clock
        self.path = Path(out_dir) / TRACE_NAME
        self.writer = TraceWriter(self.path, world.ids, limits=schemas.Limits.for_world(world),
                                  derive=SceneDeriver(world))  # + the Foxglove scene channels
        self.writer.write("meta", meta_message(world, world_text, faults_text, overrides, clock=str(clock)))
        self.by_kind: Counter[str] = Counter()  # messages recorded by key kind (keys.kind_label)
        self._roles: dict[str, tuple[str, str | None, str | None]] = {}  # key -> what `record` does with it
        self.write_failed: str | None = None
        self.world_announced = False  # a world announced the run's clock: it owns the run, not us
        self.owns_run = owns_run  # a run of robot bridges (up --without world): ours to end
        self.last_states: dict[str, bytes] = {}  # robot -> its newest accepted RobotState, as published
        self.last_seq: dict[str, int] = {}  # robot -> the tick of that state
        self.last_stamp: dict[str, float] = {}  # robot -> its stamp, s
        self.team_state: dict | None = None  # the newest accepted TeamState (decoded): every world robot's state
        self.team_seq = -1  # its tick
        self.team_stamp: float | None = None  # its stamp, s
        self.last_status: bytes | None = None
        self.status_tick = -1  # the tick of the newest valid coordinator status (lockstep's clock)
        self.subscribe("**")
        self.epoch = time.time()  # the run's t = 0 on the wall clock, for robot bridges
        bus.serve(keys.recorder_last(), self._last)
        bus.serve(keys.run_epoch(), self._epoch)

    def _epoch(self) -> bytes:
        import msgpack

        return msgpack.packb({"epoch": self.epoch, "duration": self.world.duration})  # bridges run this long

    def _last(self) -> bytes:
        """What a restarted process resumes from: the newest state of every robot and the
        coordinator's newest status record (payloads as published; a robot's row of the newest
        TeamState as its RobotState, `_team_rows`)."""
        import msgpack

        return msgpack.packb({"states": self._team_rows(dict(self.last_states)), "status": self.last_status},
                             use_bin_type=True)

    def _team_rows(self, states: dict[str, bytes]) -> dict[str, bytes]:
        """states (robot -> its newest RobotState payload) with the newest TeamState's row of
        each world robot (team.state_of, encoded) where it is the robot's newest: a robot
        without a RobotState kept, or whose kept one the row would have followed by the run's
        rule (cores.ticks.refusal, the row judged against it as `_resume_state` judges)."""
        if self.team_state is None:
            return states
        dt, lead = self.world.control.dt, self.world.runtime.state_timeout
        run_time = self._run_time()
        for i, robot in enumerate(self.world.ids):
            seq = self.last_seq.get(robot, -1)
            if seq < 0 or refusal(self.team_seq, self.team_stamp, dt, lead, run_time=run_time, last_seq=seq,
                                  last_stamp=self.last_stamp.get(robot)) is None:
                states[robot] = schemas.encode(team.state_of(self.team_state, i, robot))
        return states

    def record(self, key: str, payload: bytes) -> bool:
        """Write one message, valid or not (the trace keeps what crossed the wire; its reader
        validates); True if it was a valid run/end. A trace that cannot be written (a full
        disk) stops the recorder: `write_failed` says why."""
        try:
            msg = self.writer.write_raw(key, payload)  # None: refused (recorded on /rejected)
        except TraceWriteError as exc:
            self.write_failed = str(exc)
            self.counters["trace_write_failed"] = 1
            log.error("recorder: %s; stopping (the trace is readable up to its last chunk)", exc)
            self.stop.set()
            return False
        role = self._roles.get(key) or self._role(key)
        self.by_kind[role[0]] += 1
        what = role[1]
        if what is None:
            return False
        if what == "state":  # the resume point: valid states only (the run refuses the others)
            if msg is not None:
                self._resume_state(role[2], msg["header"]["seq"], msg["header"]["stamp"], payload)
        elif what == "team_state":  # every robot's: kept whole, made into states when asked (`_team_rows`)
            if msg is not None:
                self._resume_team(msg)
        elif what == "status":
            if msg is not None and self._plausible(msg["tick"], "status") and msg["tick"] >= self.status_tick:
                self.last_status, self.status_tick = payload, msg["tick"]
        elif what == "start":  # the world owns the run's clock: serve its epoch from now on
            msg = self.decode(key, payload, schemas.RUN_START)
            if msg is not None:
                self.epoch, self.world_announced = msg["epoch"], True
        elif what == "end":
            return self.decode(key, payload, schemas.RUN_END) is not None
        return False

    def _role(self, key: str) -> tuple[str, str | None, str | None]:
        """What `record` does with a key's messages, worked out once per key: (its kind for
        counting, keys.kind_label; what it feeds: "state" (a world robot's resume point),
        "team_state" (every robot's), "status", "start", "end" (a delivered one too) or None
        (other deliveries, aux/..., and other kinds feed nothing); the robot)."""
        kind, robot = keys.kind(key)
        what = "end" if kind == "end" else None  # a run/end is judged (by the node's rules) as it comes
        if not key.startswith(keys.AUX + "/"):
            if kind == "state" and robot in self.decoder.robot_ids:
                what = "state"
            elif kind in ("status", "start", "team_state"):
                what = kind
        if len(self._roles) >= keys.KEY_CACHE:  # made-up keys evict the run's
            self._roles.clear()
        role = self._roles[key] = (keys.kind_label(key), what, robot)
        return role

    def _resume_state(self, robot: str, seq: int, stamp: float, payload: bytes) -> None:
        """Keep a valid state of `robot` as its resume point if the run would accept it
        (cores.ticks.refusal, judged by `_run_time`, against the one kept); one refused as
        ahead of the run's clock is counted as resume_refused.state."""
        dt, lead = self.world.control.dt, self.world.runtime.state_timeout
        reason = refusal(seq, stamp, dt, lead, run_time=self._run_time(), last_seq=self.last_seq.get(robot, -1),
                         last_stamp=self.last_stamp.get(robot))
        if reason is None:
            self.last_states[robot], self.last_seq[robot], self.last_stamp[robot] = payload, seq, stamp
        elif reason != "old_state":  # late states are not garbage
            self.count("resume_refused.state")

    def _resume_team(self, msg: dict) -> None:
        """Keep a valid TeamState as every robot's resume point if the run would accept its
        states (`_resume_state`'s rule, judged once: its rows share its tick and stamp, against
        the TeamState kept); one refused as ahead of the run's clock is counted as
        resume_refused.state once per robot, as its per-robot states would be, and so is one
        not of the world's team (team.rows refuses it: team_shape)."""
        n = self.world.n
        if len(msg["pose"]) != n:
            self.count("resume_refused.state", n)
            return
        seq, stamp = msg["header"]["seq"], msg["header"]["stamp"]
        dt, lead = self.world.control.dt, self.world.runtime.state_timeout
        reason = refusal(seq, stamp, dt, lead, run_time=self._run_time(), last_seq=self.team_seq,
                         last_stamp=self.team_stamp)
        if reason is None:
            self.team_state, self.team_seq, self.team_stamp = msg, seq, stamp
        elif reason != "old_state":
            self.count("resume_refused.state", n)

    def _run_time(self) -> float:
        """The run's clock now, s, as the recorder knows it: by its epoch in realtime, the time
        of the tick after the newest status in lockstep."""
        if self.clock.realtime:
            return time.time() - self.epoch
        return (self.status_tick + 1) * self.world.control.dt

    def _plausible(self, tick: int, what: str) -> bool:
        """Whether a tick is one the run's clock allows now (cores.ticks.newest_possible, as the
        coordinator judges states): by the recorder's epoch in realtime, by the tick after the
        newest status in lockstep. A tick beyond is counted as resume_refused.<what>."""
        dt, lead = self.world.control.dt, self.world.runtime.state_timeout
        if tick > newest_possible(dt, lead, run_time=self._run_time()):
            self.count(f"resume_refused.{what}")
            return False
        return True

    def _overdue(self) -> str | None:
        """In realtime, the recorder owns a run of robot bridges (`owns_run`, and no world
        announced itself): it ends it at its duration (+ END_GRACE for the last states in
        flight), reason "duration". A run whose world never ends it is over END_DEADLINE s
        after its duration ("no_world_end"). None while neither is due."""
        if not self.clock.realtime:
            return None
        late = time.time() - (self.epoch + self.world.duration)
        if self.owns_run and not self.world_announced:
            return "duration" if late > END_GRACE else None
        return "no_world_end" if late > END_DEADLINE else None

    def run(self) -> int:
        self.announce()
        end_at = None
        last_msg = time.monotonic()
        try:
            while not self.stop.is_set():
                # under `up`: the rest of a tick's burst, taken in at one wake-up (not once ended)
                ev = self.next_burst(0.05) if end_at is None else self.next_event(0.05)
                batch = 0
                while ev is not None and batch < BATCH:  # what is waiting, then the checks below
                    if ev[0] == "msg":
                        last_msg = time.monotonic()
                        if self.isolated(self.record, ev[1], ev[2]) and end_at is None:
                            end_at = last_msg
                            log.info("recorder: run/end received; draining")
                    batch += 1
                    ev = self.next_event(0.0) if batch < BATCH else None
                now = time.monotonic()
                reason = self._overdue() if end_at is None else None
                if reason is not None:
                    if reason == "no_world_end":
                        log.warning("recorder: no run/end %.0f s after the run's duration; ending it", END_DEADLINE)
                    else:
                        log.info("recorder: the run of robot bridges is over (its duration); ending it")
                    ticks = self.world.ticks
                    self.publish(keys.run_end(), schemas.run_end(0, time.time() - self.epoch, ticks, reason=reason,
                                                                 sender=processes.RECORDER))
                    end_at = last_msg = now
                if end_at is not None and (now - last_msg > DRAIN_QUIET or now - end_at > DRAIN_MAX):
                    break
                self._status(now)
        finally:
            self._write_waiting()
            self.writer.close()
            self._count_recorded()
            self.publish_status(0.0, final=True)
            log.info("recorder: %d messages in %s", self.writer.records - 1, self.path)
        return 1 if self.write_failed else 0

    def _write_waiting(self) -> None:
        """Stopped (a signal, the end): what already arrived is written before the trace is
        closed, for at most STOP_DRAIN s (up's SIGINT grace is longer): a recorder that was
        behind loses nothing it had received. Not after a write failure."""
        deadline = time.monotonic() + STOP_DRAIN
        written = 0
        while self.write_failed is None and time.monotonic() < deadline:
            ev = self.next_event(0.0)
            if ev is None:
                break
            if ev[0] == "msg":
                self.isolated(self.record, ev[1], ev[2])
                written += 1
        if written:
            log.info("recorder: wrote the %d messages still waiting", written)

    def _status(self, now: float) -> None:
        if not self.status_due():
            return
        self._count_recorded()
        self.publish_status(0.0)

    def _count_recorded(self) -> None:
        """The counters of what was recorded (`recorded`, `recorded.<kind>`), kept per message in
        the writer and `by_kind`, set before a status says them."""
        self.counters["recorded"] = self.writer.records - 1  # the meta record is not a message
        for k, v in self.by_kind.items():
            self.counters[f"recorded.{k}"] = v


def main(world: World, bus: Bus, out_dir: str | Path, world_text: str, clock: Clock = Clock(),
         faults_text: str | None = None, overrides: dict | None = None, owns_run: bool = False,
         gulp: float = 0.0) -> int:
    node = RecorderNode(world, bus, out_dir, world_text, clock, faults_text, overrides, owns_run)
    node.gulp = gulp
    node.install_signal_handlers()
    if clock.realtime:  # in lockstep a full queue only slows the run, and the GIL's hand-overs cost the recorder ~10 %
        sys.setswitchinterval(SWITCH_INTERVAL)
    return node.run()
