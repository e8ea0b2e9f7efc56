"""Sub-team coordinators, the process side's pure parts (cores/sharding.py, the shard paths of
Controller and CoordinatorCore): deciding apart from solving changes nothing; one shard is the
joint coordinator; a following shard takes the scheduling shard's decisions from the wire and
agrees with it edge for edge; a row with a robot nobody commands is ours whole; the merge of
the shards' statuses is the team's record."""

import tomllib

import numpy as np
import pytest

from distrecon.control import shards as S
from distrecon.control.controller import Controller
from distrecon.control.qp import Rows
from distrecon.control.unicycle import advance_team
from distrecon.cores.coordinator import CoordinatorCore
from distrecon.cores.sharding import ShardRole, check_shards, merge_statuses
from distrecon.protocol import keys, schemas
from distrecon.world.generate import patrol_world, to_toml
from distrecon.world.load import parse_world


def scene(n=40, seed=3):
    data = patrol_world(n, seed=seed, spacing=2.2)
    world = parse_world(tomllib.loads(to_toml(data)), source="test")
    rng = np.random.default_rng(seed)
    poses = np.array([r.start for r in world.robots], float)
    u_nom = rng.uniform(-0.5, 0.5, size=(n, 2))
    return world, poses, u_nom


def test_deciding_then_stepping_on_the_decisions_is_the_same_step():
    world, poses, u_nom = scene()
    a, b = Controller(world), Controller(world)
    for k in range(6):
        t = k * world.control.dt
        sa = a.step(t, poses, u_nom)
        events, _ = b.decide(t, poses, u_nom)
        sb = b.step(t, poses, u_nom, decided=events)
        assert np.array_equal(sa.u, sb.u) and sa.events == sb.events
        assert [(e.state, e.tau, e.tp) for e in sa.edges] == [(e.state, e.tau, e.tp) for e in sb.edges]
        poses = advance_team(poses, sa.commands, world.control.dt, np.array(world.unicycle_mask))[0]


def test_one_shard_owning_every_robot_is_the_joint_step():
    world, poses, u_nom = scene()
    a, b = Controller(world), Controller(world)
    sa = a.step(0.0, poses, u_nom)
    sb = b.step(0.0, poses, u_nom, owner=np.zeros(world.n, np.int64), shard=0)
    assert np.array_equal(sa.u, sb.u) and sb.shard["cut"] == 0 and len(sb.shard["robots"]) == world.n


def test_a_shard_commands_its_robots_only_and_the_others_zero():
    world, poses, u_nom = scene()
    owner = S.partition(poses[:, :2], 3).owner
    step = Controller(world).step(0.0, poses, u_nom, owner=owner, shard=1)
    mine = owner == 1
    assert np.array_equal(step.shard["robots"], np.flatnonzero(mine))
    assert not step.u[~mine].any() and step.u[mine].any() and step.shard["cut"] > 0


def test_a_following_shard_agrees_with_the_scheduling_shard_on_every_edge_from_the_wire():
    """Cores of two shards fed the same states: the follower restores each tick's Schedule
    (encoded and decoded as on the wire) and holds the same edge states, triggers and
    deadlines as the shard that decided them, over a closed loop with triggers."""
    world, poses, _ = scene(30, seed=5)
    cores = [CoordinatorCore(world, shard=ShardRole(i, 2)) for i in range(2)]
    decoder = schemas.Decoder.for_world(world)
    dt = world.control.dt
    triggered = 0
    for k in range(60):
        t = k * dt
        for core in cores:
            for i, rid in enumerate(world.ids):
                core.on_state(schemas.robot_state(rid, k, t, poses[i], [0, 0, 0]), t)
                core.on_nominal(schemas.nominal(rid, k, t, [0.3, 0.1], [0, 0]), t)
        zero, none = np.zeros(world.n), np.zeros(world.n, bool)
        key, sched = cores[0].decide(k, t, zero, none)
        assert key == keys.schedule()
        assert cores[1].follow(decoder.decode(schemas.encode(sched))) == k
        commands = np.zeros((world.n, 2))
        for core in cores:
            out = core.step(k, t, zero, none)
            for key, msg in out:
                if keys.kind(key)[0] == "cmd":
                    assert msg["shard"] == core.shard.index
                    assert core.owner[world.index(msg["header"]["robot"])] == core.shard.index
                    commands[world.index(msg["header"]["robot"])] = msg["v"]
        lead, follower = (c.ctrl.scheduler for c in cores)
        assert [(e.state, e.tau, e.tp, e.connected_at) for e in lead.edges] == \
               [(e.state, e.tau, e.tp, e.connected_at) for e in follower.edges]
        assert lead.window == follower.window
        assert np.array_equal(cores[0].owner, cores[1].owner)
        triggered = max(triggered, sum(e.state != "waiting" for e in lead.edges))
        poses = advance_team(poses, commands, dt, np.array(world.unicycle_mask))[0]
    assert triggered > 0  # the loop exercised the schedule, not only its start


def test_a_row_with_a_robot_held_at_zero_is_ours_whole():
    rows = Rows("safety", np.array([0, 2]), np.array([1, 3]), np.array([[1.0, 0.0], [0.0, 1.0]]),
                np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.4, 0.6]), np.array([np.inf, np.inf]), False)
    fixed = np.array([False, True, False, False])
    for u_nom in (None, np.zeros((4, 2))):
        share = S.cut_share(rows, 0, u_nom, fixed)
        assert share.lower[0] == -0.4  # its partner r1 is held at zero: the whole bound
        half = S.cut_share(rows, 0, None, None)
        assert half.lower[0] == -0.2
    assert S.cut_share(rows, 0, None, fixed).lower[1] == pytest.approx(0.3)  # r3 is free: a half


def test_robots_of_a_gone_shard_are_planned_around_as_stale():
    world, poses, _ = scene(20)
    core = CoordinatorCore(world, shard=ShardRole(0, 2))
    for i, rid in enumerate(world.ids):
        core.on_state(schemas.robot_state(rid, 0, 0.0, poses[i], [0, 0, 0]), 0.0)
    core.uncommanded = core.owner == 1
    stale = core.with_uncommanded(np.zeros(world.n), np.full(world.n, 0.05))
    assert (stale[core.owner == 1] > 0).all() and not stale[core.owner == 0].any()


@pytest.mark.parametrize("text,n,message", [
    ("x", 5, "--shard must be I/M"), ("3/2", 5, "out of range for 2 shards"), ("0/6", 5, "takes 1 to 5 shards"),
    ("1/0", 5, "takes 1 to 5"), ("-1/2", 5, "--shard must be I/M"), ("1/2/3", 5, "--shard must be I/M")])
def test_a_bad_shard_is_one_line(text, n, message):
    with pytest.raises(ValueError, match=message) as err:
        ShardRole.parse(text, n)
    assert "\n" not in str(err.value)


def test_shard_counts_are_bounded_by_the_team():
    assert check_shards(5, 5) == 5
    with pytest.raises(ValueError):
        check_shards(6, 5)


def _status(world, k, shard, robots, u, slack=0.0, status="solved", share=0.0):
    from distrecon.control.controller import ControlStep, EdgeReport

    edges = [EdgeReport((a, b), "waiting", 1.0, 0.0, slack=slack) for a, b in world.union_edges]
    step = ControlStep(t=k * 0.05, u=u, commands=u, status=status, fallback=status != "solved", solve_ms=1.0 + shard,
                       assemble_ms=0.5, edges=edges, events=[], rows={"safety": 3})
    return schemas.coord_status(k, k * 0.05, k, "adaptive_ptcbf", None, np.zeros((world.n, 2)), step, world.ids,
                                shard={"index": shard, "m": 2, "robots": [world.ids[i] for i in robots], "cut": 2,
                                       "share_slack": share})


def test_the_merge_takes_each_robots_velocity_from_its_shard_and_sums_what_adds_up():
    world, _, _ = scene(6)
    u0, u1 = np.zeros((6, 2)), np.zeros((6, 2))
    u0[[0, 1, 2]] = 1.0
    u1[[3, 4, 5]] = 2.0
    statuses = {0: _status(world, 4, 0, [0, 1, 2], u0, slack=0.1),
                1: _status(world, 4, 1, [3, 4, 5], u1, slack=0.2, status="max_iter", share=0.2)}
    merged = merge_statuses(statuses, 2, world.ids, 4, 0.2)
    schemas.Decoder.for_world(world).decode(schemas.encode(merged))  # a valid CoordStatus
    assert merged["u"] == [[1.0, 1.0]] * 3 + [[2.0, 2.0]] * 3
    assert merged["qp"]["status"] == "shard 1: max_iter" and merged["qp"]["fallback"]
    assert merged["qp"]["solve_ms"] == 2.0 and merged["qp"]["rows"] == {"safety": 6}
    assert merged["edges"][0]["slack"] == pytest.approx(0.3)
    assert merged["shard"] == {"index": -1, "m": 2, "robots": list(world.ids), "cut": 4, "share_slack": 0.2}


def test_the_merge_names_the_shards_whose_status_did_not_come():
    world, _, _ = scene(6)
    u0 = np.zeros((6, 2))
    merged = merge_statuses({0: _status(world, 1, 0, [0, 1, 2], u0)}, 2, world.ids, 1, 0.05)
    assert merged["shard"]["missing"] == [1] and merged["shard"]["robots"] == list(world.ids[:3])


def test_a_robot_past_the_band_is_handed_over_between_two_ticks_with_one_command_each_tick():
    """A robot carried across the cut changes shard at one tick: up to it the old shard alone
    commands it, from it the new shard alone; never both, never neither."""
    world, poses, _ = scene(30, seed=5)
    cores = [CoordinatorCore(world, shard=ShardRole(i, 2)) for i in range(2)]
    decoder = schemas.Decoder.for_world(world)
    part = cores[0].part
    robot = int(np.flatnonzero(part.owner == 0)[0])
    axis, cut = part.tree[0], part.tree[1]
    start = poses[robot, axis]
    senders, dt = [], world.control.dt
    for k in range(8):
        t = k * dt
        if k >= 3:  # carried past the cut and the band (a glitch of the world, as far as shards care)
            poses[robot, axis] = cut + (S.BAND + 0.5) * (1 if start <= cut else -1)
        for core in cores:
            for i, rid in enumerate(world.ids):
                core.on_state(schemas.robot_state(rid, k, t, poses[i], [0, 0, 0]), t)
        zero, none = np.zeros(world.n), np.zeros(world.n, bool)
        cores[1].follow(decoder.decode(schemas.encode(cores[0].decide(k, t, zero, none)[1])))
        sent = [core.shard.index for core in cores for key, _ in core.step(k, t, zero, none)
                if key == keys.cmd(world.ids[robot])]
        senders.append(sent)
    assert senders[:3] == [[0]] * 3 and senders[3:] == [[1]] * 5
