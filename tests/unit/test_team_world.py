"""The world's side of team messages (protocol/team.py), node logic over a MemoryBus: the gate's
TeamState stands for exactly its per-robot RobotStates (a world with `team` publishes it, one
message a tick), a TeamCommand is judged row by row exactly as its per-robot Commands arriving
alone (the gate, its counters, a lockstep tick's commands), a bridge takes its own robot's row
only, and a malformed TeamCommand is refused and counted with nothing of it applied."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from distrecon.cores.world import CommandGate
from distrecon.nodes.base import Clock
from distrecon.nodes.contract import WorldContract
from distrecon.nodes.world import WorldNode
from distrecon.protocol import keys, schemas, team
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.load import load_world

ROOT = Path(__file__).resolve().parents[2]
WORLD = load_world(ROOT / "worlds" / "patrol5.toml", overrides={"engine": "kinematic", "runtime.aux": "direct"})
LOCAL = load_world(ROOT / "worlds" / "patrol5.toml", overrides={
    "engine": "kinematic", "runtime.aux": "direct", "local.enabled": True, "robots.*.dynamics": "single_integrator"})
DT = WORLD.control.dt


def _commands(world, tick: int, v=(0.1, 0.0), modes=None, valid_until=None, robots=None):
    """The Commands of `tick` to `robots` (indices, default every one), per robot and as one
    TeamCommand: (per-robot [(key, payload)], team (key, payload))."""
    robots = list(range(world.n)) if robots is None else robots
    modes = modes or [world.robots[i].dynamics for i in robots]
    until = [tick * DT + 0.3 if valid_until is None else valid_until] * len(robots)
    vs = [list(v)] * len(robots)
    one = [(keys.cmd(world.ids[i]), schemas.encode(schemas.command(world.ids[i], tick, tick * DT, mode, vv, tick,
                                                                   valid_until=u)))
           for i, mode, vv, u in zip(robots, modes, vs, until)]
    msg = team.team_command("coordinator", tick, tick * DT, robots, modes, vs, until)
    return one, (keys.team_cmd(), schemas.encode(msg))


def _drain(node) -> list[dict]:
    """The commands waiting in the node's inbox, as its loops take them in (`_commands`)."""
    out = []
    while (ev := node.next_event(0.0)) is not None:
        if ev[0] == "msg":
            out.extend(node._commands(ev[1], ev[2]))
    return out


def _gate_facts(gate: CommandGate) -> tuple:
    return tuple(np.copy(a).tolist() for a in (gate.current, gate.last_rx, gate.last_tick, gate.valid_until,
                                              gate.since, gate.heard_tick, gate.heard_at, gate.stopped,
                                              gate.on_local, gate.halted))


# --- (a) the TeamState ---------------------------------------------------------------------------

def test_the_gates_team_state_is_its_robot_states_row_by_row():
    gate = CommandGate(LOCAL)
    mode = "single_integrator"
    gate.offer(schemas.command("r1", 0, 0.0, mode, [0.2, 0.0], 0, valid_until=2.0), 0.0)  # acts
    gate.offer(schemas.command("r2", 0, 0.0, mode, [0.1, 0.1], 0, valid_until=0.2), 0.0)  # the watchdog stops it
    gate.offer(schemas.command("r3", 3, 0.15, "unicycle", [0.1, 0.0], 3), 0.15)  # heard, refused: wrong mode
    gate.offer(schemas.command("r4", 0, 0.0, mode, [0.3, 0.0], 0, valid_until=0.2), 0.0)
    gate.offer_local(schemas.local_command("r4", 4, 0.2, mode, [0.0, 0.1], 1.0, "solved", False), 0.2)
    decoder = schemas.Decoder.for_world(LOCAL)
    poses, twists = np.arange(15.0).reshape(5, 3) / 10, np.arange(15.0).reshape(5, 3) / 100
    for now, k in ((0.1, 2), (0.25, 5)):  # before the stops (no robot local), after (r4 on its local command)
        gate.commands(now)
        decoded = decoder.decode(schemas.encode(gate.team_state(k, now, poses, twists)), schemas.TEAM_STATE)
        assert team.rows("team_state", decoded, LOCAL.ids) == [
            (keys.state(rid), gate.robot_state(i, k, now, poses[i].tolist(), twists[i].tolist()))
            for i, rid in enumerate(LOCAL.ids)]
    assert gate.on_local[3] and gate.stopped[1] and not gate.on_local[1] and gate.counters["watchdog_stops"] == 1


def test_a_team_world_publishes_one_team_state_a_tick_and_counts_every_robots():
    hub = MemoryHub()
    node = WorldNode(WORLD, MemoryBus(hub), Clock("lockstep"), require=(), team=True)
    got = []
    MemoryBus(hub).subscribe("**", lambda key, payload: got.append(key))
    node._publish_states(0, 0.0)
    assert got == [keys.team_state()] and node.counters["states_published"] == WORLD.n
    per_robot = WorldNode(WORLD, MemoryBus(MemoryHub()), Clock("lockstep"), require=())
    per_robot._publish_states(0, 0.0)
    assert [k for k, _ in per_robot.bus.hub.published] == [keys.state(r) for r in WORLD.ids]


# --- (b) a TeamCommand is its Commands, one by one ----------------------------------------------

def _two_worlds(clock: str):
    """A world node given per-robot Commands and one given TeamCommands, each with a sender."""
    nodes = []
    for _ in range(2):
        hub = MemoryHub()
        nodes.append((WorldNode(WORLD, MemoryBus(hub), Clock(clock), require=()), MemoryBus(hub)))
    return nodes


def _ticks():
    """Tick by tick, the commands both worlds get: accepted ones, a repeat, wrong modes, an
    expired one, an older tick after a newer (reordered), a team message of some robots only."""
    uni = "unicycle"
    return [
        (1, [_commands(WORLD, 1)]),
        (2, [_commands(WORLD, 2, modes=[uni, "single_integrator", uni, "single_integrator", uni]),
             _commands(WORLD, 2)]),  # a repeat of its tick, now of the right modes
        (3, [_commands(WORLD, 4, robots=[4, 0]), _commands(WORLD, 3, robots=[0, 1, 2, 3, 4])]),  # reordered for 0, 4
        (4, [_commands(WORLD, 4, valid_until=0.01, robots=[1, 2])]),  # expired; 0, 3, 4: the watchdog later
    ]


def test_a_realtime_world_takes_a_team_command_as_its_commands_arriving_alone():
    (single, s_bus), (teamed, t_bus) = _two_worlds("realtime")
    for node in (single, teamed):
        node.state_sent_at = {k: 0.0 for k in range(6)}  # every command's latency is sampled
    for k, messages in _ticks():
        for one, whole in messages:
            for key, payload in one:
                s_bus.publish(key, payload)
            t_bus.publish(*whole)
        now = k * DT
        taken = [_drain(single), _drain(teamed)]
        assert taken[0] == taken[1] and len(taken[0]) == sum(len(one) for one, _ in messages)
        for node, msgs in zip((single, teamed), taken):
            for msg in msgs:
                node._realtime_take(msg, now, now)
            node._watchdog(now + 0.6 if k == 4 else now)
    assert _gate_facts(single.gate) == _gate_facts(teamed.gate)
    assert single.counters == teamed.counters and list(single.latency) == list(teamed.latency)
    assert single.engine.commands.tolist() == teamed.engine.commands.tolist()
    c = teamed.counters
    assert (c["rejected.wrong_mode"], c["rejected.reordered"], c["rejected.expired"]) == (2, 2, 2)
    assert c["watchdog_stops"] == WORLD.n and len(teamed.latency) == 5 + (3 + 5) + (2 + 3)
    assert not any(name.startswith("rejected.") and name not in ("rejected.wrong_mode", "rejected.reordered",
                                                                "rejected.expired") for name in c)


def test_a_lockstep_tick_counts_a_team_commands_rows_as_its_commands():
    (single, s_bus), (teamed, t_bus) = _two_worlds("lockstep")
    for k, messages in _ticks():
        got = [{}, {}]
        for one, whole in messages:
            for key, payload in one:
                s_bus.publish(key, payload)
            t_bus.publish(*whole)
        for node, g in zip((single, teamed), got):
            for msg in _drain(node):
                node._lockstep_take(msg, k, k * DT, g, set())
        assert got[0] == got[1]
        assert sorted(got[1]) == {1: [0, 1, 2, 3, 4], 2: [0, 1, 2, 3, 4], 3: [0, 1, 2, 3, 4], 4: []}[k]
    assert _gate_facts(single.gate) == _gate_facts(teamed.gate) and single.counters == teamed.counters
    assert teamed.counters["rejected.wrong_tick"] == 2  # tick 4's for robots 4, 0 during tick 3


def test_a_shards_team_command_arrives_on_its_key_too():
    (node, bus), _ = _two_worlds("realtime")
    msg = team.team_command("coordinator", 1, DT, [2], ["unicycle"], [[0.1, 0.0]], [1.0], shard=1)
    bus.publish(keys.team_cmd(1), schemas.encode(msg))
    assert [(m["header"]["robot"], m["shard"]) for m in _drain(node)] == [("r3", 1)]


class _Bridge(WorldContract):
    """A world of one robot's commands (as a robot bridge is), nothing else of its own."""

    def run(self) -> int:
        return 0

    def _publish_states(self, k: int, stamp: float) -> None:
        pass

    def actuate(self, i: int, v) -> None:
        pass


def test_a_bridge_takes_its_own_robots_row_only_and_refuses_none_of_the_others():
    hub = MemoryHub()
    bridge = _Bridge(WORLD, MemoryBus(hub), "bridge/r2", robot="r2")
    one, whole = _commands(WORLD, 1)
    MemoryBus(hub).publish(*whole)
    taken = _drain(bridge)
    assert taken == [schemas.command("r2", 1, DT, "unicycle", [0.1, 0.0], 1, valid_until=DT + 0.3)]
    assert bridge.take(taken[0], DT) == 1 and bridge.gate.applied(1) == (1, DT)
    assert not any(name.startswith("rejected.") for name in bridge.counters)


# --- (c) a malformed TeamCommand ------------------------------------------------------------------

def _raw_team(robots, modes, v, until) -> bytes:
    msg = {"schema": schemas.TEAM_COMMAND, "header": schemas.header("coordinator", 1, DT), "robots": robots,
           "mode": modes, "v": v, "tick": 1, "valid_until": until}
    return schemas.encode(msg)


def test_a_malformed_team_command_is_refused_and_counted_and_nothing_of_it_acts():
    (node, bus), _ = _two_worlds("realtime")
    untouched = _gate_facts(node.gate)
    uni = "unicycle"
    bus.publish(keys.team_cmd(), _raw_team([0, 1, 2], [uni, uni], [[0.1, 0.0]] * 3, [1.0] * 3))  # unequal columns
    bus.publish(keys.team_cmd(), _raw_team([0, 7], [uni, uni], [[0.1, 0.0]] * 2, [1.0] * 2))  # no robot 7
    assert _drain(node) == []
    assert node.counters["rejected.team_shape"] == 1 and sum(
        v for name, v in node.counters.items() if name.startswith("rejected.")) == 2
    # a robot index the decoder's bounds let through (a decoder of any team size) is the rows' to refuse
    limits = dataclasses.replace(schemas.Limits.for_world(WORLD), n_robots=None)
    node.decoder = schemas.Decoder(WORLD.ids, limits=limits)
    bus.publish(keys.team_cmd(), _raw_team([0, 7], [uni, uni], [[0.1, 0.0]] * 2, [1.0] * 2))
    assert _drain(node) == [] and node.counters["rejected.team_shape"] == 2
    assert _gate_facts(node.gate) == untouched
