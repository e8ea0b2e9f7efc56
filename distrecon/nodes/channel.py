"""The channel process: the auxiliary layer and the short-range mesh, made explicit.

It listens to what robots and base publish on the plain keys (states, nominals and exchange
reports going up; commands coming down; agents' beacons and bundles on the mesh), passes every
valid message through the link model (cores/links.py: reachability, loss, delay, bandwidth,
duplication, reordering, outages, partitions, seeded) and delivers what survives on the aux/
keys the receivers listen to. Invalid messages are refused and counted like everywhere else, so
the channel never relays garbage. Counters per link are in its node status (and so in the trace).

* lockstep: tick by tick through channel.LockstepChannel; the uplink of tick k closes once the
  world's states of tick k and every live agent's nominal of tick k are in (an agent that is
  alive but `AGENT_WAIT` late is not waited for), the downlink once the coordinator's status of
  tick k is in;
* realtime: each message is routed on arrival, and delivered when its delay has passed
  (everything waiting is routed first, so what is due together goes out together).

Under `up` the deliveries of one instant travel as one batch per receiving process
(`ZenohBus.batch`, docs/design.md "Batches"); receivers see them one by one, as without. The
deliveries to the agents of one process (its markers, beacons, bundles) go as one batch
(keys.receiver_group) once that process's status has said which robots it hosts (its name,
agents/<first>.<last>); until then, one per agent, which it takes too. The agents' processes
send what they publish for the channel as one batch too (keys.aux_inbox(keys.CHANNEL)).
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict

from distrecon.cores.channel import DOWN_KINDS, DeliveryQueue, LockstepChannel
from distrecon.cores.links import DOWN, UP
from distrecon.nodes.base import Clock, Node
from distrecon.protocol import keys, processes, schemas
from distrecon.transport.bus import Bus
from distrecon.world.model import World

log = logging.getLogger(__name__)

AGENT_WAIT = 2.0  # s of wall time the uplink of a tick waits for a live agent
JOIN_WAIT = 10.0  # s the channel waits at start for the coordinator and every agent to appear
DRAIN_MAX = 1000  # realtime: messages routed before the due deliveries go out (under load: one batch)
REPLAY_TICKS = 100  # closed half ticks kept to say again: a restarted world may resume a few ticks back
CARRIED = ("robot/*/state", "robot/*/nominal", "robot/*/exchange", "robot/*/cmd", "robot/*/plan", "mesh/**")


class ChannelNode(Node):
    def __init__(self, world: World, bus: Bus, clock: Clock):
        super().__init__(world, bus, "channel")
        self.clock = clock
        self.core = LockstepChannel(world)
        self.last_tick = world.ticks - 1
        self.states_in: dict[int, set] = defaultdict(set)
        self.nominals_in: dict[int, set] = defaultdict(set)
        self.status_in: set[int] = set()
        self.closed_up = self.closed_down = -1
        self.joined = False
        # the deliveries of the recently closed half ticks, by tick, to say again
        self.sent_up: dict[int, list] = {}
        self.sent_down: dict[int, list] = {}
        self.ended = False
        # batch group of an agent's deliveries -> its process's (learnt from that process's status)
        self.regroup: dict[str, str] = {}
        self._index = {rid: i for i, rid in enumerate(world.ids)}
        for pattern in CARRIED:
            self.subscribe(pattern)
        self.subscribe(keys.aux_inbox(keys.CHANNEL))  # the agents' processes' batches for us
        if not clock.realtime:  # a lockstep downlink closes on the status; in real time it is not ours
            self.subscribe(keys.status())  # (N = 100: 18 kB a tick, 0.12 ms to decode, for nothing)
        self.subscribe(keys.run_end())
        for host in (keys.HOSTS, "agent"):  # agent processes' statuses: which robots each hosts
            self.subscribe(keys.node_status(f"{host}/*"))

    def _decode(self, key: str, payload: bytes) -> dict | None:
        kind, _ = keys.kind(key)
        if kind == "node_status":
            self._learn_host(key, payload)
            return None
        expect = {"state": schemas.ROBOT_STATE, "nominal": schemas.NOMINAL, "exchange": schemas.EXCHANGE,
                  "cmd": schemas.COMMAND, "plan": schemas.PLAN, "beacon": schemas.BEACON, "bundle": schemas.BUNDLE,
                  "status": schemas.COORD_STATUS, "end": schemas.RUN_END}.get(kind)
        return None if expect is None else self.decode(key, payload, expect)

    def _learn_host(self, key: str, payload: bytes) -> None:
        """An agent process's status (agents/<first>.<last>, or agent/<id>): from now on, what
        is delivered to its robots' agents goes out as one batch for the process
        (keys.receiver_group). The newest process to say it hosts a robot wins (a restarted or
        regrouped one); a name that is not a run of the world's robots is refused and counted
        (rejected.unknown_host)."""
        process = keys.kind(key)[1]
        if not process.startswith(("agent/", f"{keys.HOSTS}/")) or self.decode(key, payload, schemas.NODE_STATUS) is None:
            return
        hosted = process.split("/", 1)[1]
        first, _, last = (hosted, "", hosted) if process.startswith("agent/") else hosted.partition(".")
        index = self._index
        if first not in index or last not in index or index[first] > index[last]:
            self.count("rejected.unknown_host")
            return
        group = keys.receiver_group(process)
        for rid in self.world.ids[index[first]:index[last] + 1]:
            self.regroup[keys.batch_group(keys.aux_tick(keys.agent_dest(rid)))] = group

    def _publish_all(self, out) -> None:
        """Deliveries of one instant, in order: one Batch per receiving process under `up`
        (the transport's)."""
        with self.bus.batch(regroup=self.regroup):
            for key, payload in out:
                self.bus.publish(key, payload)

    def _status(self, stamp: float, final: bool = False) -> None:
        if not (final or self.status_due()):
            return  # the link counters are many (N^2 mesh links): gather them only when due
        for k, v in self.core.counters().items():
            self.counters[k] = v
        self.publish_status(stamp, final=final)

    # --- lockstep -----------------------------------------------------------------------------
    def _lockstep_message(self, key: str, payload: bytes) -> None:
        msg = self._decode(key, payload)
        if msg is None:
            return
        kind, robot = keys.kind(key)
        if kind == "end":
            self.ended = True
            return
        if kind == "status":
            self.status_in.add(msg["tick"])
            return
        if kind == "state" and not self.joined:
            # the first state says where the run is: tick 0, or a run under way (a restart)
            self.joined = True
            self.closed_up = self.closed_down = msg["header"]["seq"] - 1
        if self.core.offer(key, msg, payload):
            seq = msg["header"]["seq"]
            if kind == "state":
                self.states_in[seq].add(robot)
            elif kind == "nominal":
                self.nominals_in[seq].add(robot)
        elif kind == "state" and robot == self.world.ids[0] and msg["header"]["seq"] <= self.closed_up:
            # the world repeats a tick it is waiting on (once per repeat: its first robot's
            # state): a receiver may have missed our answer, a restarted coordinator, or a
            # restarted world that resumed from a recorder a few ticks behind us; deliveries are
            # idempotent, so say that tick's again
            seq = msg["header"]["seq"]
            if seq in self.sent_up:
                self._publish_all(self.sent_up[seq])
                self.count("ticks_resent")
            if seq in self.sent_down:
                self._publish_all(self.sent_down[seq])

    def _up_ready(self, k: int, waiting_since: dict) -> bool:
        if len(self.states_in[k]) < self.world.n:
            return False
        expected = {r for r in self.world.ids if processes.agent_name(r) in self.alive}
        if expected <= self.nominals_in[k]:
            return True
        since = waiting_since.setdefault(k, time.monotonic())
        if time.monotonic() - since > AGENT_WAIT:
            late = sorted(expected - self.nominals_in[k])
            log.warning("tick %d: closing the uplink without %s", k, ", ".join(late))
            self.count("late_agent_ticks")
            return True
        return False

    def _lockstep(self) -> None:
        dt = self.world.control.dt
        waiting_since: dict[int, float] = {}
        while not self.stop.is_set() and not self.ended:
            ev = self.next_event(0.05)
            if ev is not None and ev[0] == "msg":
                self.isolated(self._lockstep_message, ev[1], ev[2])
            progressed = True
            while progressed:
                progressed = False
                k = self.closed_up + 1
                if k <= self.last_tick and self.closed_down == k - 1 and self._up_ready(k, waiting_since):
                    self.sent_up[k] = self.core.close_up(k, k * dt)
                    self._publish_all(self.sent_up[k])
                    self.sent_up.pop(k - REPLAY_TICKS, None)
                    self.closed_up = k
                    self.states_in.pop(k - 1, None)
                    self.nominals_in.pop(k - 1, None)
                    progressed = True
                k = self.closed_down + 1
                if k <= self.closed_up and k in self.status_in:
                    self.sent_down[k] = self.core.close_down(k, k * dt)
                    self._publish_all(self.sent_down[k])
                    self.sent_down.pop(k - REPLAY_TICKS, None)
                    self.closed_down = k
                    self.status_in.discard(k)
                    progressed = True
            self._status(max(self.closed_up, 0) * dt)

    # --- realtime -----------------------------------------------------------------------------
    def _realtime(self) -> None:
        start = time.monotonic()
        queue = DeliveryQueue()
        self.core.queue = queue
        sim_t = 0.0  # the run's time: the newest world stamp

        def handle(key: str, payload: bytes) -> None:
            nonlocal sim_t
            msg = self._decode(key, payload)
            if msg is None:
                return
            kind, _ = keys.kind(key)
            if kind == "end":
                self.ended = True
            elif kind == "state":
                sim_t = max(sim_t, msg["header"]["stamp"])
            item = self.core.item(key, msg, payload)
            if item is not None:
                self.core.route(item, DOWN if kind in DOWN_KINDS else UP, sim_t, time.monotonic() - start)

        while not self.stop.is_set() and not self.ended:
            due = queue.next_due()
            now = time.monotonic() - start
            ev = self.next_event(0.05 if due is None else max(0.0, min(0.05, due - now)))
            for _ in range(DRAIN_MAX):  # route everything waiting, then deliver what is due in one batch
                if ev is None:
                    break
                if ev[0] == "msg":
                    self.isolated(handle, ev[1], ev[2])
                ev = self.next_event(0.0)
            self._publish_all(queue.pop_due(time.monotonic() - start))
            self._status(sim_t)

    def run(self) -> int:
        self.announce()
        if self.clock.kind == "lockstep":
            # know every agent is there before tick 0, so none is taken for gone by mistake
            peers = ["coordinator"] + [processes.agent_name(r) for r in self.world.ids]
            if not self.wait_for(peers, on_message=self._lockstep_message, timeout=JOIN_WAIT):
                if self.stop.is_set():
                    return 0
                log.warning("channel: starting without %s", ", ".join(p for p in peers if p not in self.alive))
            self._lockstep()
        else:
            self._realtime()
        self._status(0.0, final=True)
        return 0


def main(world: World, bus: Bus, clock: Clock, announce_after=()) -> int:
    node = ChannelNode(world, bus, clock)
    node.announce_after = list(announce_after)
    node.install_signal_handlers()
    return node.run()
