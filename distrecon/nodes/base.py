"""What every process shares: a bus, an inbox its loop drains, counters, a decoder that never
lets bad input crash the process, a liveliness token, peer tracking and a stop flag.

A node is a loop over events (dora-rs style): transport callbacks only enqueue, the node's own
thread decodes and acts, so node logic is single-threaded and testable over a `MemoryBus`.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections import Counter
from dataclasses import dataclass

from distrecon.protocol import keys, processes, schemas
from distrecon.stopping import stop_on_signals
from distrecon.transport.bus import Bus, Inbox
from distrecon.world.model import CLOCKS, World

log = logging.getLogger(__name__)

STATUS_PERIOD = 1.0  # s of wall time between NodeStatus messages
# kinds of key whose newest message supersedes a waiting one in a realtime consumer of many robots'
# (the coordinator, agents): never commands, which the world judges and counts one by one
LATEST_VALUE = frozenset({"state", "nominal", "exchange", "inventory", "beacon", "team_state", "team_nominal"})
# kinds of key that name the robot whose message it must be (the sender, for mesh keys)


@dataclass(frozen=True)
class Clock:
    """How a process keeps time: lockstep (simulation time, tick by tick, reproducible) or
    realtime (the monotonic clock, fixed rates)."""

    kind: str = "lockstep"  # one of world.model.CLOCKS
    resend_after: float = 0.5  # s of wall time before a lockstep tick's states are re-published

    def __post_init__(self):
        if self.kind not in CLOCKS:
            raise ValueError(f"clock must be one of {', '.join(CLOCKS)}, got {self.kind!r}")

    @property
    def realtime(self) -> bool:
        return self.kind == "realtime"

    def __str__(self) -> str:
        return self.kind


@dataclass(frozen=True)
class RunClock:
    """The run's time as the recorder serves it: t = 0 at `epoch` (UNIX s), and its length
    (s; None: the world file's)."""

    epoch: float
    duration: float | None = None


class Node:
    def __init__(self, world: World, bus: Bus, name: str, latest: frozenset[str] = frozenset()):
        """latest: kinds of key of which only the newest waiting message is kept (`Inbox`): for
        realtime processes, which act on the newest state of each robot."""
        self.world, self.bus, self.name = world, bus, name
        self.inbox = Inbox(latest=latest)
        self.counters: Counter[str] = Counter()
        self.decoder = schemas.Decoder.for_world(world)
        self.stop = threading.Event()
        self.alive: set[str] = set()  # names of processes whose liveliness token is up
        self.run_over = False  # a run/end went by: processes leaving after it is the run ending
        self.announce_after: list[str] = []  # processes to see alive before announcing this one
        self.gulp = 0.0  # s to wait after a quiet inbox's first event (`next_burst`); set by `up` off the loop's path
        self._status_seq = 0
        self._last_handler_log = -math.inf
        self._handler_logged = 0
        self._last_status = -float("inf")
        self._sender = processes.sender_of(name)
        bus.watch(keys.alive("**"), self.inbox.on_liveliness)

    # --- transport ----------------------------------------------------------------------------
    def announce(self) -> None:
        """Declare this process alive (its liveliness tokens), once the processes named in
        `announce_after` are alive (under `up`: the recorder). A peer's token arrives after the
        subscriptions it declared before it, so once this process sees the recorder, nothing it
        publishes is lost to the trace; and since the world starts only when every token is up,
        no process publishes the first tick before the recorder can hear it. The CPU spent so
        far (imports, the session, the node's set-up) is counted as cpu_start_s."""
        self.counters["cpu_start_s"] = time.process_time()  # what cpu_s holds that the run did not cost
        if self.announce_after and not self.wait_for(self.announce_after):
            return  # stopped while waiting
        for name in self.tokens():
            self.bus.token(keys.alive(name))

    def tokens(self) -> list[str]:
        """The liveliness names this process declares."""
        return [self.name]

    def subscribe(self, pattern: str) -> None:
        self.bus.subscribe(pattern, self.inbox.on_message)

    def publish(self, key: str, msg: dict) -> None:
        self.bus.publish(key, schemas.encode(msg))

    def decode(self, key: str, payload: bytes, expect: str) -> dict | None:
        """A validated message, or None (counted as rejected.<reason>, logged at a limited rate).
        Messages on robot/<id>/... keys must come from robot <id> (their header says so)."""
        try:
            kind, robot = keys.kind(key)
            if any(r not in self.decoder.robot_ids for r in keys.robots_in(key)):
                raise schemas.Rejected("unknown_robot", f"{key[:120]}")  # a role is not a robot
            msg = self.decoder.decode(payload, expect)
            if msg["schema"] == schemas.RUN_END and msg["header"]["robot"] not in processes.RUN_OWNERS:
                raise schemas.Rejected("not_owner", f"a RunEnd from {msg['header']['robot'][:64]}")
            if robot is not None and kind in keys.ROBOT_KINDS and msg["header"]["robot"] != robot:
                raise schemas.Rejected("wrong_robot", f"{msg['header']['robot']} on {key[:120]}")
            return msg
        except schemas.Rejected as exc:
            self.refused(exc, key)
            return None

    def refused(self, exc: schemas.Rejected, key: str) -> None:
        """Count a message refused on `key` as rejected.<reason> (logged at a limited rate)."""
        self.decoder.reject(exc, key)
        self.counters[f"rejected.{exc.reason}"] += 1

    def isolated(self, handler, *args):
        """handler(*args) for one message, isolated: an exception it raises is caught, counted
        as handler_error.<type> and logged at a limited rate (with its traceback the first
        time), and the process carries on; returns the handler's result, None if it raised.
        A node's own tick logic is not run through this: it fails loudly."""
        try:
            return handler(*args)
        except Exception as exc:  # noqa: BLE001 - one message must not take the process down
            name = type(exc).__name__
            self.counters[f"handler_error.{name}"] += 1
            now = time.monotonic()
            if now - self._last_handler_log >= 5.0:
                self._last_handler_log = now
                log.error("%s: a message handler failed (%s: %s); the message is dropped (%d so far)", self.name,
                          name, str(exc)[:200], sum(v for k, v in self.counters.items()
                                                   if k.startswith("handler_error.")),
                          exc_info=self._handler_logged < 1)
                self._handler_logged += 1
            return None

    # --- events -------------------------------------------------------------------------------
    def next_event(self, timeout: float | None):
        """The next ("msg", key, payload) or ("alive", name, bool) event, or None on timeout.
        Liveliness events also update `self.alive`."""
        ev = self.inbox.get(timeout)
        if ev is not None and ev[0] == "msg" and ev[1] == keys.run_end():
            self.run_over = True  # from here on, processes leaving is the run's end, not news
        if ev is not None and ev[0] == "alive":
            name = ev[1][len("alive/"):]
            if ev[2]:
                self.alive.add(name)
            else:
                self.alive.discard(name)
                if name != self.name:
                    log.log(logging.INFO if self.run_over else logging.WARNING,
                            "%s: process %s is gone (liveliness lost)", self.name, name)
            ev = ("alive", name, ev[2])
        return ev

    def next_burst(self, timeout: float | None, opens: frozenset[str] | None = None):
        """`next_event`; with a gulp (`gulp` > 0, set by `up` for processes off the loop's path
        on its shared host), when that event is the first of a quiet inbox (and a message on a
        key of a kind in `opens`, keys.kind; None: any event), it is returned after waiting
        `gulp` s (or until stopped) for the rest of the burst, so that the caller takes in all of
        it at one wake-up, after the loop's critical path (world -> coordinator -> world) has had
        the cores. A process woken once per message of a tick's burst takes the cores that path
        needs and pays for every wake-up (docs/performance.md). An inbox with events waiting is
        not waited on: a process that is behind catches up at full speed."""
        quiet = self.gulp > 0 and self.inbox.empty()
        ev = self.next_event(timeout)
        if ev is not None and quiet and (opens is None or (ev[0] == "msg" and keys.kind(ev[1])[0] in opens)):
            self.stop.wait(self.gulp)
        return ev

    def wait_for(self, names, on_message=None, timeout: float | None = None) -> bool:
        """Wait until every process in `names` is alive (True), stop is set or timeout (False).
        Messages that arrive meanwhile go to on_message(key, payload)."""
        names = set(names)
        deadline = None if timeout is None else time.monotonic() + timeout
        last_log = time.monotonic()
        while not names <= self.alive:
            if self.stop.is_set() or (deadline is not None and time.monotonic() > deadline):
                return False
            if time.monotonic() - last_log > 5.0:
                log.info("%s: waiting for %s", self.name, ", ".join(sorted(names - self.alive)))
                last_log = time.monotonic()
            ev = self.next_event(0.1)
            if ev is not None and ev[0] == "msg" and on_message is not None:
                self.isolated(on_message, ev[1], ev[2])
        return True

    def run_clock(self) -> RunClock | None:
        """The run's clock from the recorder: waits until the recorder is alive and answers
        (None if stop is set first). Messages that arrive meanwhile are dropped: there is no
        run time to put them in yet."""
        while self.wait_for([processes.RECORDER]):
            clock = self.run_clock_once()
            if clock is not None:
                return clock
            self.next_event(0.5)  # a recorder that is alive but silent: ask again shortly
        return None

    def run_clock_once(self, timeout: float = 2.0) -> RunClock | None:
        """One query of the recorder's epoch (and the run's duration); None if no valid answer."""
        import msgpack

        for payload in self.bus.query(keys.run_epoch(), timeout=timeout):
            try:
                reply = msgpack.unpackb(payload, raw=False)
                epoch, duration = float(reply["epoch"]), reply.get("duration")
                duration = None if duration is None else float(duration)
            except Exception:  # noqa: BLE001 - a garbage reply is refused like any message
                self.count("rejected.malformed")
                continue
            if math.isfinite(epoch) and epoch > 0 and (duration is None or 0 < duration < math.inf):
                return RunClock(epoch, duration)
            self.count("rejected.bad_epoch")
        return None

    def resume_point(self, timeout: float = 10.0) -> tuple[dict, dict | None]:
        """Ask the recorder where the run is: ({robot: RobotState}, CoordStatus or None).
        Invalid parts are refused like any message; an empty answer means a fresh start."""
        import msgpack

        deadline = time.monotonic() + timeout
        while True:
            replies = self.bus.query(keys.recorder_last(), timeout=2.0)
            if replies or time.monotonic() > deadline:
                break
        if not replies:
            log.warning("%s: no recorder answered; starting afresh", self.name)
            return {}, None
        try:
            last = msgpack.unpackb(replies[0], raw=False)
        except Exception:  # a garbage reply: refuse it as any message
            self.count("rejected.malformed")
            return {}, None
        states = {}
        for rid, payload in (last.get("states") or {}).items():
            msg = self.decode(keys.state(rid), payload, schemas.ROBOT_STATE) if isinstance(payload, bytes) else None
            if msg is not None:
                states[rid] = msg
        status = last.get("status")
        status = self.decode(keys.status(), status, schemas.COORD_STATUS) if isinstance(status, bytes) else None
        return states, status

    # --- status -------------------------------------------------------------------------------
    def count(self, what: str, n: int = 1) -> None:
        self.counters[what] += n

    def status_due(self) -> bool:
        return time.monotonic() - self._last_status >= STATUS_PERIOD

    def publish_status(self, stamp: float, final: bool = False, force: bool = False) -> None:
        now = time.monotonic()
        if not (final or force) and now - self._last_status < STATUS_PERIOD:
            return
        self._last_status = now
        self._status_seq += 1
        self.counters["cpu_s"] = time.process_time()  # where a run's CPU goes (metrics.json: nodes)
        for kind, n in self.inbox.dropped_counts().items():  # what a bounded inbox had to drop
            self.counters[f"inbox_dropped.{kind}"] = n
        for kind, n in self.inbox.superseded_counts().items():  # realtime: stale before they were read
            self.counters[f"inbox_superseded.{kind}"] = n
        for reason, n in list(self.bus.rejected.items()):  # batches the transport refused
            self.counters[f"rejected.{reason}"] = n
        self.publish(keys.node_status(self.name),
                     schemas.node_status(self._sender, self.name, self._status_seq, stamp, self.counters, final))

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM set the stop flag: the loop ends, the session is closed, exit 0.
        Set from a thread of its own, never in a signal handler (distrecon.stopping: a handler
        that takes the event's lock can deadlock on a second signal)."""
        stop_on_signals(self.stop, lambda signum: log.info("%s: %s received, stopping", self.name,
                                                            signal.Signals(signum).name))
