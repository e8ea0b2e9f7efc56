"""An agent process: one robot's nominal task controller.

On every valid state of its robot it computes the patrol velocity of the robot's control point
and publishes `robot/<id>/nominal` with the state's seq and stamp (but for the run's final
state, which no control tick answers). A state it has already
answered (the world re-publishes in lockstep when it waits) gets the same answer again, so the
patrol's waypoint counter advances exactly once per tick.
"""

from __future__ import annotations

import logging

import numpy as np

from distrecon import keys, schemas
from distrecon.bus import Bus
from distrecon.config import World
from distrecon.node import Node
from distrecon.patrol import PatrolRoute
from distrecon.unicycle import control_points

log = logging.getLogger(__name__)


class AgentNode(Node):
    def __init__(self, world: World, bus: Bus, robot_id: str):
        if robot_id not in world.ids:
            raise ValueError(f"no robot {robot_id!r} in {world.source} (robots: {', '.join(world.ids)})")
        super().__init__(world, bus, keys.agent_name(robot_id))
        self.robot_id = robot_id
        robot = world.robots[world.index(robot_id)]
        self.route = PatrolRoute(robot, world.patrol)
        self.l = world.projection if robot.dynamics == "unicycle" else 0.0
        self.last: tuple[int, dict] | None = None
        self.last_tick = int(round(world.duration * world.control.rate)) - 1  # the final state needs no nominal
        self.subscribe(keys.state(robot_id))
        self.subscribe(keys.run_end())

    def on_state(self, msg: dict) -> None:
        seq = msg["header"]["seq"]
        if seq > self.last_tick:
            return
        if self.last is not None and self.last[0] == seq:
            self.publish(keys.nominal(self.robot_id), self.last[1])
            self.count("nominal_repeated")
            return
        if self.last is not None and seq < self.last[0]:
            self.count("rejected.old_state")
            return
        p = control_points(np.array([msg["pose"]]), self.l)[0]
        u, target = self.route.step(p)
        out = schemas.nominal(self.robot_id, seq, msg["header"]["stamp"], u, target)
        self.last = (seq, out)
        self.publish(keys.nominal(self.robot_id), out)
        self.count("nominals_published")

    def run(self) -> int:
        self.announce()
        stamp = 0.0
        while not self.stop.is_set():
            ev = self.next_event(0.2)
            if ev is None or ev[0] != "msg":
                self.publish_status(stamp)
                continue
            kind, _ = keys.kind(ev[1])
            if kind == "end":
                if self.decode(ev[1], ev[2], schemas.RUN_END) is not None:
                    break
                continue
            msg = self.decode(ev[1], ev[2], schemas.ROBOT_STATE)
            if msg is not None:
                stamp = msg["header"]["stamp"]
                self.on_state(msg)
            self.publish_status(stamp)
        self.publish_status(stamp, final=True)
        return 0


def main(world: World, bus: Bus, robot_id: str) -> int:
    node = AgentNode(world, bus, robot_id)
    node.install_signal_handlers()
    return node.run()
