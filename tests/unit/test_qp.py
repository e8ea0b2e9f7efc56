"""The joint QP: known answers, exact culling, the sparse pattern, and bad input."""

import numpy as np
import pytest
from helpers import two_robot_dict, world_from

from distrecon.control import barriers
from distrecon.control.controller import Controller
from distrecon.control.qp import QPError, build_qp, cbf_rows, solve

FREE = (np.full((2, 2), -np.inf), np.full((2, 2), np.inf))


@pytest.mark.parametrize("dense", [True, False])
def test_head_on_pair_known_answer(dense):
    """Two robots 2 m apart driving at each other at 1 m/s, R_s = 1, gamma = 1: the safety
    row -4 u0x + 4 u1x >= -3 binds and splits symmetrically, u = +-0.375 m/s."""
    p = np.array([[-1.0, 0.0], [1.0, 0.0]])
    pairs = np.array([[0, 1]])
    rows = [cbf_rows("safety", pairs, barriers.safety_grad(p, pairs), barriers.safety_h(p, pairs, 1.0))]
    sol = solve(build_qp(np.array([[1.0, 0.0], [-1.0, 0.0]]), rows, *FREE, 1e4), dense=dense)
    assert sol.ok and sol.binding.all()
    assert np.allclose(sol.u, [[0.375, 0.0], [-0.375, 0.0]], atol=1e-6)


@pytest.mark.parametrize("dense", [True, False])
def test_one_reconnection_row_analytic(dense):
    """min ||u - u_nom||^2 s.t. a.u >= b has u = u_nom + max(0, b - a.u_nom) a / ||a||^2."""
    p = np.array([[-2.0, 0.5], [2.5, -1.0]])
    pairs = np.array([[0, 1]])
    u_nom = np.array([[0.3, -0.2], [0.1, 0.4]])
    decay = np.array([-7.0])  # the row asks for dh_c >= 7
    rows = [cbf_rows("reconnect", pairs, barriers.comm_grad(p, pairs), decay, slacked=True, tag=np.array([0]))]
    sol = solve(build_qp(u_nom, rows, *FREE, 1e4), dense=dense)
    gi, gj = barriers.comm_grad(p, pairs)
    a = np.concatenate([gi[0], gj[0]])
    b = 7.0
    expected = u_nom.reshape(-1) + max(0.0, b - a @ u_nom.reshape(-1)) * a / (a @ a)
    assert np.allclose(sol.u.reshape(-1), expected, atol=1e-6)
    assert sol.slack.max() < 1e-7


def test_slack_is_used_only_when_the_row_cannot_be_met():
    p = np.array([[-3.0, 0.0], [3.0, 0.0]])
    pairs = np.array([[0, 1]])
    rows = [cbf_rows("reconnect", pairs, barriers.comm_grad(p, pairs), np.array([-100.0]), slacked=True)]
    box = (np.full((2, 2), -1.0), np.full((2, 2), 1.0))
    sol = solve(build_qp(np.zeros((2, 2)), rows, *box, 1e4), dense=True)
    # dh_c = -2 d.(u0 - u1) <= 2 * 6 * 2 = 24 at full speed: 76 of the 100 must be slack
    assert sol.slack[0] == pytest.approx(76.0, rel=1e-5)
    assert np.allclose(sol.u, [[1.0, 0.0], [-1.0, 0.0]], atol=1e-5)


def random_team(rng, n):
    d = two_robot_dict(speed=1.0, rate=20.0)
    d["arena"] = {"x": [-20.0, 20.0], "y": [-20.0, 20.0]}
    d["safety"] = {"radius": 0.5, "gamma": 1.0}
    pts = []
    while len(pts) < n:
        q = rng.uniform(-8, 8, size=2)
        if all(np.linalg.norm(q - o) > 0.6 for o in pts):
            pts.append(q)
    d["robots"] = [{"id": f"r{k}", "start": [float(q[0]), float(q[1]), 0.0], "dynamics": "single_integrator",
                    "speed_limit": 1.0} for k, q in enumerate(pts)]
    d["reconnection"]["union_graph"] = [["r0", "r1"]]
    d["reconnection"]["policy"] = "nominal"
    return world_from(d), np.array(pts)


def test_culling_gives_the_same_answer_as_all_pairs():
    rng = np.random.default_rng(11)
    for trial in range(5):
        world, pts = random_team(rng, 30)
        ctrl = Controller(world)
        u_nom = rng.normal(size=(30, 2))
        poses = np.concatenate([pts, np.zeros((30, 1))], axis=1)
        culled = ctrl.step(0.0, poses, u_nom)
        ctrl_all = Controller(world)
        ctrl_all.cull_pairs = 1e9  # keep every pair
        full = ctrl_all.step(0.0, poses, u_nom)
        assert full.rows["safety"] == 30 * 29 // 2 and culled.rows.get("safety", 0) < full.rows["safety"]
        assert np.allclose(culled.u, full.u, atol=1e-5)


def test_robots_on_an_axis_keep_the_sparse_pattern():
    """A coordinate difference of exactly 0 must stay an explicit entry of G."""
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])  # pairs with dy = 0 and dx = 0
    pairs = np.array([[0, 1], [1, 2], [0, 2]])
    rows = [cbf_rows("safety", pairs, barriers.safety_grad(p, pairs), barriers.safety_h(p, pairs, 0.5))]
    u_nom = np.array([[1.0, 0.0], [-1.0, 0.5], [0.0, -1.0]])
    prob = build_qp(u_nom, rows, np.full((3, 2), -np.inf), np.full((3, 2), np.inf), 1e4)
    G = prob.g_csc()
    assert G.nnz == 3 * 4  # four entries per pair row, zeros included
    assert np.count_nonzero(G.data) < G.nnz
    dense, sparse = solve(prob, dense=True), solve(prob, dense=False)
    assert dense.ok and sparse.ok and np.allclose(dense.u, sparse.u, atol=1e-6)


def test_invalid_problems_never_reach_the_solver():
    p = np.array([[-1.0, 0.0], [1.0, 0.0]])
    pairs = np.array([[0, 1]])
    rows = [cbf_rows("safety", pairs, barriers.safety_grad(p, pairs), np.array([np.nan]))]
    prob = build_qp(np.zeros((2, 2)), rows, *FREE, 1e4)
    with pytest.raises(QPError, match="NaN") as info:
        solve(prob, dense=True)
    assert info.value.problem is prob  # carried for replay


def test_nan_input_is_rejected_with_a_clear_error():
    world = world_from(two_robot_dict())
    ctrl = Controller(world)
    poses = np.array([[-2.5, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    with pytest.raises(ValueError, match="poses is not finite for robot.*r2"):
        ctrl.step(0.0, poses, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="u_nom must have shape"):
        ctrl.step(0.0, poses[:, :2], np.zeros(2))
    with pytest.raises(ValueError, match="time"):
        ctrl.step(float("inf"), np.zeros((2, 3)), np.zeros((2, 2)))


def test_overlapping_robots_get_a_recovery_row_not_an_empty_feasible_set():
    """Robots already inside R_s of each other, boxed in by the speed limit: the safety row
    cannot be met. It becomes a recovery row: the QP stays feasible and the pair moves apart as
    fast as the limits allow, counted as a recovery, not a fallback."""
    world = world_from(two_robot_dict(2.0, speed=0.01))
    ctrl = Controller(world)
    poses = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])  # 0.1 m apart, R_s = 0.3 m
    step = ctrl.step(0.0, poses, np.zeros((2, 2)))
    assert step.status == "solved" and not step.fallback and ctrl.fallbacks == 0
    assert step.recovery == {"safety": 1} and step.recovering == [0, 1]
    inscribed = 0.01 * np.cos(np.pi / 16)
    np.testing.assert_allclose(step.u, [[-inscribed, 0.0], [inscribed, 0.0]], atol=1e-6)  # apart, at full speed
    assert step.slack_total < 1e-6  # recovery slack is not reconnection slack


def test_a_robot_outside_the_arena_is_brought_back_and_the_team_moves_on():
    """r1 0.5 m beyond the upper wall (a delayed state): its wall bound would exclude every u it
    has. It gets a wall recovery row (inward at full speed); the other robots keep their task."""
    from pathlib import Path

    from distrecon.world.load import load_world
    from distrecon.world.policy import Policy

    world = load_world(Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml")
    ctrl = Controller(world, Policy.parse("nominal"))
    poses = np.array([r.start for r in world.robots])
    poses[0] = [0.0, world.arena.y[1] + 0.5, np.pi / 2]
    u_nom = np.tile([[0.2, 0.1]], (5, 1))
    step = ctrl.step(0.0, poses, u_nom)
    assert step.status == "solved" and not step.fallback and step.recovery == {"wall": 1}
    assert step.u[0, 1] < -0.5  # back in, fast
    assert np.linalg.norm(step.u[2:] - u_nom[2:], axis=1).max() < 1e-3


def test_a_failed_joint_solve_brakes_only_the_cluster_that_fails(monkeypatch):
    """The joint QP fails (numerics); its independent clusters are solved alone and only the
    robots of a cluster that fails again are braked: the rest of the team moves on."""
    from pathlib import Path

    from distrecon.control import rows as rows_module
    from distrecon.control.qp import QPSolution, solve as real_solve
    from distrecon.world.load import load_world
    from distrecon.world.policy import Policy

    world = load_world(Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml")
    ctrl = Controller(world, Policy.parse("nominal"))
    # r1 and r2 close in the middle: one cluster of two; the others alone in the corners
    poses = np.array([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0], [-3.4, 1.9, 0.0], [3.3, 1.9, 0.0], [-3.4, -1.9, 0.0]])
    u_nom = np.tile([[0.05, -0.02]], (5, 1))

    def flaky(problem, **kw):
        if problem.n_robots == 5 or problem.n_robots == 2:  # the joint problem, and r1-r2's cluster
            sol = real_solve(problem, **kw)
            return QPSolution(False, "numerics", np.zeros_like(sol.u), sol.slack, sol.binding, 0.1, 0, sol.backend,
                              problem)
        return real_solve(problem, **kw)

    monkeypatch.setattr(rows_module, "solve", flaky)
    step = ctrl.step(0.0, poses, u_nom)
    assert step.fallback and step.fallback_robots == [0, 1] and step.clusters == 4
    assert np.all(step.u[:2] == 0.0)
    np.testing.assert_allclose(step.u[2:], u_nom[2:], atol=1e-4)


def test_clusters_solved_alone_give_the_joint_answer():
    """The problem separates: solving each cluster alone is the joint optimum."""
    from distrecon.control.qp import solve

    rng = np.random.default_rng(11)
    world, pts = random_team(rng, 20)
    ctrl = Controller(world)
    poses = np.concatenate([pts, np.zeros((20, 1))], axis=1)
    ctrl.step(0.0, poses, rng.normal(size=(20, 2)))
    problem = ctrl.last_problem
    joint = solve(problem, dense=False)
    clusters = problem.clusters()
    assert len(clusters) > 1
    for robots in clusters:
        part = solve(problem.restrict(robots), dense=False)
        np.testing.assert_allclose(part.u, joint.u[robots], atol=1e-5)


def test_a_stale_robot_does_not_freeze_the_team():
    """r2's state is 1 s old: its disc grows by 1.25 m, more than its separation from r1. The QP
    stays feasible (r1 gets a recovery row: away from r2's grown disc), r2 is commanded zero,
    the rest move on."""
    from pathlib import Path

    from distrecon.world.load import load_world
    from distrecon.world.policy import Policy
    world = load_world(Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml")
    ctrl = Controller(world, Policy.parse("nominal"))  # safety rows only: the others are free
    poses = np.array([r.start for r in world.robots])
    poses[0, :2] = poses[1, :2] + [0.8, 0.0]  # r1 0.8 m from r2
    u_nom = np.tile([[0.3, 0.1]], (5, 1))
    stale = np.zeros(5)
    stale[1] = 1.0
    step = ctrl.step(0.0, poses, u_nom, stale_age=stale)
    assert step.status == "solved" and not step.fallback
    assert np.allclose(step.u[1], 0.0, atol=1e-7)
    assert np.linalg.norm(step.u[4] - u_nom[4]) < 1e-3  # r5, far from everyone, is free
    d = poses[3, :2] - poses[1, :2]  # r4 (1.9 m from r2) keeps clear of r2's grown disc
    assert d @ step.u[3] > d @ u_nom[3]
    two = stale.copy()
    two[2] = 1.0
    assert not ctrl.step(0.05, poses, u_nom, stale_age=two).fallback


def test_verlet_pairs_and_reused_setups_give_the_fresh_answer():
    """The pair list kept between KD-tree queries, and PIQP's setup kept while the pattern is
    unchanged, must give the answer of a fresh query and a fresh setup, tick by tick."""
    rng = np.random.default_rng(4)
    world, pts = random_team(rng, 25)
    fast, fresh = Controller(world), Controller(world)
    poses = np.concatenate([pts, np.zeros((25, 1))], axis=1)
    for k in range(40):
        u_nom = rng.normal(size=(25, 2)) * 0.5
        fresh._verlet = None
        fresh.solver = type(fresh.solver)(fresh.dense)
        a, b = fast.step(k * 0.05, poses, u_nom), fresh.step(k * 0.05, poses, u_nom)
        assert np.allclose(a.u, b.u, atol=1e-5), k
        poses[:, :2] += 0.05 * a.u
    assert fast.solver.updates > 0 and fast.solver.setups < 40


def test_speed_rows_follow_the_speed_scale_from_tick_to_tick():
    """The controller keeps the speed polygon's rows while the limits stay the same: a scale
    that changes and changes back gives each tick the rows a fresh controller builds."""
    from distrecon.control.qp import KINDS

    world = world_from(two_robot_dict(policy="nominal"))
    poses = np.array([[-2.5, 0.0, 0.0], [2.5, 0.0, 0.0]])
    kept = Controller(world)
    speed = KINDS.index("speed")
    for k, scale in enumerate(([1.0, 1.0], [0.5, 1.0], [0.5, 1.0], [1.0, 0.25], [1.0, 1.0])):
        t = k * world.control.dt
        kept.step(t, poses, np.zeros((2, 2)), speed_scale=scale)
        fresh = Controller(world)
        fresh.step(t, poses, np.zeros((2, 2)), speed_scale=scale)
        a, b = kept.last_problem, fresh.last_problem
        rows = a.row_code == speed
        assert rows.sum() == 2 * 8  # 16 sides: 8 two-sided rows per robot
        np.testing.assert_array_equal(a.h_u[rows], b.h_u[b.row_code == speed])
        np.testing.assert_array_equal(a.h_l[rows], b.h_l[b.row_code == speed])
        assert a.h_u[rows][:8].max() == pytest.approx(3.0 * scale[0] * np.cos(np.pi / 16))


def _fields(problem) -> dict:
    return {k: v for k, v in problem.__dict__.items() if k != "memo"}


def test_the_assembler_builds_what_build_qp_builds_and_shares_only_the_structure():
    """A QPAssembler's problems, tick after tick with the structure kept, changed and back,
    are entry for entry those of a fresh build_qp; problems of one structure share its arrays
    (read-only) and PIQP's setup, and a new structure gets new ones."""
    from distrecon.control.qp import QPAssembler, Solver, single_rows

    rng = np.random.default_rng(7)
    pairs = np.array([[0, 1], [0, 2], [1, 2]])

    def rows_of(structure: int) -> list:
        p = rng.normal(size=(3, 2))
        rows = [cbf_rows("safety", pairs, barriers.safety_grad(p, pairs), rng.normal(size=3))]
        if structure >= 1:  # a slacked, tagged group
            rows.append(cbf_rows("reconnect", pairs[:2], barriers.comm_grad(p, pairs[:2]), rng.normal(size=2),
                                 slacked=True, tag=np.array([0, 1])))
        if structure >= 2:  # a single-robot group with a weight of its own
            rows.append(single_rows("speed", np.array([2]), rng.normal(size=(1, 2)), [-1.0], [1.0]))
        return rows

    assembler, solver = QPAssembler(), Solver(dense=True)
    last = None
    for structure in (0, 0, 1, 1, 1, 2, 0, 0):
        rows, u_nom = rows_of(structure), rng.normal(size=(3, 2))
        x_l, x_u = np.full((3, 2), -2.0), np.full((3, 2), 2.0)
        got, fresh = assembler.build(u_nom, rows, x_l, x_u, 1e4), build_qp(u_nom, rows, x_l, x_u, 1e4)
        for name, value in _fields(fresh).items():
            np.testing.assert_array_equal(getattr(got, name), value, err_msg=name)
        assert got.count_rows() == fresh.count_rows()
        np.testing.assert_array_equal(got.recovery_mask(), fresh.recovery_mask())
        got.validate()
        if last is not None:
            shared = last[0] == structure
            assert (got.g_row is last[1].g_row and got.p_diag is last[1].p_diag) is shared
        assert not got.g_row.flags.writeable and not got.row_code.flags.writeable
        setups = solver.setups
        solver.solve(got)
        assert solver.setups == setups + (last is None or last[0] != structure)
        last = (structure, got)


def test_a_replaced_array_is_checked_again():
    """The structure's checks are kept for the arrays they were made on: a problem whose
    pattern is replaced by a bad one is refused, not passed on a kept verdict."""
    p = np.array([[-1.0, 0.0], [1.0, 0.0]])
    pairs = np.array([[0, 1]])
    prob = build_qp(np.zeros((2, 2)), [cbf_rows("safety", pairs, barriers.safety_grad(p, pairs), np.ones(1))],
                    *FREE, 1e4)
    prob.validate()
    prob.g_col = np.array([0, 1, 2, 99])
    with pytest.raises(QPError, match="pattern indices"):
        prob.validate()
