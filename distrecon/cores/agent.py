"""One robot's agent, pure: its nominal task and its share of the data exchange.

The nominal task is the controller `world.nominal` names (`control.patrol.make_nominal`):
patrol by default, or a user's `NominalController` (step(t, pose) -> (u_nominal, target)).

Fed its robot's states and the mesh messages delivered to it; each tick it returns, in order,
the messages to publish: its beacon, its bundles (items for peers that lack them), its exchange
report (whether it is in sync with each peer in contact), its inventory (once per simulated
second, for the metrics), its local command (with the local layer, when its robot needs one),
and last its nominal velocity (the channel takes the nominal as the end of the agent's tick). The
final state of a run, which no control tick answers, gets nothing.

The local safety layer (`[local] enabled`, control/local.py): beacons then carry the robot's
stamped pose and twist and whether it runs locally, and the agent keeps the last beacon of each
neighbour. When its robot's state says that no coordinator command has reached it for
`local.after` s (`cores.world.needs_local`, the rule the world applies too), the agent filters
its nominal through its local QP over those neighbours, the walls and the obstacles, and sends the
result to its own robot (`robot/<id>/local`), which applies it only while no coordinator command
is in force. The coordinator's Plan (its active reconnections, through the downlink) lets it keep
one of them locally: a reconnection row toward the partner's last known point (the newest of
the plan's and the partner's beacons), until the pair is within R_c (then it is done here).
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from typing import TYPE_CHECKING
from distrecon.control.patrol import NominalController, make_nominal, nominal_output
from distrecon.control.unicycle import control_point
from distrecon.cores.exchange import DataStore, Exchanger, bundle_size
from distrecon.cores.world import needs_local
from distrecon.protocol import keys, schemas
from distrecon.world.model import World

if TYPE_CHECKING:  # the local layer (and the joint QP's rows it shares) load only where it is enabled:
    from distrecon.control.local import LocalEdge, Neighbour  # an agent without it starts in half the time

INVENTORY_PERIOD = 1.0  # s of simulation time between inventories
# s a neighbour may be silent before the local layer takes it for gone out of range: beacons go
# out every tick, so a silent neighbour is one whose beacons are lost; until then it is a disc
# growing at its speed (control/local.py)
FORGET = 2.0
AHEAD = 1.0  # s a beacon's stamp (or a plan's tick) may lie ahead of our robot's newest state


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
        self.layer = None
        if world.local.enabled:
            from distrecon.control.local import LocalSafety

            self.layer = LocalSafety(world, self.me)
        self.heard: dict[int, dict] = {}  # neighbour -> its newest beacon with a pose
        self.plan: dict[int, tuple[float, float, np.ndarray, float]] = {}  # partner -> (tau, tp, point, stamp)
        self._plan_seq = -1
        self.now, self.seq = 0.0, 0  # our robot's newest state: its stamp (s) and tick
        self.refused: Counter[str] = Counter()  # beacons and plans from the future (they would lock out the present)

    def on_mesh(self, msg: dict) -> None:
        """A beacon or bundle the mesh delivered to us."""
        sender = self.world.index(msg["header"]["robot"])
        if sender == self.me:
            return
        if msg["schema"] == schemas.BEACON:
            if self.world.data.enabled and len(msg["counts"]) == self.world.n:
                self.exchanger.on_beacon(sender, msg["counts"], msg["header"]["seq"])
            if self.layer is not None and "pose" in msg:
                if msg["header"]["stamp"] > self.now + AHEAD:
                    self.refused["future_beacon"] += 1
                    return
                old = self.heard.get(sender)
                if old is None or msg["header"]["stamp"] >= old["header"]["stamp"]:
                    self.heard[sender] = msg
        elif msg["peer"] == self.robot_id:
            self.received_items += self.exchanger.on_items(msg["items"])

    def on_plan(self, msg: dict) -> None:
        """The coordinator's plan for our robot (the newest replaces the last)."""
        if msg["header"]["seq"] < self._plan_seq:
            return
        if msg["header"]["seq"] > self.seq + AHEAD / self.world.control.dt:
            self.refused["future_plan"] += 1
            return
        self._plan_seq = msg["header"]["seq"]
        self.plan = {}
        for e in msg["edges"]:
            if e["partner"] in self.world.ids and e["partner"] != self.robot_id:
                self.plan[self.world.index(e["partner"])] = (e["tau"], e["tp"], np.asarray(e["point"], float),
                                                            msg["header"]["stamp"])

    def step(self, state: dict) -> list[tuple[str, dict]]:
        """Messages answering one state of our robot, in publishing order (nominal last)."""
        seq, t = state["header"]["seq"], state["header"]["stamp"]
        if seq > self.last_tick:
            return []
        if self.answered is not None and self.answered[0] == seq:
            return self.answered[1]  # a repeated tick gets the same answer
        rid = self.robot_id
        self.now, self.seq = max(self.now, t), max(self.seq, seq)
        nominal = self._nominal(seq, t, state["pose"])
        local = None
        if self.layer is not None and needs_local(state.get("applied", (-1, -1.0)), t, self.world.local.after):
            local = self._local(seq, t, state, nominal[1]["u"])
        if not self.world.data.enabled and self.layer is None:
            out = [nominal]
            self.answered = (seq, out)
            return out
        if self.world.data.enabled:
            counts, sends, in_sync = self.exchanger.tick(seq, t)
        else:
            counts, sends, in_sync = [0] * self.world.n, {}, {}
        pose = None if self.layer is None else state["pose"]
        # "local" is what the robot executes (its state says), not whether we computed a standby
        # command: a neighbour takes half a pair's barrier only from a robot that takes the other half
        out = [(keys.beacon(rid), schemas.beacon(rid, seq, t, counts, pose, state["twist"], bool(state.get("local"))))]
        for peer, items in sends.items():
            pid = self.world.ids[peer]
            out.append((keys.bundle(rid, pid), schemas.bundle(rid, seq, t, pid, items,
                                                               bundle_size(items, self.world.data))))
        if in_sync:
            out.append((keys.exchange(rid), schemas.exchange(rid, seq, t, {self.world.ids[p]: v
                                                                           for p, v in in_sync.items()})))
        if self.world.data.enabled and t + 1e-9 >= self._next_inventory:
            store = self.exchanger.store
            out.append((keys.inventory(rid), schemas.inventory(rid, seq, t, store.counts, store.newest())))
            self._next_inventory = math.floor(t / INVENTORY_PERIOD + 1e-9) * INVENTORY_PERIOD + INVENTORY_PERIOD
        if local is not None:
            out.append(local)
        out.append(nominal)
        self.answered = (seq, out)
        return out

    def neighbours(self, t: float) -> list[Neighbour]:
        """The neighbours heard from in the last FORGET s, as the local QP takes them, at run time t (s)."""
        from distrecon.control.local import Neighbour, control_point_velocity

        out = []
        for j, msg in list(self.heard.items()):
            if t - msg["header"]["stamp"] > FORGET:
                del self.heard[j]
                continue
            pose = np.asarray(msg["pose"], dtype=float)
            twist = np.asarray(msg.get("twist") or (0.0, 0.0, 0.0), dtype=float)
            l = self.world.projection if self.world.robots[j].dynamics == "unicycle" else 0.0
            point = control_point(pose, l)
            age = max(0.0, t - msg["header"]["stamp"])
            out.append(Neighbour(point, control_point_velocity(pose, twist, l), age, bool(msg.get("local")),
                                 float(self.layer.vmax[j])))
        return out

    def _local_edge(self, t: float, pose) -> LocalEdge | None:
        """The planned reconnection to keep locally: the earliest triggered whose partner is not
        in range yet (one in range is done: dropped from the plan)."""
        from distrecon.control.local import LocalEdge

        me = control_point(pose, self.l)
        best = None
        for j, (tau, tp, point, stamp) in list(self.plan.items()):
            heard = self.heard.get(j)
            if heard is not None and heard["header"]["stamp"] >= stamp:
                l = self.world.projection if self.world.robots[j].dynamics == "unicycle" else 0.0
                point = control_point(heard["pose"], l)
            if math.dist(me, point) <= self.world.comm_radius_ctrl:
                del self.plan[j]
                continue
            if tp <= 0.0 or tau > t:
                continue  # not a trigger our clock has reached: nothing to keep
            if best is None or tau < best.tau:
                best = LocalEdge(self.world.ids[j], point, tau, tp)
        return best

    def _local(self, seq: int, t: float, state: dict, u_nom) -> tuple[str, dict]:
        """The local command of this tick: the nominal filtered through the local QP."""
        neighbours = self.neighbours(t)
        step = self.layer.step(t, state["pose"], u_nom, neighbours, self._local_edge(t, state["pose"]))
        rid = self.robot_id
        msg = schemas.local_command(rid, seq, t, self.layer.mode, step.command, t + self.world.local.horizon,
                                    step.status, step.fallback)
        return keys.local_cmd(rid), msg

    def _nominal(self, seq: int, t: float, pose) -> tuple[str, dict]:
        """The nominal message of this tick: the controller's step at the state's pose."""
        pose = np.asarray(pose, dtype=float).reshape(3)
        p = control_point(pose, self.l)
        u, target = nominal_output(self.nominal.step(t, pose), p, self.robot_id)
        return keys.nominal(self.robot_id), schemas.nominal(self.robot_id, seq, t, u, target)
