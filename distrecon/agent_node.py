"""An agent process: one robot's nominal task controller and its share of the data exchange
(agent.py holds the logic).

It answers every valid state of its robot with its messages of the tick (beacon, bundles,
exchange report, inventory, nominal last). Mesh messages reach it through the channel
(`aux/mesh/<me>/from/<peer>`), or straight from the other agents with `aux = "direct"`. In
lockstep through the channel it answers the state of tick k only once the channel has closed
tick k - 1 (ChannelTick(up, k - 1)), so it acts on exactly the mesh deliveries of the ticks
before: a lockstep run stays reproducible.
"""

from __future__ import annotations

import logging

from distrecon import keys, schemas
from distrecon.agent import AgentCore
from distrecon.bus import Bus
from distrecon.config import World
from distrecon.node import Node

log = logging.getLogger(__name__)


class AgentNode(Node):
    def __init__(self, world: World, bus: Bus, robot_id: str, clock: str = "lockstep"):
        self.core = AgentCore(world, robot_id)
        super().__init__(world, bus, keys.agent_name(robot_id))
        self.robot_id = robot_id
        self.channel = world.runtime.aux == "channel"
        self.lockstep = clock == "lockstep"
        self.closed_up = -1  # the last tick the channel closed (uplink)
        self.waiting: dict | None = None  # a state waiting for the channel to close the tick before
        self.subscribe(keys.state(robot_id))
        self.subscribe(keys.run_end())
        if self.channel:  # one subscription for all the channel delivers to us: markers in order
            self.subscribe(keys.aux_inbox(keys.agent_dest(robot_id)))
        else:
            self.subscribe("mesh/*/beacon")
            self.subscribe(keys.bundle("*", robot_id))

    def on_message(self, key: str, payload: bytes) -> bool:
        """Handle one message; True when the run is over."""
        kind, _ = keys.kind(key)
        if kind == "end":
            return self.decode(key, payload, schemas.RUN_END) is not None
        if kind in ("mesh", "beacon", "bundle"):
            msg = self.decode(key, payload, None)
            if msg is not None and msg["schema"] in (schemas.BEACON, schemas.BUNDLE):
                self.core.on_mesh(msg)
        elif kind == "tick":
            marker = self.decode(key, payload, schemas.CHANNEL_TICK)
            if marker is not None and marker["direction"] == "up":
                self.closed_up = max(self.closed_up, marker["tick"])
        elif kind == "state":
            msg = self.decode(key, payload, schemas.ROBOT_STATE)
            if msg is not None:
                self.waiting = msg
        if self.waiting is not None and self._may_answer(self.waiting):
            self._answer(self.waiting)
            self.waiting = None
        return False

    def _may_answer(self, state: dict) -> bool:
        if not (self.channel and self.lockstep):
            return True
        if self.closed_up < 0 and state["header"]["seq"] > 0:
            self.closed_up = state["header"]["seq"] - 1  # joining a run under way (a restart)
        return self.closed_up >= state["header"]["seq"] - 1

    def _answer(self, state: dict) -> None:
        for key, msg in self.core.step(state):
            self.publish(key, msg)
        self.count("ticks_answered")
        self.counters["items_received"] = self.core.received_items

    def run(self) -> int:
        self.announce()
        stamp = 0.0
        while not self.stop.is_set():
            ev = self.next_event(0.2)
            if ev is not None and ev[0] == "msg":
                if self.on_message(ev[1], ev[2]):
                    break
                if self.waiting is None:
                    stamp = max(stamp, self.core.answered[0] * self.world.control.dt if self.core.answered else 0.0)
            self.publish_status(stamp)
        self.publish_status(stamp, final=True)
        return 0


def main(world: World, bus: Bus, robot_id: str, clock: str = "lockstep") -> int:
    node = AgentNode(world, bus, robot_id, clock)
    node.install_signal_handlers()
    return node.run()
