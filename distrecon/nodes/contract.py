"""The world contract's base (docs/world-contract.md), RobotariumABC's way: what the contract fixes
is written here once, a world implements only what is its own (the abstract methods: its loop and
clock, whose states it publishes, how a command reaches a robot). Implementations:
`nodes.world.WorldNode` (the simulators) and `bridges.ros2.bridge.Ros2Bridge` (one real robot,
every ROS 2 style); `tests/integration/test_world_contract.py` runs one suite over all of them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from distrecon.cores.world import CommandGate
from distrecon.nodes.base import Node
from distrecon.protocol import keys, schemas, team
from distrecon.transport.bus import Bus
from distrecon.world.model import World


class WorldContract(Node, ABC):
    """Shared: the command gate (cores/world.py) and its counters, the subscriptions commands
    (and the shards' Schedules) arrive on, decoding them, taking one at once (realtime), the
    watchdog acting the moment it changes a robot's command, a robot's state as published."""

    def __init__(self, world: World, bus: Bus, name: str, robot: str = "*", latest: frozenset[str] = frozenset(),
                 lockstep: bool = False):
        """robot: whose commands this world takes ("*": every robot's); latest as `Node`'s;
        lockstep: the world's clock is (its gate keeps a sharded command waiting for its Schedule)."""
        super().__init__(world, bus, name, latest)
        self.gate = CommandGate(world, lockstep=lockstep)
        self.commanded = robot  # whose commands this world takes ("*": every robot's)
        # every command is judged and counted (the world contract): none is superseded unread;
        # one subscription for all the channel delivers to a world, so its markers come in order
        if world.runtime.aux == "channel":
            self.subscribe(keys.aux_inbox(keys.WORLD))
        else:  # a coordinator's commands one by one, or a tick's as one TeamCommand (protocol/team.py)
            self.subscribe(keys.cmd(robot))
            self.subscribe(keys.team_cmd())
            self.subscribe(keys.team_cmd("*"))
        if world.local.enabled:  # the robots' own agents: their local safety layer
            self.subscribe(keys.local_cmd(robot))
        self.subscribe(keys.schedule())  # sharded runs: which shard owns which robot, by tick

    # --- a world's own --------------------------------------------------------------------------
    @abstractmethod
    def run(self) -> int:
        """The world's loop, lockstep or realtime, until its part of the run ends: 0, or 1."""

    @abstractmethod
    def _publish_states(self, k: int, stamp: float) -> None:
        """The states of tick k (run time `stamp`, s) that this world owns (`_publish_state`)."""

    @abstractmethod
    def actuate(self, i: int, v) -> None:
        """Put robot i's command in force, v (2,) (the gate's: within the robot's limits), into its
        actuators now."""

    # --- the contract's, shared -----------------------------------------------------------------
    def _commands(self, key: str, payload: bytes) -> list[dict]:
        """The decoded commands a message brings (a coordinator's or, on a local key, an agent's),
        in order, or on coord/schedule its Schedule (`_schedule`); [] for anything else
        (refusals are counted). A TeamCommand is decoded once and brings its rows, each the
        Command it stands for (`team.rows`), only this world's robot's if it has one."""
        kind = keys.kind(key)[0]
        if kind == "team_cmd":
            return self._team_commands(key, payload)
        if kind == "local" and self.world.local.enabled:
            msg = self.decode(key, payload, schemas.LOCAL_COMMAND)
        elif kind == "schedule":
            msg = self.decode(key, payload, schemas.SCHEDULE)
        elif kind == "cmd":
            msg = self.decode(key, payload, schemas.COMMAND)
        else:
            return []
        return [] if msg is None else [msg]

    def _team_commands(self, key: str, payload: bytes) -> list[dict]:
        """A TeamCommand's Commands (`_commands`); one whose robots are not the world's is refused
        and counted as a decoder's refusal is (rejected.team_shape): none of it acts."""
        msg = self.decode(key, payload, schemas.TEAM_COMMAND)
        if msg is None:
            return []
        try:
            rows = team.rows("team_cmd", msg, self.world.ids)
        except schemas.Rejected as exc:
            self.refused(exc, key)
            return []
        return [cmd for _, cmd in rows if self.commanded in ("*", cmd["header"]["robot"])]  # a bridge: its robot's

    def _schedule(self, msg: dict, now: float) -> list[int]:
        """A decoded Schedule to the gate at run time `now` (s): the robots whose commands it let
        act (held ones: lockstep; their commands in force are the gate's)."""
        released = self.isolated(self.gate.on_schedule, msg, now)
        self._gate_counters()
        return released or []

    def _offer_local(self, msg: dict, now: float, immediate: bool = False) -> int | None:
        i = self.isolated(self.gate.offer_local, msg, now, immediate)
        self._gate_counters()
        return i

    def _offer(self, msg: dict, now: float) -> int | None:
        i = self.isolated(self.gate.offer, msg, now)
        self._gate_counters()
        return i

    def _gate_counters(self) -> None:
        for k, v in self.gate.counters.items():
            self.counters[k] = v

    def take(self, msg: dict, now: float) -> int | None:
        """Realtime: a decoded command (`_commands`) taken at run time `now` (s). The gate judges
        it; an accepted coordinator command acts at once, an accepted local one at once if no
        coordinator command is in force (`actuate`). Returns the robot's index if the gate
        accepted it, else None (counted). A Schedule (`_schedule`): every robot whose command it
        let act gets it at once; None."""
        if msg["schema"] == schemas.SCHEDULE:
            for i in self._schedule(msg, now):
                self.actuate(i, self.gate.command(i))
            return None
        if msg["schema"] == schemas.LOCAL_COMMAND:
            i = self._offer_local(msg, now, immediate=True)
            if i is not None and self.gate.held(i):
                self.actuate(i, self.gate.command(i))
            return i
        i = self._offer(msg, now)
        if i is not None:
            self.actuate(i, self.gate.command(i))
        return i

    def _watchdog(self, now: float) -> None:
        """The watchdog (and the local layer) at run time `now` (s): a robot whose command in
        force it changed (stopped, handed to its local command, or that one lapsing) gets the new
        one at once (`actuate`)."""
        for i in self.gate.watchdog(now):
            self.actuate(i, self.gate.command(i))
        self._gate_counters()

    def _publish_state(self, i: int, k: int, stamp: float, pose, twist) -> None:
        """Robot i's state of tick k: `pose` (3,) m, m, rad and `twist` (3,) m/s, m/s, rad/s, world
        frame, with what the gate says of its commands (`CommandGate.robot_state`)."""
        self.publish(keys.state(self.world.ids[i]), self.gate.robot_state(i, k, stamp, pose, twist))
