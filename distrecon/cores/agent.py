"""One robot's agent, pure: its nominal task and its share of the data exchange.

The nominal task is the controller `world.nominal` names (`control.patrol.make_nominal`):
patrol by default, or a user's `NominalController` (step(t, pose) -> (u_nominal, target)).

Fed its robot's states and the mesh messages delivered to it; each tick it returns, in order,
the messages to publish: its beacon, its bundles (items for peers that lack them), its exchange
report (whether it is in sync with each peer in contact), its inventory (once per simulated
second, for the metrics), and last its nominal velocity (the channel takes the nominal as the end
of the agent's tick). The final state of a run, which no control tick answers, gets nothing.
"""

from __future__ import annotations

import math

import numpy as np

from distrecon.control.patrol import NominalController, make_nominal, nominal_output
from distrecon.control.unicycle import control_points
from distrecon.cores.exchange import DataStore, Exchanger, bundle_size
from distrecon.protocol import keys, schemas
from distrecon.world.model import World

INVENTORY_PERIOD = 1.0  # s of simulation time between inventories


class AgentCore:
    def __init__(self, world: World, robot_id: str):
        if robot_id not in world.ids:
            raise ValueError(f"no robot {robot_id!r} in {world.source} (robots: {', '.join(world.ids)})")
        self.world = world
        self.robot_id = robot_id
        self.me = world.index(robot_id)
        robot = world.robots[self.me]
        self.nominal: NominalController = make_nominal(world, robot_id)  # WorldError naming the key
        self.l = world.projection if robot.dynamics == "unicycle" else 0.0
        self.exchanger = Exchanger(DataStore(world.n, self.me, world.data), world.control.dt)
        self.last_tick = world.ticks - 1
        self.answered: tuple[int, list] | None = None
        self._next_inventory = 0.0
        self.received_items = 0

    def on_mesh(self, msg: dict) -> None:
        """A beacon or bundle the mesh delivered to us."""
        sender = self.world.index(msg["header"]["robot"])
        if sender == self.me:
            return
        if msg["schema"] == schemas.BEACON:
            if len(msg["counts"]) == self.world.n:
                self.exchanger.on_beacon(sender, msg["counts"], msg["header"]["seq"])
        elif msg["peer"] == self.robot_id:
            self.received_items += self.exchanger.on_items(msg["items"])

    def step(self, state: dict) -> list[tuple[str, dict]]:
        """Messages answering one state of our robot, in publishing order (nominal last)."""
        seq, t = state["header"]["seq"], state["header"]["stamp"]
        if seq > self.last_tick:
            return []
        if self.answered is not None and self.answered[0] == seq:
            return self.answered[1]  # a repeated tick gets the same answer
        rid = self.robot_id
        if not self.world.data.enabled:
            out = [self._nominal(seq, t, state["pose"])]
            self.answered = (seq, out)
            return out
        counts, sends, in_sync = self.exchanger.tick(seq, t)
        out = [(keys.beacon(rid), schemas.beacon(rid, seq, t, counts))]
        for peer, items in sends.items():
            pid = self.world.ids[peer]
            out.append((keys.bundle(rid, pid), schemas.bundle(rid, seq, t, pid, items,
                                                               bundle_size(items, self.world.data))))
        if in_sync:
            out.append((keys.exchange(rid), schemas.exchange(rid, seq, t, {self.world.ids[p]: v
                                                                           for p, v in in_sync.items()})))
        if t + 1e-9 >= self._next_inventory:
            store = self.exchanger.store
            out.append((keys.inventory(rid), schemas.inventory(rid, seq, t, store.counts, store.newest())))
            self._next_inventory = math.floor(t / INVENTORY_PERIOD + 1e-9) * INVENTORY_PERIOD + INVENTORY_PERIOD
        out.append(self._nominal(seq, t, state["pose"]))
        self.answered = (seq, out)
        return out

    def _nominal(self, seq: int, t: float, pose) -> tuple[str, dict]:
        """The nominal message of this tick: the controller's step at the state's pose."""
        pose = np.asarray(pose, dtype=float).reshape(3)
        p = control_points(pose[None, :], self.l)[0]
        u, target = nominal_output(self.nominal.step(t, pose), p, self.robot_id)
        return keys.nominal(self.robot_id), schemas.nominal(self.robot_id, seq, t, u, target)
