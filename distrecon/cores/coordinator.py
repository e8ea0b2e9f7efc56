"""The coordinator, pure: what it knows of every robot, and one control tick.

It keeps the newest valid state, nominal and exchange report of every robot (with the stamp and
the local receipt time of each) and, once per tick, runs `Controller.step` and returns the
commands and the status record to publish (the status last: the channel takes it as the end of
the coordinator's tick).

Staleness: a state is as old as the run's time since its stamp (simulated time in lockstep, the
run's clock in realtime; without a known run clock, the time since it was received here). A
robot whose state is older than `runtime.state_timeout` is stale; a nominal that old (or never
heard of) counts as missing and is taken as zero velocity.

Delay (a CBF on stale positions is not safe: with 200 ms each way and no compensation, robots
collided). A state describes the robot when it was taken, and the command computed now acts
only once the downlink has carried it; meanwhile the robot runs the commands already sent. The
QP plans from where the robot will be when the new command acts:

* lockstep (`predict`): a state a ticks old, the downlink taken to be as slow as the uplink: the
  state advanced through the commands of ticks s - a ... k - 1 with the exact kinematic model.
* realtime (`plan_realtime`): each state says which command the robot was executing (its tick)
  and since when, so the downlink delay of each robot is measured (median d_i, jitter J_i = max -
  median over the last DOWN_WINDOW commands). The state is advanced from its stamp through the
  command in force and every later one, each acting from its send time + d_i (or until its
  validity ends), to now + d_i. What prediction cannot know widens that robot's share of every
  safety radius by margin_i = v_i (J_i + delay_margin) + model_error H_i, H_i = now + d_i - stamp
  the prediction horizon (never capped: a pair inside it gets a recovery row). Where that would
  exceed runtime.margin_budget (default R_s), the uncertainty is too large for the margin: the
  robot is slowed, its speed term scaled by s_i so that the margin fits the budget (s_i at least
  MIN_SPEED_SCALE). Each command is valid until now + d_i + J_i + cmd_timeout: a world does not
  apply it later.

With `hold.release = "exchange"`, a connected edge is released once both of its agents have
reported, since it connected, that they are in sync with each other.

Shards (`shard`: a cores.sharding.ShardRole, M > 1): the core still knows every robot, but
commands only its own. The scheduling shard decides a tick first (`decide`: the schedule and
the partition, control.shards, from the poses it plans from) and publishes the Schedule; every
other shard takes it (`follow`). `step` then solves the shard's robots (exactly among
themselves, with a share of every row across the cut) and returns their commands, plans and
the shard's status on coord/shard/<i>/status (cores.sharding.merge_statuses makes the team's).
Robots whose shard is gone (`uncommanded`) are planned around as stale: nobody commands them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from distrecon.control import shards
from distrecon.control.controller import Controller, EdgeReport
from distrecon.control.scheduler import ACTIVE
from distrecon.control.unicycle import advance_team, control_points
from distrecon.cores.sharding import ShardRole
from distrecon.protocol import keys, schemas, team
from distrecon.protocol.processes import COORDINATOR
from distrecon.stats import RollingWindows
from distrecon.world.model import World
from distrecon.world.policy import Policy


DOWN_WINDOW = 64  # commands whose measured downlink delay estimates d_i and J_i
MIN_SPEED_SCALE = 0.2  # a robot is slowed to no less than this fraction of its limits
KEPT_TICKS = 400  # commands remembered for prediction and delay measurement
PLAN_PERIOD = 1.0  # s between repeats of an unchanged plan (the local layer: a lost one is said again)
LINK_PRIOR = 16  # samples of the nominal uplink delay each robot's link-age window starts with (of DOWN_WINDOW)


@dataclass
class Plan:
    """What the realtime coordinator plans a tick from: poses (N, 3) predicted to when the
    commands act; margin (N,) m; speed_scale (N,); valid_until (N,) run time s; horizon and
    downlink delay (N,) s."""

    poses: np.ndarray
    margin: np.ndarray
    speed_scale: np.ndarray
    valid_until: np.ndarray
    horizon: np.ndarray
    down: np.ndarray


class CoordinatorCore:
    def __init__(self, world: World, policy: Policy | None = None, shard: ShardRole | None = None,
                 team_commands: bool = False):
        """team_commands: a tick's commands as one TeamCommand (protocol/team.py) instead of one
        Command per robot."""
        self.world = world
        self.team_commands = team_commands
        self.shard = shard if shard is not None and shard.m > 1 else None  # M = 1: today's coordinator
        self.policy = policy or world.reconnection.policy
        self.ctrl = Controller(world, self.policy)
        n = world.n
        self._plan_sent: dict[int, tuple] = {}  # robot -> (its active edges as sent, when)
        self.index = {rid: i for i, rid in enumerate(world.ids)}
        self.modes = [r.dynamics for r in world.robots]
        self.poses = np.array([r.start for r in world.robots], dtype=float).reshape(n, 3)
        self.state_seq = np.full(n, -1)
        self.state_stamp = np.zeros(n)
        self.state_rx = np.full(n, -math.inf)
        self.u_nom = np.zeros((n, 2))
        self.nominal_seq = np.full(n, -1)
        self.nominal_stamp = np.full(n, -math.inf)
        self.nominal_rx = np.full(n, -math.inf)
        self.reports: dict[tuple[int, int], tuple[float, bool]] = {}  # (reporter, peer) -> (stamp, in sync)
        self.tick = -1
        self.answer: list[tuple[str, dict]] = []
        self.sent: dict[int, np.ndarray] = {}  # tick -> the commands published then, (N, 2)
        self.sent_stamp: dict[int, float] = {}  # tick -> when (the run's time, s)
        self.sent_valid: dict[int, np.ndarray] = {}  # tick -> valid until (N,), s
        self.applied = np.full(n, -2)  # per robot, the tick its last state says was in force (-1 none, -2 unsaid)
        self.down = RollingWindows(n, DOWN_WINDOW)  # measured downlink delays, s
        self._down_seen = np.full(n, -1)  # the last command whose delay was measured, per robot
        self.is_unicycle = np.array(world.unicycle_mask)
        self.moving_until = np.full(n, -math.inf)  # when the newest moving command sent to each robot expires
        self.link_age = RollingWindows(n, DOWN_WINDOW)  # each new state's age at first use, s
        # the age a state of a healthy link has: the world's nominal uplink delay (the channel's
        # configured latency; 0 without a modelled channel), the prior of `usual_link_age`
        self.link_prior = world.channel.uplink.latency if world.runtime.aux == "channel" else 0.0
        self._seed_link_age()
        self.lost = np.zeros(n, bool)  # stale for longer than reconnection.lost_after (stale_and_missing)
        self._aged_seq = np.full(n, -1)
        self.instance: float | None = None  # the run's epoch its commands belong to (realtime, once known)
        self.uncommanded = np.zeros(n, bool)  # robots whose shard is gone: nobody commands them
        self.decided: tuple[int, list] | None = None  # (tick, events) of the schedule in force
        self.part = None  # the scheduling shard's partition (control.shards.Partition)
        self.owner = np.zeros(n, np.int64)  # each robot's shard at the tick decided
        if self.shard is not None:
            self.part = shards.partition(control_points(self.poses, self.ctrl.l_robot)[:, :2], self.shard.m)
            self.owner = np.asarray(self.part.owner)

    # --- inputs: each returns False for a message too old to use ------------------------------
    def on_state(self, msg: dict, received: float, judged: bool = False) -> bool:
        """Take a robot's state unless it is older than the last (False). judged: the caller
        has asked cores.ticks.refusal, which may set aside a last state the clock shows was
        implausible, so the state is taken as it is."""
        i = self.index[msg["header"]["robot"]]
        if not judged and msg["header"]["seq"] < self.state_seq[i]:
            return False
        self.poses[i] = msg["pose"]
        self.state_seq[i], self.state_stamp[i], self.state_rx[i] = msg["header"]["seq"], msg["header"]["stamp"], received
        applied = msg.get("applied")
        self.applied[i] = -2 if applied is None else applied[0]
        # the downlink's delay: send -> arrival of the newest command that arrived (accepted, or
        # expired: a downlink slower than expected must still be measured), else send -> act
        heard = msg.get("heard") or applied
        if heard is not None and heard[0] >= 0 and heard[0] != self._down_seen[i] and heard[0] in self.sent_stamp:
            self.down.push(i, max(0.0, heard[1] - self.sent_stamp[heard[0]]))
            self._down_seen[i] = heard[0]
        return True

    def on_states(self, taken: np.ndarray, seq: int, stamp: float, poses: np.ndarray, applied: np.ndarray,
                  heard: np.ndarray, received: float) -> None:
        """The states of one tick at once (a TeamState, protocol/team.py), as `on_state` takes
        each, for the robots `taken` (M,) indices the caller judged (cores.ticks.refusal):
        tick seq, stamp s; poses (N, 3); applied, heard (N, 2) [tick, run time s] of every robot."""
        self.poses[taken] = poses[taken]
        self.state_seq[taken], self.state_stamp[taken], self.state_rx[taken] = seq, stamp, received
        self.applied[taken] = applied[taken, 0]
        h = heard[taken, 0].astype(np.int64)  # a team state always says what was heard (tick -1: nothing)
        new = (h >= 0) & (h != self._down_seen[taken])
        for tick in np.unique(h[new]).tolist():
            sent = self.sent_stamp.get(tick)
            if sent is not None:
                mine = new & (h == tick)
                who = taken[mine]
                self.down.push_many(who, np.maximum(0.0, heard[who, 1] - sent))
                self._down_seen[who] = tick

    def on_nominal(self, msg: dict, received: float) -> bool:
        i = self.index[msg["header"]["robot"]]
        if msg["header"]["seq"] < self.nominal_seq[i]:
            return False
        self.u_nom[i] = msg["u"]
        self.nominal_seq[i], self.nominal_stamp[i], self.nominal_rx[i] = (msg["header"]["seq"], msg["header"]["stamp"],
                                                                           received)
        return True

    def on_nominals(self, robots: np.ndarray, seqs: np.ndarray, stamps: np.ndarray, u: np.ndarray,
                    received: float) -> None:
        """Nominals of several robots at once (a TeamNominal), as `on_nominal` takes each:
        robots (K,) distinct indices, seqs (K,), stamps (K,) s, u (K, 2); one older than the
        robot's last is left out."""
        newer = seqs >= self.nominal_seq[robots]
        i = robots[newer]
        self.u_nom[i] = u[newer]
        self.nominal_seq[i], self.nominal_stamp[i], self.nominal_rx[i] = seqs[newer], stamps[newer], received

    def on_exchange(self, msg: dict) -> None:
        i = self.index[msg["header"]["robot"]]
        stamp = msg["header"]["stamp"]
        for p in msg["peers"]:
            j = self.index.get(p["peer"])
            if j is not None and stamp >= self.reports.get((i, j), (-math.inf, False))[0]:
                self.reports[(i, j)] = (stamp, p["in_sync"])

    # --- ages ---------------------------------------------------------------------------------
    def ages_by_stamp(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(state age, nominal age) in simulated seconds at time t (lockstep through a channel)."""
        return np.where(self.state_seq >= 0, t - self.state_stamp, t), t - self.nominal_stamp

    def ages_by_receipt(self, now: float, started: float) -> tuple[np.ndarray, np.ndarray]:
        """(state age, nominal age) in local seconds since receipt (realtime)."""
        state = np.where(np.isfinite(self.state_rx), now - self.state_rx, now - started)
        return state, now - self.nominal_rx

    # --- one tick -----------------------------------------------------------------------------
    def released(self) -> np.ndarray:
        """(E,) bool: both agents' latest reports about each other, made since the edge
        connected, say they are in sync."""
        out = np.zeros(len(self.ctrl.scheduler.edges), bool)
        for k, e in enumerate(self.ctrl.scheduler.edges):
            if e.connected_at is None:
                continue
            a, b = e.edge
            ra, rb = self.reports.get((a, b)), self.reports.get((b, a))
            out[k] = bool(ra and rb and ra[1] and rb[1] and min(ra[0], rb[0]) >= e.connected_at - 1e-9)
        return out

    def predict(self, k: int) -> np.ndarray:
        """Poses (N, 3) when tick k's commands will act: each robot's last state advanced through
        the commands sent at ticks s - a ... k - 1, a = k - s its age in ticks (lockstep)."""
        poses = self.poses.copy()
        s = self.state_seq
        live = (s >= 0) & (s < k)
        if not live.any():
            return poses
        first = np.where(live, 2 * s - k, k)  # s - a
        for tick in range(int(first[live].min()), k):
            cmd = self.sent.get(tick)
            move = live & (first <= tick)
            if cmd is not None and move.any():
                poses[move] = advance_team(poses[move], cmd[move], self.world.control.dt, self.is_unicycle[move])[0]
        return poses

    def new_clock(self) -> None:
        """The run's clock changed (a world resumed with a new epoch): commands, delays and link
        ages measured on the old one are forgotten (a robot may still move on the old commands:
        it keeps moving_until)."""
        self.sent.clear(), self.sent_stamp.clear(), self.sent_valid.clear()
        self.down.clear(), self.link_age.clear()
        self._seed_link_age()
        self._down_seen[:] = -1

    def _seed_link_age(self) -> None:
        """LINK_PRIOR samples of the nominal uplink delay in every robot's link-age window."""
        every = np.arange(self.world.n)
        for _ in range(LINK_PRIOR):
            self.link_age.push_many(every, np.full(self.world.n, self.link_prior))

    def usual_link_age(self) -> np.ndarray:
        """(N,) s: the age a robot's new states usually have when first used, the allowance of
        `stale_and_missing` beyond runtime.state_timeout (a 500 ms link is slow, not silent).

        The median of the last DOWN_WINDOW ages, its window seeded with LINK_PRIOR samples of
        the world's nominal uplink delay (link_prior), and at most link_prior + state_timeout.
        Why both: a median over its first few samples is whatever they were, and the first
        states after a backlog are seconds old; taken as the link's usual age, they made the
        robot fresh for as long as its states stayed that old. The prior means a link has to be
        slow for more than LINK_PRIOR states (about a second at 20 Hz; with the inbox keeping
        only the newest state, a burst is a few samples) before its slowness is normal; the
        bound means no learning, however long, makes a state older than the nominal delay +
        2 state_timeout fresh: a delay beyond what the world file says its links have, by more
        than a state timeout, is the link failing, and the robot is planned around (its disc
        grown) instead of predicted over seconds."""
        timeout = self.world.runtime.state_timeout
        return np.minimum(self.link_age.median(np.full(self.world.n, self.link_prior)), self.link_prior + timeout)

    def downlink(self, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d, J) per robot, s: the median measured downlink delay and its jitter (max - median);
        where nothing was measured yet, d = fallback (the uplink's age: symmetric links) and
        J = d / 2."""
        fallback = np.asarray(fallback, dtype=float)
        d = self.down.median(fallback)
        return d, np.where(self.down.has(), self.down.maximum(fallback) - d, fallback / 2)

    def plan_realtime(self, now: float, fresh: np.ndarray | None = None) -> Plan:
        """The poses, margins, speed scales and command validity of a realtime tick at the run's
        time `now` (s); see the module docstring. fresh: (N,) bool, the robots to predict (a
        stale robot stays at its last state: its disc grows instead)."""
        rt = self.world.runtime
        known = self.state_seq >= 0
        age = np.where(known, np.maximum(0.0, now - self.state_stamp), 0.0)
        down, jitter = self.downlink(age)
        target = now + down
        poses = self.predict_until(target, down, known if fresh is None else known & fresh)
        # a state stamped ahead of the run's clock (a host's clock ahead) predicts from now: never a
        # negative horizon (it made the margin negative, and the controller refused the tick)
        horizon = np.where(known, np.maximum(target - self.state_stamp, 0.0), 0.0)
        moving = self.ctrl.vmax * (jitter + rt.delay_margin)  # m the robot's speed makes uncertain
        model = rt.model_error * horizon
        budget = self.world.safety.radius if rt.margin_budget is None else rt.margin_budget
        scale = np.clip((budget - model) / np.maximum(moving, 1e-9), MIN_SPEED_SCALE, 1.0)
        margin = scale * moving + model
        return Plan(poses, margin, scale, now + down + jitter + rt.cmd_timeout, horizon, down)

    def predict_until(self, target: np.ndarray, down: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """Poses (N, 3) at run times target (N,): each robot's last state advanced from its stamp
        through the command it was executing (as its state says, or the last one that should
        have arrived by then) and every later command, command j acting from its send time +
        down_i until the next one acts or its validity ends (then the robot stands). which: (N,)
        bool, the robots to predict (default every robot heard of); the others keep their state."""
        n = self.world.n
        poses = self.poses.copy()
        known = (self.state_seq >= 0) if which is None else (np.asarray(which, bool) & (self.state_seq >= 0))
        ticks = sorted(self.sent)
        if not ticks or not known.any():
            return poses
        stamps = np.array([self.sent_stamp[k] for k in ticks])
        position = {k: j for j, k in enumerate(ticks)}
        t_cur = self.state_stamp.copy()
        first = np.empty(n, dtype=np.int64)  # index of the command in force at the state
        for i in range(n):
            a = int(self.applied[i])
            if a >= 0 and a in position:
                first[i] = position[a]
            else:  # stopped (-1: none acting), or not said: what should have arrived by the stamp
                first[i] = int(np.searchsorted(stamps + down[i], t_cur[i], side="right")) - 1
        cur = np.zeros((n, 2))
        until = np.full(n, np.inf)
        running = known & (first >= 0) & (self.applied != -1)
        for i in np.flatnonzero(running):
            cur[i], until[i] = self.sent[ticks[first[i]]][i], self.sent_valid[ticks[first[i]]][i]

        def advance(mask: np.ndarray, t_end: np.ndarray) -> None:
            moving = np.clip(np.minimum(t_end, until) - t_cur, 0.0, None)
            if mask.any():
                poses[mask] = advance_team(poses[mask], cur[mask], moving[mask], self.is_unicycle[mask])[0]
            t_cur[mask] = np.maximum(t_cur[mask], t_end[mask])

        if not known.any():
            return poses
        for j in range(max(0, int(first[known].min()) + 1), len(ticks)):
            arrive = np.maximum(stamps[j] + down, t_cur)
            act = known & (j > first) & (arrive < target)
            if act.any():
                advance(act, arrive)
                cur[act], until[act] = self.sent[ticks[j]][act], self.sent_valid[ticks[j]][act]
        advance(known, target)
        return poses

    def step(self, k: int, t: float, stale_age: np.ndarray, missing: np.ndarray,
             poses: np.ndarray | None = None, delay: np.ndarray | None = None,
             plan: Plan | None = None) -> list[tuple[str, dict]]:
        """Tick k at time t (s). stale_age: (N,) s (0 for fresh robots); missing: (N,) bool,
        nominals taken as zero; poses: (N, 3) to plan from (default the last states; see
        `predict`); delay: (N,) s of loop delay not accounted for by the poses, for the safety
        margins (runtime.delay_margin is added); plan: a realtime tick's `plan_realtime` (its
        poses, margins, speed scales and validity; then poses and delay are not given).
        Returns the commands and the status, in publishing order."""
        n = self.world.n
        u_nom = np.where(missing[:, None], 0.0, self.u_nom)
        released = self.released() if self.world.reconnection.hold.release == "exchange" else None
        fresh = stale_age == 0  # a stale robot's growth already counts its age
        prediction = None
        if plan is not None:
            poses, margin, scale = plan.poses, np.where(fresh, plan.margin, 0.0), np.where(fresh, plan.speed_scale, 1.0)
            valid_until, delay = plan.valid_until, np.zeros(n)
            prediction = {"horizon_max": float(plan.horizon[fresh].max(initial=0.0)),
                          "margin_max": float(margin.max(initial=0.0)),
                          "slowed": [self.world.ids[i] for i in np.flatnonzero(scale < 1.0)],
                          "down_ms": [round(float(d) * 1e3, 3) for d in plan.down]}
        else:
            margin, scale = None, None
            delay = np.where(fresh, (np.zeros(n) if delay is None else np.asarray(delay, float))
                             + self.world.runtime.delay_margin, 0.0)
            age = np.maximum(0.0, t - self.state_stamp) * (self.state_seq >= 0)
            valid_until = t + age + self.world.runtime.cmd_timeout
        # a stale robot is planned around at its last state (its disc grows from there), not where
        # a prediction through commands it may never have received would put it
        poses = self.poses if poses is None else np.where(fresh[:, None], poses, self.poses)
        sharded = {}
        if self.shard is not None:
            decided = self.decided[1] if self.decided is not None and self.decided[0] == k else None
            sharded = dict(decided=[] if decided is None and not self.shard.scheduling else decided,
                           owner=self.owner, shard=self.shard.index, split=self.shard.split)
        step = self.ctrl.step(t, poses, u_nom, stale_age, released=released, delay=delay, margin=margin,
                              speed_scale=scale, lost=self.lost, **sharded)
        self.sent[k], self.sent_stamp[k], self.sent_valid[k] = step.commands.copy(), float(t), valid_until
        moves = np.any(step.commands != 0.0, axis=1)
        self.moving_until[moves] = np.maximum(self.moving_until[moves], valid_until[moves])
        for old in [tick for tick in self.sent if tick <= k - KEPT_TICKS]:
            del self.sent[old], self.sent_stamp[old], self.sent_valid[old]
        out = []
        commands, valid = step.commands.tolist(), valid_until.tolist()  # floats in one call, not 3 N
        ids = self.world.ids
        mine = range(self.world.n) if self.shard is None else step.shard["robots"].tolist()
        index = None if self.shard is None else self.shard.index
        if self.team_commands:
            robots = list(mine)
            out.append((keys.team_cmd(index), team.team_command(
                COORDINATOR, k, t, robots, [self.modes[i] for i in robots], step.commands[robots],
                valid_until[robots], instance=self.instance, shard=index)))
        else:
            for i in mine:
                out.append((keys.cmd(ids[i]), schemas.command(ids[i], k, t, self.modes[i], commands[i], k,
                                                              valid_until=valid[i], instance=self.instance, shard=index)))
        if self.world.local.enabled:
            out.extend(self.plans(k, t, poses, None if self.shard is None else set(mine)))
        record = None if self.shard is None else {
            "index": index, "m": self.shard.m, "robots": [ids[i] for i in mine], "cut": step.shard["cut"],
            "share_slack": step.shard["share_slack"]}
        out.append((keys.status() if self.shard is None else keys.shard_status(index), schemas.coord_status(
            k, t, k, str(self.policy), self.ctrl.scheduler.window, u_nom, step, ids,
            stale=np.flatnonzero(stale_age > 0).tolist(), missing_nominal=np.flatnonzero(missing).tolist(),
            prediction=prediction, shard=record)))
        self.tick, self.answer, self.last_step = k, out, step
        return out

    def plans(self, k: int, t: float, poses: np.ndarray, robots: set[int] | None = None) -> list[tuple[str, dict]]:
        """The Plan messages of tick k (the local layer): robot i's active reconnections, with
        each partner's control point as planned from (poses (N, 3)), sent when they change and
        once every PLAN_PERIOD s while there are any; robots: only these (a shard's; None: all)."""
        points = control_points(np.asarray(poses, dtype=float), self.ctrl.l_robot)
        active: dict[int, list] = {i: [] for i in range(self.world.n)}
        for e in self.ctrl.scheduler.edges:
            if e.state == ACTIVE and e.tau is not None and e.tp is not None:
                a, b = e.edge
                active[a].append((b, e.tau, e.tp))
                active[b].append((a, e.tau, e.tp))
        out = []
        ids = self.world.ids
        for i, edges in active.items():
            if robots is not None and i not in robots:
                continue
            key = tuple(sorted((j, tau) for j, tau, _ in edges))
            last = self._plan_sent.get(i)
            if last is not None and last[0] == key and (not key or t - last[1] < PLAN_PERIOD - 1e-9):
                continue
            if last is None and not key:
                continue  # nothing to say yet
            self._plan_sent[i] = (key, t)
            out.append((keys.plan(ids[i]), schemas.plan(ids[i], k, t, [(ids[j], tau, tp, points[j])
                                                                        for j, tau, tp in edges])))
        return out

    # --- shards -------------------------------------------------------------------------------
    def decide(self, k: int, t: float, stale_age: np.ndarray, missing: np.ndarray,
               poses: np.ndarray | None = None) -> tuple[str, dict]:
        """The scheduling shard's decisions of tick k at time t (s), taken before any shard
        solves: the partition updated from the control points planned from (poses (N, 3),
        default the last states; hysteresis, control.shards.update) and the scheduler advanced
        (`Controller.decide`, with step's inputs). Returns the Schedule to publish; `step(k,
        ...)` then solves on it."""
        poses = self.poses if poses is None else np.where((stale_age == 0)[:, None], poses, self.poses)
        self.part = shards.update(self.part, control_points(poses, self.ctrl.l_robot)[:, :2], t)
        self.owner = np.asarray(self.part.owner)
        u_nom = np.where(missing[:, None], 0.0, self.u_nom)
        released = self.released() if self.world.reconnection.hold.release == "exchange" else None
        events, h = self.ctrl.decide(t, poses, u_nom, stale_age, released=released, lost=self.lost)
        self.decided = (k, events)
        sched = self.ctrl.scheduler
        h = h.tolist()
        edges = [EdgeReport(e.edge, e.state, h[j], float(e.weight), tau=e.tau, tp=e.tp, connected_at=e.connected_at)
                 for j, e in enumerate(sched.edges)]
        return keys.schedule(), schemas.schedule(k, t, k, sched.window, edges, events, self.owner, self.shard.m,
                                                 self.world.ids, instance=self.instance)

    def follow(self, msg: dict) -> int:
        """Take the scheduling shard's Schedule (a shard that does not schedule): the window,
        the edges' states and the robots' shards of its tick, which is returned."""
        self.ctrl.scheduler.restore(msg["window"], msg["edges"], self.world.ids)
        self.owner = np.asarray(msg["owner"], np.int64)
        self.decided = (msg["tick"], [])
        return msg["tick"]

    def with_uncommanded(self, stale_age: np.ndarray, state_age: np.ndarray) -> np.ndarray:
        """stale_age with the robots nobody commands (`uncommanded`: their shard is gone) made
        stale: planned around where they may have gone (their state's age and the downlink's
        delay at their speed bound), held at zero in our QP, their rows with ours ours whole."""
        if not self.uncommanded.any():
            return stale_age
        down = self.downlink(np.maximum(state_age, 0.0))[0]
        reach = np.maximum(np.maximum(state_age, 0.0) + down, 1e-3)
        return np.where(self.uncommanded, np.maximum(stale_age, reach), stale_age)

    def stale_and_missing(self, state_age: np.ndarray, nominal_age: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(stale_age for Controller.step, missing nominal mask): a state is stale, and a nominal
        missing, once older than runtime.state_timeout beyond the age its robot's states usually
        have when they arrive (`usual_link_age`), so a slow link is not taken for a silent one.

        A stale robot's disc grows by speed x the time it can have moved since its last state:
        not its whole age, because the world contract stops a robot once its command in force
        expires (valid_until) — the robot moved at most until the newest moving command sent to
        it expires (the only bound a lost link leaves, and not a cap at the separation). With the
        local safety layer a cut-off robot does not stop: its disc grows with its whole age."""
        # a state is stale once it is state_timeout older than its link usually delivers it (the
        # age a robot's new states have when first used: a 500 ms link is slow, not silent)
        new = (self.state_seq >= 0) & (self.state_seq != self._aged_seq)
        self.link_age.push_many(np.flatnonzero(new), np.fmax(0.0, state_age[new]))
        self._aged_seq = self.state_seq.copy()
        timeout = self.world.runtime.state_timeout + self.usual_link_age()
        stale = state_age > timeout + 1e-9
        self.lost = state_age > timeout + self.world.reconnection.lost_after + 1e-9  # a re-planned window leaves them out
        moving = np.clip(self.moving_until - self.state_stamp, 0.0, None)
        if self.world.local.enabled:  # a cut-off robot moves on under its local layer: its whole age
            moving = np.full(len(moving), np.inf)
        down = self.downlink(np.maximum(state_age, 0.0))[0]  # the new command acts then: grow to that time
        reach = np.where(self.state_seq >= 0, np.minimum(state_age + down, moving), state_age)
        return np.where(stale, np.maximum(reach, 1e-3), 0.0), ~(nominal_age <= timeout + 1e-9)

