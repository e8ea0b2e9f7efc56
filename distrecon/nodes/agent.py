"""An agent process: robots' nominal task controllers and their share of the data exchange
(cores/agent.py holds the logic; the task is the world's `[nominal] controller`, patrol by
default: a bad one fails at start, a WorldError naming the key). Under `up` one process hosts up to 25 robots' agents
(`--robot` repeated, `runtime.agents_per_process`; a deployment runs one per robot): each keeps
its own liveliness token (`alive/agent/<id>`), subscriptions and logic, nothing else can tell.

Each agent answers every valid state of its robot with its messages of the tick (beacon,
bundles, exchange report, inventory, nominal last). Mesh messages reach it through the channel
(`aux/agent/<me>/...`), or straight from the other agents with `aux = "direct"`. In lockstep
through the channel it answers the state of tick k only once the channel has closed tick k - 1
(ChannelTick(up, k - 1)) — and, with the local layer, its downlink too (ChannelTick(down, k - 1):
the coordinator's plans of tick k - 1 are in) — so it acts on exactly the deliveries of the ticks
before: a lockstep run stays reproducible. Under `up` with the channel, what the hosted agents
publish at one wake-up goes to the channel as one batch, and what the channel delivers to them
at one instant comes as one (docs/design.md, "Batches").

Team messages (protocol/team.py): a TeamState (`team/state`) is taken at all times, decoded once,
each hosted robot's row handled as its RobotState alone would be (hosted robots in world order).
With `team` on (`--team`, set by `up` with aux = "direct"), the Nominals the hosted agents produce
at one wake-up go out as one TeamNominal (`team/nominal/<its first robot>`) at its end instead of
one each on robot/<id>/nominal; everything else they publish is unchanged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from distrecon.cores.agent import AgentCore
from distrecon.nodes.base import LATEST_VALUE, Clock, Node
from distrecon.protocol import keys, processes, schemas, team
from distrecon.transport.bus import Bus
from distrecon.world.model import World

log = logging.getLogger(__name__)

BURST_OPENS = frozenset({"state", "team_state"})  # what an agent waits its gulp after (Node.next_burst): states
DRAIN_MAX = 1000  # waiting messages handled (and their answers batched) before the status is looked at
# with the channel, the batch groups of what the agents publish for it (all but their local commands,
# which go to their own robots; inventories only to the trace): one batch a wake-up, to the channel
FOR_CHANNEL = ("beacon", "bundle", "exchange", "nominal", "inventory")


@dataclass
class Hosted:
    """One robot's agent inside the process."""

    core: AgentCore
    closed_up: int = -1  # the last tick the channel closed (uplink), as told to this agent
    closed_down: int = -1  # and the downlink (told to agents with the local layer: plans come down)
    waiting: dict | None = None  # a state waiting for the channel to close the tick before


class AgentNode(Node):
    def __init__(self, world: World, bus: Bus, robot_ids, clock: Clock = Clock(), team: bool = False):
        """team: send the hosted agents' Nominals of one wake-up as one TeamNominal (`run`)."""
        robot_ids = [robot_ids] if isinstance(robot_ids, str) else list(robot_ids)
        self.hosted = {rid: Hosted(AgentCore(world, rid)) for rid in robot_ids}
        name = processes.agent_process(robot_ids)
        super().__init__(world, bus, name, latest=LATEST_VALUE if clock.realtime else frozenset())
        self.team = team
        self._nominals: dict[str, dict] | None = None  # with team on, during a drain: robot -> its newest Nominal
        self._in_world_order = sorted(self.hosted.values(), key=lambda h: h.core.me)
        self._sender = robot_ids[0]  # node statuses name a robot of the process
        self.channel = world.runtime.aux == "channel"
        self.lockstep = not clock.realtime
        self.subscribe(keys.run_end())
        self.subscribe(keys.team_state())  # with the channel the world sends none: harmless
        for rid in robot_ids:
            self.subscribe(keys.state(rid))
            if self.channel:  # one subscription for all the channel delivers to it: markers in order
                self.subscribe(keys.aux_inbox(keys.agent_dest(rid)))
            else:
                if world.data.enabled:
                    self.subscribe(keys.bundle("*", rid))
                if world.local.enabled:
                    self.subscribe(keys.plan(rid))
        if not self.channel and (world.data.enabled or world.local.enabled):
            self.subscribe("mesh/*/beacon")
        self.regroup: dict[str, str] = {}
        if self.channel:
            self.regroup = dict.fromkeys(FOR_CHANNEL, keys.receiver_group(keys.CHANNEL))
            if len(robot_ids) > 1:  # the channel's deliveries to all of them in one batch (nodes/channel.py)
                self.subscribe(keys.aux_inbox(name))

    def tokens(self) -> list[str]:
        return [processes.agent_name(rid) for rid in self.hosted]

    def _receivers(self, key: str) -> list[Hosted]:
        """The hosted agents a message is for."""
        parts = key.split("/")
        if key.startswith(keys.AUX + "/agent/"):
            return [self.hosted[parts[2]]] if parts[2] in self.hosted else []
        kind, robot = keys.kind(key)
        if kind in ("state", "plan"):
            return [self.hosted[robot]] if robot in self.hosted else []
        if kind == "team_state":  # every hosted robot has a row
            return self._in_world_order
        if kind == "bundle":
            return [self.hosted[parts[3]]] if parts[3] in self.hosted else []
        if kind == "beacon":  # direct mode: every hosted agent hears every beacon
            return [h for rid, h in self.hosted.items() if rid != robot]
        return []

    def on_message(self, key: str, payload: bytes) -> bool:
        """Handle one message; True when the run is over. A message is decoded once, however
        many hosted agents it is for (in direct mode every beacon is for all of them)."""
        kind, _ = keys.kind(key)
        if kind == "end":
            return self.decode(key, payload, schemas.RUN_END) is not None
        receivers = self._receivers(key)
        if not receivers:
            return False
        msg = self.decode(key, payload, {"tick": schemas.CHANNEL_TICK, "state": schemas.ROBOT_STATE,
                                         "plan": schemas.PLAN, "team_state": schemas.TEAM_STATE}.get(kind))
        if msg is None:
            return False
        for h in receivers:
            if kind in ("mesh", "beacon", "bundle"):
                if msg["schema"] in (schemas.BEACON, schemas.BUNDLE):
                    h.core.on_mesh(msg)
            elif kind == "tick":
                if msg["direction"] == "up":
                    h.closed_up = max(h.closed_up, msg["tick"])
                else:
                    h.closed_down = max(h.closed_down, msg["tick"])
            elif kind == "plan":
                h.core.on_plan(msg)
            elif kind == "state":
                h.waiting = msg
            elif kind == "team_state":  # its row: the RobotState it stands for
                h.waiting = team.state_of(msg, h.core.me, h.core.robot_id)
            if h.waiting is not None and self._may_answer(h, h.waiting):
                self._answer(h, h.waiting)
                h.waiting = None
        return False

    def _may_answer(self, h: Hosted, state: dict) -> bool:
        if not (self.channel and self.lockstep):
            return True
        seq = state["header"]["seq"]
        if h.closed_up < 0 and seq > 0:
            h.closed_up = h.closed_down = seq - 1  # joining a run under way (a restart)
        down = h.closed_down >= seq - 1 if self.world.local.enabled else True  # its plans are in
        return h.closed_up >= seq - 1 and down

    def _answer(self, h: Hosted, state: dict) -> None:
        for key, msg in h.core.step(state):
            if self._nominals is not None and keys.kind(key)[0] == "nominal":
                self._keep_nominal(msg)
            else:
                self.publish(key, msg)
        self.count("ticks_answered")

    def _keep_nominal(self, msg: dict) -> None:
        """Keep a Nominal for the drain's TeamNominal: a robot's newest (by seq; a later one of
        the same seq replaces it too) at the place of its first of the drain."""
        rid = msg["header"]["robot"]
        old = self._nominals.get(rid)
        if old is None or msg["header"]["seq"] >= old["header"]["seq"]:
            self._nominals[rid] = msg

    def _publish_team_nominal(self) -> None:
        """The kept Nominals (K of them) as one TeamNominal on team/nominal/<its first robot>
        (the first hosted robot whenever it answered); nothing when none was kept."""
        kept = list(self._nominals.values())
        self._nominals = {}
        if not kept:
            return
        robots = [self.hosted[m["header"]["robot"]].core.me for m in kept]
        msg = team.team_nominal(robots, self.world.ids, [m["header"]["seq"] for m in kept],
                                [m["header"]["stamp"] for m in kept], [m["u"] for m in kept],
                                [m["target"] for m in kept])
        self.publish(keys.team_nominal(self.world.ids[robots[0]]), msg)

    def _status_stamp(self, stamp: float) -> float:
        """The newest tick answered, as a stamp (s), with the counters that are sums over agents."""
        self.counters["items_received"] = sum(x.core.received_items for x in self.hosted.values())
        for what in ("future_beacon", "future_plan"):  # the local layer's refusals (cores/agent.py)
            n = sum(x.core.refused[what] for x in self.hosted.values())
            if n:
                self.counters[f"refused.{what}"] = n
        answered = [h.core.answered[0] for h in self.hosted.values() if h.core.answered]
        return max(answered) * self.world.control.dt if answered else stamp

    def run(self) -> int:
        self.announce()
        stamp = 0.0
        over = told_channel = False
        while not (over or self.stop.is_set()):
            # under `up` in real time, off the loop's path: a world tick's states at once, once the
            # loop has planned from them (the mesh's messages are answered as they come)
            ev = self.next_burst(0.2, opens=BURST_OPENS)
            # what is waiting (a world's batch of states: one for each hosted robot) is answered
            # together, and what the hosted agents publish goes out as one batch under `up`
            with self.bus.batch(regroup=self.regroup):
                self._nominals = {} if self.team else None  # with team on, the drain's Nominals: one TeamNominal
                for _ in range(DRAIN_MAX):
                    if ev is None:
                        break
                    if ev[0] == "msg" and self.isolated(self.on_message, ev[1], ev[2]):
                        over = True
                        break
                    ev = self.next_event(0.0)
                if self.team:
                    self._publish_team_nominal()
                self._nominals = None
            # a channel that appears (at the start, or restarted) hears at once which robots this
            # process hosts (its status's name): it sends their deliveries as one batch from then on
            told = self.channel and processes.CHANNEL in self.alive
            if self.status_due() or (told and not told_channel):
                stamp = self._status_stamp(stamp)
                self.publish_status(stamp, force=True)
            told_channel = told
        self.publish_status(self._status_stamp(stamp), final=True)
        return 0


def main(world: World, bus: Bus, robot_ids, clock: Clock = Clock(), announce_after=(), gulp: float = 0.0,
         team: bool = False) -> int:
    node = AgentNode(world, bus, robot_ids, clock, team=team)
    node.gulp = gulp
    node.announce_after = list(announce_after)
    node.install_signal_handlers()
    return node.run()
