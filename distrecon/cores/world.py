"""The world's command gate, pure: which commands a world applies, and its watchdog.

A command passes when its mode is the robot's dynamics, it belongs to this run instance (its
`instance`, the run's epoch, is the world's: a coordinator of an earlier or parallel run with the
same id, or one that never learned this run's clock, is refused as `rejected.other_instance`),
it is not older than the last one applied
(commands may arrive reordered or twice), and it is still valid: a command carries the
run time after which it must not act (`valid_until`, the coordinator's promise horizon), and one
that arrives after it is refused (`rejected.expired`). A robot is stopped by the watchdog when
its last valid command was received longer than `runtime.cmd_timeout` ago, or when the command
in force has expired; the stop is counted once per episode. Times are the world's: simulated
seconds in lockstep, the run's clock in realtime.

A command beyond the robot's limits is scaled down to them before it acts (counted as
`commands_limited`): a single integrator's velocity to its speed limit along its direction, a
unicycle's (v, omega) together, the curvature kept, until no wheel rim exceeds
`unicycle.wheel_speed_limit` and its control point (l ahead) moves no faster than its speed limit. The coordinator never asks for more; a buggy or hostile sender
cannot make a robot exceed what it is built for.

`heard(i)` says which command arrived last and when, accepted or not (an expired one too): the
coordinator measures the downlink's delay from it, so a downlink slower than it expected cannot
make every command expire for good. `applied(i)` says what robot i is executing — the tick of the command in force (-1: none,
stopped) and since when — so that every state tells the coordinator which of its commands the
robot ran (it predicts from there, and measures the downlink's delay).

With the local safety layer (`[local]`, control/local.py) the gate keeps a second command per
robot, its agent's (`offer_local`), and applies it only while no coordinator command is in force:
the watchdog stops a robot when neither is. `needs_local` says, from what a state carries, when an
agent must compute local commands (its robot has been commanded once, and its command in force
is older than `local.after` or has lapsed): the agent and the world derive it from the same
numbers, so a lockstep world knows which local commands to wait for. The switches are counted
(`local_takeovers`, `local_handbacks`) and every state says whether the local command acts.

Shards (M > 1 coordinator shards, docs/design.md section 8): the gate keeps the robots' shards
by tick from the scheduling shard's Schedules (`on_schedule`, the newest SCHEDULES_KEPT ticks),
and a command carrying `shard` acts only if that shard owns its robot at the command's tick:
the assignment in force then is the newest Schedule of that tick or before. Otherwise it is
refused, `rejected.not_owner`. A command newer than every Schedule known:
* realtime: judged against the newest assignment known (a following shard goes on with the last
  Schedule while the scheduling shard is gone); with none known yet, refused as
  `rejected.unscheduled` (nobody vouches for it; the robot, never commanded, stays stopped);
* lockstep (`lockstep`): it waits for the Schedule of its tick (`schedule_waits`), per robot and
  shard the newest tick's (a newer tick takes its place, an older one is refused:
  `rejected.superseded`; at most WAITING_PER_ROBOT N in all, `rejected.waiting_full` beyond), and is
  judged when a Schedule of its tick or later comes, at that Schedule's `now` (in lockstep the
  tick's time, as at its arrival): the outcome is the one of the Schedule arriving first, as the
  in-process run (launch/run.py) delivers it, so lockstep `up` and `run` agree.
A sharded command older than every Schedule kept cannot be judged: `rejected.unscheduled`. A
Schedule is refused and counted (its assignment not taken) when its owner list is not one shard
per robot (`rejected.schedule_robots`), names a shard outside 0..m-1 (`rejected.schedule_owner`),
has another m than the Schedules before it (`rejected.schedule_m`), gives a tick already known
another assignment (`rejected.schedule_conflict`: the first stays) or is older than every one
kept (`rejected.schedule_old`) or, in real time, belongs to another run instance than the
world's (`rejected.schedule_instance`, as a command's); an identical repeat counts as
`schedules_repeated`. A command
without `shard` (an unsharded coordinator's, M = 1) is judged as before, Schedules or not; a
world that gets no Schedule counts none of these.

A world asks the gate, never its arrays: `command(i)` (what acts on robot i), `held(i)` (no
coordinator command does), `next_deadline(i)` (when that changes with no message arriving: a
bridge's watchdog fires then, not at its next tick), `watchdog(now)` (the robots whose command it
just changed) and `robot_state(...)` (the state to publish, with applied, heard and local), or
`team_state(...)` (every robot's, as one TeamState: protocol/team.py).
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import Counter

import numpy as np

from distrecon.control.unicycle import limit_wheels
from distrecon.protocol import schemas, team
from distrecon.world.model import World

log = logging.getLogger(__name__)

SCHEDULES_KEPT = 64  # ticks of robots' shards the gate keeps (3.2 s at 20 Hz): a command older is unscheduled
WAITING_PER_ROBOT = 4  # lockstep: sharded commands waiting for their Schedule, at most this many per robot


def needs_local(applied, t: float, after: float) -> bool:
    """Whether a robot whose state says `applied` = (tick of the coordinator's command in force or
    -1, run time it began to act) at run time t (s) needs its agent's local commands: it was
    commanded once (a run's start is the coordinator's) and that command is older than `after` s
    or no longer in force."""
    tick, since = applied
    return since >= 0.0 and (tick < 0 or t - since > after + 1e-9)


class CommandGate:
    def __init__(self, world: World, lockstep: bool = False):
        """lockstep: the world's clock is; then a sharded command newer than every Schedule known
        waits for its own (module docstring), rather than being judged against the newest
        assignment (realtime)."""
        self.world = world
        self.lockstep = lockstep
        n = world.n
        self.modes = [r.dynamics for r in world.robots]
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.current = np.zeros((n, 2))
        self.last_rx = np.full(n, -math.inf)
        self.last_tick = np.full(n, -1)
        self.valid_until = np.full(n, math.inf)
        self.since = np.full(n, -1.0)  # when the command in force began to act
        self.heard_tick, self.heard_at = np.full(n, -1), np.full(n, -1.0)  # the newest command that arrived
        self.stopped = np.ones(n, bool)
        self.local_v = np.zeros((n, 2))  # the agents' local commands (the local layer)
        self.local_until = np.full(n, -math.inf)
        self.local_tick = np.full(n, -1)
        self.on_local = np.zeros(n, bool)  # the local command acts
        self.halted = np.ones(n, bool)  # the watchdog holds the robot: no command acts
        self.instance: float | None = None  # the run's epoch, once the world has one (realtime)
        self.counters: Counter[str] = Counter()
        # shards: tick -> (N,) each robot's shard from the Schedules, their ticks ascending, their m
        self.owners: dict[int, np.ndarray] = {}
        self.owner_ticks: list[int] = []
        self.shards: int | None = None
        # lockstep: (robot, shard) -> [(arrival, command)] waiting for their Schedule, all of one tick
        self.waiting: dict[tuple[int, int], list[tuple[int, dict]]] = {}
        self.n_waiting, self._arrivals = 0, 0

    def offer(self, msg: dict, now: float) -> int | None:
        """A decoded Command/1; returns the robot index if it was accepted, else None (counted)."""
        i = self.index[msg["header"]["robot"]]
        if msg["tick"] > self.heard_tick[i]:  # arrived, whatever becomes of it: the downlink's delay
            self.heard_tick[i], self.heard_at[i] = msg["tick"], now
        if msg["mode"] != self.modes[i]:
            self.counters["rejected.wrong_mode"] += 1
            return None
        if msg["tick"] < self.last_tick[i]:
            self.counters["rejected.reordered"] += 1
            return None
        if self.instance is not None and msg.get("instance") != self.instance:  # none: not ours either
            self.counters["rejected.other_instance"] += 1  # a coordinator of another run with our id
            return None
        valid_until = msg.get("valid_until", math.inf)
        if now > valid_until + 1e-9:
            self.counters["rejected.expired"] += 1
            return None
        shard = msg.get("shard")
        if shard is not None and not self._owns(i, msg, shard):
            return None
        self.current[i] = self.limited(i, msg["v"])
        self.last_rx[i], self.last_tick[i], self.stopped[i] = now, msg["tick"], False
        self.valid_until[i], self.since[i] = valid_until, now
        return i

    # --- shards: who owns a robot at a tick (module docstring) ---------------------------------
    def on_schedule(self, msg: dict, now: float) -> list[int]:
        """A decoded Schedule/1: each robot's shard at its tick (refused and counted if it cannot
        be one, module docstring). Returns the robots whose waiting commands (lockstep) it let act,
        judged at `now` (run time, s), in the order they were accepted."""
        if self.instance is not None and msg.get("instance") != self.instance:  # as a command's (offer)
            self.counters["rejected.schedule_instance"] += 1  # another run's scheduling shard with our id
            return []
        tick, m = int(msg["tick"]), int(msg["m"])
        owner = np.asarray(msg["owner"], dtype=np.int64)
        if owner.shape != (self.world.n,):
            self.counters["rejected.schedule_robots"] += 1
            return []
        if m < 1 or owner.min() < 0 or owner.max() >= m:
            self.counters["rejected.schedule_owner"] += 1
            return []
        if self.shards is not None and m != self.shards:
            self.counters["rejected.schedule_m"] += 1
            return []
        known = self.owners.get(tick)
        if known is not None:
            self.counters["schedules_repeated" if np.array_equal(known, owner) else "rejected.schedule_conflict"] += 1
            return []
        if len(self.owner_ticks) >= SCHEDULES_KEPT and tick < self.owner_ticks[0]:
            self.counters["rejected.schedule_old"] += 1
            return []
        owner.flags.writeable = False
        self.owners[tick], self.shards = owner, m
        bisect.insort(self.owner_ticks, tick)
        while len(self.owner_ticks) > SCHEDULES_KEPT:
            del self.owners[self.owner_ticks.pop(0)]
        self.counters["schedules"] += 1
        return self._release(now)

    def owner_at(self, tick: int) -> np.ndarray | None:
        """(N,) each robot's shard in force at `tick`: the newest Schedule's of that tick or
        before among those kept; None if none is (the tick is older than every one kept)."""
        j = bisect.bisect_right(self.owner_ticks, tick)
        return self.owners[self.owner_ticks[j - 1]] if j else None

    def _owns(self, i: int, msg: dict, shard: int) -> bool:
        """Whether `shard` may command robot i with msg (a Command carrying it): True, or False
        with the command refused or (lockstep) waiting, counted (module docstring)."""
        tick = msg["tick"]
        if self.owner_ticks and tick <= self.owner_ticks[-1]:
            owner = self.owner_at(tick)
        elif self.lockstep:
            key = (i, int(shard))
            held = self.waiting.get(key, [])
            if held and held[0][1]["tick"] > tick:
                self.counters["rejected.superseded"] += 1  # older than this robot and shard's one waiting
                return False
            if self.n_waiting >= WAITING_PER_ROBOT * self.world.n:  # bounded whatever the shards claim
                self.counters["rejected.waiting_full"] += 1
                return False
            if held and held[0][1]["tick"] < tick:
                self.counters["rejected.superseded"] += len(held)
                self.n_waiting -= len(held)
                held = []
            self._arrivals += 1
            self.waiting[key] = held + [(self._arrivals, msg)]  # a repeat of its tick waits beside it
            self.n_waiting += 1
            self.counters["schedule_waits"] += 1
            return False
        else:
            owner = self.owners[self.owner_ticks[-1]] if self.owner_ticks else None
        if owner is None:
            self.counters["rejected.unscheduled"] += 1
            return False
        if int(owner[i]) != shard:
            self.counters["rejected.not_owner"] += 1
            return False
        return True

    def _release(self, now: float) -> list[int]:
        """The waiting commands a Schedule now judges (their tick is at most the newest's), in
        the order they arrived, offered again at `now`: the robots accepted."""
        if not self.waiting:
            return []
        newest = self.owner_ticks[-1]
        due = sorted(item for key, held in self.waiting.items() if held[0][1]["tick"] <= newest for item in held)
        for key in [key for key, held in self.waiting.items() if held[0][1]["tick"] <= newest]:
            self.n_waiting -= len(self.waiting.pop(key))
        accepted = []
        for _, msg in due:
            i = self.offer(msg, now)
            if i is not None:
                accepted.append(i)
        return accepted

    def offer_local(self, msg: dict, now: float, immediate: bool = False) -> int | None:
        """A decoded LocalCommand/1 from robot i's agent; returns i if it was accepted (counted
        otherwise). It acts from the next `commands` while no coordinator command is in force;
        immediate (realtime): at once if none is now (then current[i] is it)."""
        i = self.index[msg["header"]["robot"]]
        if msg["mode"] != self.modes[i]:
            self.counters["rejected.local_wrong_mode"] += 1
            return None
        if msg["tick"] < self.local_tick[i]:
            self.counters["rejected.local_reordered"] += 1
            return None
        if now > msg["valid_until"] + 1e-9:
            self.counters["rejected.local_expired"] += 1
            return None
        self.local_v[i], self.local_until[i], self.local_tick[i] = self.limited(i, msg["v"]), msg["valid_until"], msg["tick"]
        self.counters["local_commands"] += 1
        if immediate and self.stopped[i]:
            self.current[i] = self.local_v[i]
        return i

    def needs_local(self, now: float) -> np.ndarray:
        """(N,) bool: the robots whose agents must send local commands at `now` (`needs_local`,
        on the numbers the robots' states carry)."""
        return np.array([needs_local(self.applied(i), now, self.world.local.after) for i in range(self.world.n)])

    def limited(self, i: int, v) -> np.ndarray:
        """Robot i's command (2,) within its limits (counted when it had to be scaled)."""
        v = np.asarray(v, dtype=float)
        v0, v1 = float(v[0]), float(v[1])  # one robot: floats, not numpy calls
        cap = self.world.robots[i].speed_limit
        if self.modes[i] == "unicycle" and self.world.unicycle is not None:
            u = self.world.unicycle
            o0, o1 = limit_wheels(v0, v1, u.track_width, u.wheel_speed_limit)
            point = math.hypot(o0, u.projection * o1)  # the control point's speed: ||(v, l omega)||
            if point > cap:
                o0, o1 = o0 * (cap / point), o1 * (cap / point)  # the curvature kept
        else:
            norm = math.hypot(v0, v1)
            o0, o1 = (v0 * (cap / norm), v1 * (cap / norm)) if norm > cap else (v0, v1)
        if max(abs(o0 - v0), abs(o1 - v1)) <= 1e-9 * (1.0 + max(abs(v0), abs(v1))):  # within solver tolerance: as sent
            return v.copy()
        self.counters["commands_limited"] += 1
        return np.array((o0, o1))

    def commands(self, now: float) -> np.ndarray:
        """The commands in force at `now`, (N, 2): zero for robots the watchdog stops."""
        timeout = self.world.runtime.cmd_timeout
        late = (now - self.last_rx > timeout + 1e-9) | (now > self.valid_until + 1e-9)
        local = late & (now <= self.local_until + 1e-9)
        for i in np.flatnonzero(late):
            expired = now > self.valid_until[i] + 1e-9
            self.stopped[i] = True
            if local[i]:
                self.current[i] = self.local_v[i]
                if not self.on_local[i]:
                    self.counters["local_takeovers"] += 1
                    log.warning("robot %s on its local layer: last valid command %.3f s ago%s", self.world.ids[i],
                                now - self.last_rx[i], " (expired)" if expired else "")
            else:
                self.current[i] = 0.0
                if not self.halted[i]:
                    self.counters["watchdog_stops"] += 1
                    if expired:
                        self.counters["watchdog_expired"] += 1
                    log.warning("watchdog: robot %s stopped, last valid command %.3f s ago%s", self.world.ids[i],
                                now - self.last_rx[i], " (expired)" if expired else "")
        self.counters["local_handbacks"] += int((self.on_local & ~late).sum())
        self.on_local, self.halted = local, late & ~local
        return self.current.copy()

    def heard(self, i: int) -> tuple[int, float]:
        """(tick of the newest command for robot i that arrived, accepted or not, and when): -1 if none."""
        return int(self.heard_tick[i]), float(self.heard_at[i])

    def applied(self, i: int) -> tuple[int, float]:
        """(tick of robot i's command in force, run time it began to act); (-1, t) when stopped."""
        if self.stopped[i]:
            return -1, float(self.since[i])
        return int(self.last_tick[i]), float(self.since[i])

    # --- what a world asks of the gate (nodes/contract.py: the world node and the bridges) -------
    def command(self, i: int) -> tuple[float, float]:
        """Robot i's command in force, (2,) as floats (m/s, rad/s or m/s, m/s): the coordinator's,
        its agent's local one, or zero (stopped)."""
        return float(self.current[i, 0]), float(self.current[i, 1])

    def held(self, i: int) -> bool:
        """Whether no coordinator command acts on robot i: it is stopped or on its local command."""
        return bool(self.stopped[i])

    def next_deadline(self, i: int) -> float:
        """The run time (s) at which robot i's command in force next changes with no message
        arriving: while a coordinator command acts, the watchdog's (its arrival plus
        `runtime.cmd_timeout`, or its `valid_until` if sooner); while the local command acts, its
        `valid_until`; math.inf when the robot is stopped (only a message moves it). `commands`
        at a time past it (by its 1e-9 s tolerance) makes the change."""
        if not self.stopped[i]:
            return min(float(self.last_rx[i]) + self.world.runtime.cmd_timeout, float(self.valid_until[i]))
        if self.on_local[i]:
            return float(self.local_until[i])
        return math.inf

    def watchdog(self, now: float) -> list[int]:
        """`commands(now)`, and the robots whose command in force it changed: the watchdog stopped
        them, their local command took over, or it lapsed (indices, ascending)."""
        was_stopped, was_local = self.stopped.copy(), self.on_local.copy()
        self.commands(now)
        return np.flatnonzero(self.stopped & (~was_stopped | (was_local != self.on_local))).tolist()

    def robot_state(self, i: int, k: int, stamp: float, pose, twist) -> dict:
        """Robot i's RobotState/1 of tick k at run time `stamp` (s): `pose` (3,) m, m, rad and
        `twist` (3,) m/s, m/s, rad/s as measured, with what the gate says: `applied`, `heard`
        and `local` (docs/world-contract.md)."""
        return schemas.robot_state(self.world.ids[i], k, stamp, pose, twist, self.applied(i), self.heard(i),
                                   bool(self.on_local[i]))

    def team_state(self, k: int, stamp: float, poses, twists) -> dict:
        """Every robot's state of tick k at run time `stamp` (s) as one TeamState/1: `poses` (N, 3)
        m, m, rad and `twists` (N, 3) m/s, m/s, rad/s, world order, with the gate's columns; row i
        of it (`team.rows`) is `robot_state(i, k, stamp, poses[i], twists[i])`."""
        applied = (np.where(self.stopped, -1, self.last_tick), self.since)
        return team.team_state(k, stamp, poses, twists, applied, (self.heard_tick, self.heard_at), self.on_local)
