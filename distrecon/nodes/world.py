"""The world process: an engine simulating the robots, behind the world contract.

It publishes `robot/<id>/state` for every robot of the world file each tick and obeys the
commands delivered to it (`robot/<id>/cmd`, or the channel's `aux/robot/<id>/cmd`): the command
gate (cores/world.py) refuses commands of the wrong mode, out of order or expired, and its watchdog
stops a robot whose last valid command is older than `runtime.cmd_timeout` or has expired;
undecodable or invalid messages are refused by the decoder. Every state says which command the
robot is executing (`applied`). After `duration` it publishes `run/end` and exits.

Team messages (protocol/team.py): with `team` (`up --team`) it publishes a tick's states as one
TeamState on `team/state` instead. Whatever `team`, it takes a coordinator's TeamCommands
(`team/cmd`, `team/cmd/<shard>`; not through the channel): each row is judged and counted
exactly as the Command it stands for, arriving alone, in the message's order.

With coordinator shards it also takes the scheduling shard's Schedules (`coord/schedule`): a
command carrying `shard` acts only if that shard owns its robot at its tick (cores/world.py;
`rejected.not_owner` otherwise). In lockstep a sharded command that arrives before its tick's
Schedule waits for it (`schedule_waits`) and counts for the tick once the Schedule lets it act.

With the local safety layer (`[local] enabled`) it also takes each agent's local command
(`robot/<id>/local`, straight from the agent: the robot's own link, never the channel) and applies
it while no coordinator command is in force (cores/world.py); every state then says whether it
acts (`local`).

Clocks:
* lockstep: tick k is at t_k = k dt. The world publishes the states of tick k, then waits for
  the commands of tick k: every robot's (without a channel) or the channel's ChannelTick(down, k)
  (with one: the channel delays and loses commands, so the world applies what has arrived).
  With the local layer it also waits for the local command of tick k of every robot that needs
  one (`needs_local`, from the numbers its state carries) and whose agent is alive, for at most
  LOCAL_WAIT s (a live but stuck agent does not freeze the world: its robot stops on the watchdog).
  It re-publishes the states if the wait is long (0.5 s), so a message lost at start-up cannot
  stall the run. Reproducible, and as fast as the slowest process allows.
* realtime: a fixed-rate loop on the monotonic clock; commands are applied as they are taken
  in (every command waiting at once, the engine integrated up to that instant first); late
  ticks are counted as deadline misses; the command latency (state published to command
  applied) is measured, over the whole run and without its first STARTUP seconds (every process
  pays its first ticks there at once, on the same cores: latency_steady_*). The world owns the
  run's clock: t = 0 at its first tick, announced as RunStart (the wall-clock epoch) before the
  first states and again with every status, so that every process ages states and dates
  commands on the same clock.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections import deque

import numpy as np

from distrecon.engines import make_engine
from distrecon.nodes.base import Clock
from distrecon.nodes.contract import WorldContract
from distrecon.protocol import keys, processes, schemas
from distrecon.stats import p50_p99_ms
from distrecon.transport.bus import Bus
from distrecon.world.model import World

log = logging.getLogger(__name__)

RESUME_SPREAD = 10  # ticks the robots' newest recorded states may lie apart in a resume point
LATENCY_RECENT = 4000  # samples (200 s at 20 Hz) the world's mid-run latency percentiles cover
COMMAND_BATCH = 10_000  # commands a realtime world takes in before it looks at its clock again
STARTUP = 1.0  # s of run time whose ticks latency_steady_* leave out (the start-up: ~4 ticks of 20-100 ms at N = 20)
# A lockstep tick whose answer is late is slow more often than lost: its states go out again after
# the clock's resend_after or RESEND_SLOWER times the last tick's wall time, whichever is longer,
# and each repeat within a tick waits twice as long, up to RESEND_MAX s. Repeating a 1,000-robot
# tick every 0.5 s while its answer took longer multiplied the team's work until it stalled.
RESEND_SLOWER = 3.0
RESEND_MAX = 4.0  # s
LOCAL_WAIT = 2.0  # s of wall time a lockstep tick waits for a live agent's local command (as the channel's AGENT_WAIT)


class WorldNode(WorldContract):
    def __init__(self, world: World, bus: Bus, clock: Clock, require=None, engine=None, resume: bool = False,
                 team: bool = False):
        """team: publish a tick's states as one TeamState (`up --team`, protocol/team.py), not one
        RobotState per robot."""
        # every command is judged and counted (the world contract): none is superseded unread
        super().__init__(world, bus, "world", lockstep=clock.kind == "lockstep")
        self.resume = resume
        self.team = team
        self.first_tick = 0
        self.clock = clock
        self.engine = engine if engine is not None else make_engine(world)
        self.channel = world.runtime.aux == "channel"
        self.require = set(processes.world_waits_for(world) if require is None else require)
        self.dt = world.control.dt
        self.ticks = world.ticks
        self.state_sent_at: dict[int, float] = {}  # realtime: tick -> monotonic publish time
        self.latency: deque = deque(maxlen=100_000)  # s, state published -> command applied
        self.latency_steady: deque = deque(maxlen=100_000)  # the same for the ticks after STARTUP
        self.local = world.local.enabled  # the gate, and the subscriptions commands arrive on: WorldContract's

    # --- messages (taking commands through the gate: WorldContract's) --------------------------
    def actuate(self, i: int, v) -> None:
        """Robot i executes v (2,) from now on (the engine's)."""
        self.engine.apply(i, v)

    def _publish_states(self, k: int, stamp: float) -> None:
        """Every robot's state of tick k: with `team` one TeamState standing for them all
        (`CommandGate.team_state`), else one message each; under `up` the team's states then go
        out as one batch (the transport's: receivers still see one message per robot), which a
        simulator can do and a robot bridge, publishing its own robot's state, does not."""
        if self.team:
            self.publish(keys.team_state(), self.gate.team_state(k, stamp, self.engine.poses, self.engine.velocities))
            self.count("states_published", self.world.n)
            return
        poses, vel = self.engine.poses.tolist(), self.engine.velocities.tolist()
        with self.bus.batch():
            for i in range(self.world.n):
                self._publish_state(i, k, stamp, poses[i], vel[i])
        self.count("states_published", self.world.n)

    def _announce_epoch(self, epoch: float) -> None:
        self.publish(keys.run_start(), schemas.run_start(self._status_seq, epoch, self.ticks, self.dt))

    # --- the loops ----------------------------------------------------------------------------
    def _resume(self) -> bool:
        """A restarted world takes up the run at the newest recorded tick: the robots where
        they were, at rest; that tick's states are published again. With nothing recorded yet
        it starts afresh (the robots never moved); a resume point that is not one tick of the
        whole team (states missing, ticks far apart or past the run) is refused: False, and the
        world exits 1 rather than teleport the robots back to their starts mid-run."""
        states, _ = self.resume_point()
        if not states:
            log.warning("world: the recorder has no state yet; starting afresh")
            return True
        seqs = [m["header"]["seq"] for m in states.values()]
        if len(states) < self.world.n or max(seqs) - min(seqs) > RESUME_SPREAD or max(seqs) > self.ticks:
            log.error("world: cannot resume: the recorder has states of %d of %d robots, ticks %d-%d of %d",
                      len(states), self.world.n, min(seqs), max(seqs), self.ticks)
            return False
        seq = min(seqs)
        self.engine.place(np.array([states[rid]["pose"] for rid in self.world.ids]))
        self.first_tick = seq
        log.warning("world resumed at tick %d", seq)
        self.count("resumed")
        return True

    def run(self) -> int:
        self.announce()
        if self.resume:
            if not self._resume():
                return 1
        elif not self.wait_for(self.require):
            return 0
        log.info("world: %d robots, %s clock, %s, %d ticks of %.3f s", self.world.n, self.clock.kind,
                 "through the channel" if self.channel else "direct", self.ticks, self.dt)
        finished = self._lockstep() if self.clock.kind == "lockstep" else self._realtime()
        if finished:
            stamp = self.ticks * self.dt
            self.publish(keys.run_end(), schemas.run_end(self.ticks, stamp, self.ticks))
        self.publish_status(self.ticks * self.dt, final=True)
        return 0

    def _lockstep(self) -> bool:
        n = self.world.n
        last_tick = 0.0  # s of wall time the previous tick waited for its answer
        for k in range(self.first_tick, self.ticks + 1):
            t = k * self.dt
            self._publish_states(k, t)
            self.publish_status(t)
            if k == self.ticks:
                return True
            got: dict[int, dict] = {}
            closed = False  # the channel's ChannelTick(down, k)
            local = set(np.flatnonzero(self.gate.needs_local(t)).tolist()) if self.local else set()
            sent = begun = time.monotonic()
            resend = max(self.clock.resend_after, min(RESEND_MAX, RESEND_SLOWER * last_tick))
            while not (closed if self.channel else len(got) == n) or self._local_waiting(local, begun):
                if self.stop.is_set():
                    return False
                ev = self.next_event(0.05)
                if ev is not None and ev[0] == "msg":
                    if keys.kind(ev[1])[0] == "tick":
                        marker = self.decode(ev[1], ev[2], schemas.CHANNEL_TICK)
                        closed = closed or (marker is not None and marker["direction"] == "down" and marker["tick"] == k)
                        continue
                    for msg in self._commands(ev[1], ev[2]):  # a TeamCommand's: each as if alone
                        self._lockstep_take(msg, k, t, got, local)
                elif time.monotonic() - sent > resend:
                    log.info("world: tick %d still waits for %s%s; re-publishing its states", k,
                             "the channel" if self.channel else "commands of " + ", ".join(
                                 self.world.ids[i] for i in range(n) if i not in got),
                             "".join(f", the local command of {self.world.ids[i]}" for i in sorted(local)))
                    self.count("states_republished")
                    self._publish_states(k, t)
                    sent = time.monotonic()
                    resend = min(RESEND_MAX, 2 * resend)
            last_tick = time.monotonic() - begun
            commands = self.gate.commands(t)
            self._gate_counters()
            self.engine.step(commands, self.dt)
        return True

    def _lockstep_take(self, msg: dict, k: int, t: float, got: dict[int, dict], local: set[int]) -> None:
        """Lockstep tick k (run time t, s): a decoded command (`_commands`) or Schedule to the gate.
        got: the robots whose command of tick k acted (without a channel), and local: those whose
        local command of tick k is still due, updated."""
        if msg["schema"] == schemas.SCHEDULE:  # the waiting commands of tick k it lets act
            released = self._schedule(msg, t)
            if not self.channel:
                got.update((i, msg) for i in released)
            return
        if msg["schema"] == schemas.LOCAL_COMMAND:
            if msg["tick"] == k and self._offer_local(msg, t) is not None:
                local.discard(self.world.index(msg["header"]["robot"]))
            elif msg["tick"] != k:
                self.count("rejected.local_wrong_tick")
            return
        if self.channel:
            self._offer(msg, t)  # whatever the channel delivers, of any tick
        elif msg["tick"] == k:
            i = self._offer(msg, t)
            if i is not None:
                got[i] = msg
        else:
            self.count("rejected.wrong_tick")

    def _local_waiting(self, local: set[int], begun: float) -> bool:
        """Whether a local command of this tick is still due: from a robot in `local` whose agent
        is alive (a dead agent sends none; its robot then stops on the watchdog), for at most
        LOCAL_WAIT s after the tick began (monotonic `begun`)."""
        if local:
            local.intersection_update(i for i in local if processes.agent_name(self.world.ids[i]) in self.alive)
        if local and time.monotonic() - begun > LOCAL_WAIT:
            log.warning("world: going on without the local command of %s", ", ".join(self.world.ids[i] for i in sorted(local)))
            self.count("local_late_ticks")
            local.clear()
        return bool(local)

    def _realtime(self) -> bool:
        k = self.first_tick
        start = time.monotonic() - k * self.dt  # a resumed world keeps the run's clock going
        epoch = time.time() - (time.monotonic() - start)  # the run's t = 0 on the wall clock
        self.gate.instance = epoch  # commands of another instance of this run are refused
        self._announce_epoch(epoch)
        last_epoch = time.monotonic()
        engine_t = k * self.dt
        next_tick = time.monotonic()
        while k <= self.ticks:
            while True:
                if self.stop.is_set():
                    return False
                wait = next_tick - time.monotonic()
                if wait <= 0:
                    break
                ev = self.next_event(wait)
                batch = []  # the commands waiting now: the engine integrates to this instant once
                while ev is not None and len(batch) < COMMAND_BATCH:
                    if ev[0] == "msg":
                        batch.extend(self._commands(ev[1], ev[2]))  # a TeamCommand's: each as if alone
                    ev = self.next_event(0.0) if len(batch) < COMMAND_BATCH else None
                if not batch:
                    continue
                now = time.monotonic()
                self.engine.advance(now - start - engine_t)
                engine_t = now - start
                for msg in batch:
                    self._realtime_take(msg, engine_t, now)
            now = time.monotonic()
            self.engine.advance(now - start - engine_t)
            engine_t = now - start
            commands = self.gate.commands(engine_t)
            self._gate_counters()
            for i in np.flatnonzero(self.gate.stopped):
                self.engine.apply(int(i), commands[i])
            self._publish_states(k, engine_t)
            self.state_sent_at[k] = time.monotonic()
            self.state_sent_at.pop(k - 200, None)
            if self.status_due():
                self._update_latency_counters(recent=LATENCY_RECENT)
            self.publish_status(engine_t)
            if time.monotonic() - last_epoch >= 1.0:  # for processes that (re)join the run
                self._announce_epoch(epoch)
                last_epoch = time.monotonic()
            k += 1
            next_tick += self.dt
            late = time.monotonic() - next_tick
            if late > 0:  # skip the ticks that are already over, keeping k in step with time
                missed = int(late // self.dt) + 1
                self.count("deadline_misses", missed)
                next_tick += (missed - 1) * self.dt
                k += missed - 1
        self._update_latency_counters()
        return True

    def _realtime_take(self, msg: dict, engine_t: float, now: float) -> None:
        """Realtime: a decoded command (`_commands`) or Schedule taken at run time `engine_t` (s),
        in force at once if it acts; a coordinator command's latency sampled (monotonic `now`)."""
        if msg["schema"] == schemas.SCHEDULE:
            self.take(msg, engine_t)
            return
        if msg["schema"] == schemas.LOCAL_COMMAND:
            i = self._offer_local(msg, engine_t, immediate=True)
            if i is not None and self.gate.stopped[i]:
                self.engine.apply(i, self.gate.current[i])
            return
        i = self._offer(msg, engine_t)
        if i is None:
            return
        self.engine.apply(i, self.gate.current[i])
        sent = self.state_sent_at.get(msg["tick"])
        if sent is not None:
            self.latency.append(now - sent)
            if msg["tick"] * self.dt >= STARTUP:
                self.latency_steady.append(now - sent)

    def _update_latency_counters(self, recent: int | None = None) -> None:
        """latency_p50_ms/p99 (and latency_steady_*, after STARTUP) over the whole run, or mid-run
        over the `recent` newest samples (a percentile of 100 000 costs ~7 ms, paid on the tick
        it is taken)."""
        for name, samples in (("latency", self.latency), ("latency_steady", self.latency_steady)):
            if samples:
                values = samples if recent is None else itertools.islice(reversed(samples), recent)
                p = p50_p99_ms(values)
                self.counters[f"{name}_p50_ms"], self.counters[f"{name}_p99_ms"] = p["p50_ms"], p["p99_ms"]
                self.counters[f"{name}_samples"] = len(samples)


def main(world: World, bus: Bus, clock: Clock, require=None, gui: bool = False, resume: bool = False,
         team: bool = False) -> int:
    engine = make_engine(world, gui=gui)
    try:
        node = WorldNode(world, bus, clock, require, engine=engine, resume=resume, team=team)
        node.install_signal_handlers()
        return node.run()
    finally:
        engine.close()
