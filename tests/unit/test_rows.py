"""control/rows.py: each row builder against its known answer, a robot's share of a pair row,
the geometry a world derives, and the one solve with its fallback."""

import math
from pathlib import Path

import numpy as np
import pytest

from distrecon.control import rows as R
from distrecon.control.checks import invariance
from distrecon.control.laws import ReconnectionLaw
from distrecon.control.qp import QPSolution, Rows, build_qp, solve
from distrecon.control.scheduler import ACTIVE, CONNECTED, DONE, WAITING, EdgeStatus, advance
from distrecon.world.load import load_world
from distrecon.world.policy import Policy

rng = np.random.default_rng(3)


def geometry(**kw):
    args = dict(safety_radius=0.4, projection=0.0, gamma=2.0, class_k="linear", vmax=1.0, rate=20.0,
                arena=((-5.0, 5.0), (-4.0, 4.0)), obstacle_centers=[(0.0, 1.0)], obstacle_radii=[0.5],
                speed_bound="polygon", polygon_sides=12, wheels=None, slack_weight=1e4)
    return R.Geometry.build(**{**args, **kw})


def row_value(rows: Rows, u: np.ndarray) -> np.ndarray:
    """coef_i . u_i + coef_j . u_j - lower for each row (>= 0: met), u (N, 2)."""
    j = np.maximum(rows.j, 0)
    uj = np.where((rows.j >= 0)[:, None], u[j], 0.0)
    return np.einsum("ij,ij->i", rows.coef_i, u[rows.i]) + np.einsum("ij,ij->i", rows.coef_j, uj) - rows.lower


def test_two_half_shares_add_up_to_the_joint_row():
    """Decentralised barrier certificates (the form issue 32 builds on): robot i's share and
    robot j's share of each pair row, half the demand each, sum to the joint row term for term;
    and a robot that takes the whole demand with its partner's velocity known keeps the joint
    row exactly when the partner moves so."""
    geo = geometry()
    p = rng.uniform(-3, 3, size=(6, 2))
    pairs = np.array([[0, 1], [0, 2], [3, 5], [4, 5]])
    d = p[pairs[:, 0]] - p[pairs[:, 1]]
    h = np.einsum("ij,ij->i", d, d) - 0.4**2
    (joint,) = R.safety_rows(geo, pairs, d, h)
    mine, theirs = R.share(joint, 0), R.share(joint, 1)
    assert np.array_equal(mine.i, pairs[:, 0]) and np.array_equal(theirs.i, pairs[:, 1])
    assert (mine.j == -1).all() and (theirs.j == -1).all() and not mine.coef_j.any()
    np.testing.assert_array_equal(mine.coef_i, joint.coef_i)
    np.testing.assert_array_equal(theirs.coef_i, joint.coef_j)
    np.testing.assert_allclose(mine.lower + theirs.lower, joint.lower, rtol=1e-15)
    for _ in range(20):  # u meeting both shares meets the joint row
        u = rng.normal(size=(6, 2))
        if (row_value(mine, u) >= 0).all() and (row_value(theirs, u) >= 0).all():
            assert (row_value(joint, u) >= -1e-12).all()
    # the whole demand with the partner's velocity known: the same margin as the joint row
    u = rng.normal(size=(6, 2))
    whole = R.share(joint, 0, 1.0, partner_u=u)
    np.testing.assert_allclose(row_value(whole, u), row_value(joint, u), atol=1e-12)
    # a fraction per partner robot, slack and tags kept (a reconnection row shares the same way)
    law = ReconnectionLaw.for_policy(Policy.parse("adaptive_ptcbf"), 0.5, 0.9, 0.5, 2, 1e4)
    edge = EdgeStatus((0, 1), ACTIVE, tau=0.0, tp=10.0)
    hc = np.array([2.5**2 - float(d[0] @ d[0])])
    rec = R.reconnection_rows(law, p, pairs[:1], hc, 1.0, [0], [edge])
    half = R.share(rec, 1, np.full(6, 0.5))
    assert half.slacked and half.kind == "reconnect" and half.tag.tolist() == [0] and half.i.tolist() == [1]
    np.testing.assert_allclose(half.lower, 0.5 * rec.lower)


def test_safety_and_obstacle_rows_know_their_answers():
    """dh + gamma h >= 0: coefficients 2 d and -2 d, bound -gamma h; a violated pair or
    obstacle is a recovery row at 100 W; obstacles beyond their cull distance get none."""
    geo = geometry()
    p = np.array([[0.0, 0.0], [0.6, 0.0], [0.0, 0.3], [4.0, -3.0]])
    pairs = np.array([[0, 1], [0, 2]])
    d = p[pairs[:, 0]] - p[pairs[:, 1]]
    hard, recovery = R.safety_rows(geo, pairs, d, np.einsum("ij,ij->i", d, d) - 0.16)
    assert hard.coef_i.tolist() == [[-1.2, 0.0]] and hard.coef_j.tolist() == [[1.2, 0.0]]
    assert hard.lower[0] == pytest.approx(-2.0 * (0.36 - 0.16)) and not hard.slacked
    assert recovery.slacked and recovery.weight == 1e6 and recovery.i.tolist() == [0]
    # the pillar (0, 1) r 0.5: kept R_s / 2 clear, cull (v + sqrt(v^2 + gamma^2 r^2)) / gamma, v = 1 m/s
    r = 0.5 + 0.2
    assert geo.obstacle_radii.tolist() == [pytest.approx(r)]
    assert geo.obstacle_cull[0] == pytest.approx((1.0 + math.sqrt(1.0 + 4.0 * r * r)) / 2.0)
    (rows,) = R.obstacle_rows(geo, p)
    assert rows.i.tolist() == [0, 1, 2]  # robot 3 is far away
    assert rows.coef_i[0].tolist() == [0.0, -2.0] and rows.lower[0] == pytest.approx(-2.0 * (1.0 - r * r))


def test_bounds_speed_and_wheel_rows_know_their_answers():
    geo = geometry()
    p = np.array([[4.75, 0.0], [0.0, -4.5]])  # near the right wall; beyond the bottom one
    lo, hi, walls = R.bounds(geo, p)
    assert hi[0, 0] == pytest.approx(2.0 * (4.8 - 4.75)) and lo[0, 0] == pytest.approx(-2.0 * (4.75 + 4.8))
    assert lo[1, 1] == 0.0  # relaxed to admit u = 0 ...
    (wall,) = walls  # ... and a recovery row asks for u_y >= gamma (0.7) instead
    assert wall.i.tolist() == [1] and wall.coef_i.tolist() == [[0.0, 1.0]] and wall.lower[0] == pytest.approx(1.4)
    box = geometry(speed_bound="box", arena=None)
    lo, hi, walls = R.bounds(box, p, np.array([1.0, 2.0]))
    np.testing.assert_allclose(hi, [[0.5**0.5] * 2, [2 * 0.5**0.5] * 2])
    assert walls == [] and lo.tolist() == (-hi).tolist()
    assert R.speed_rows(box, np.ones(2)) == []
    (speed,) = R.speed_rows(geo, np.array([1.0, 2.0]))  # 6 face pairs per robot, at a cos(15 deg)
    assert len(speed) == 12 and speed.upper[6] == pytest.approx(2.0 * math.cos(math.pi / 12))
    np.testing.assert_allclose(speed.coef_i[:6], R.polygon_normals(12))
    # the wheel rhombus at yaw 0: |u_x +- (b / 2l) u_y| <= w, only for the robots masked in
    uni = geometry(projection=0.1, wheels=(0.1, 0.16, 1.6))
    (wheel,) = R.wheel_rows(uni, np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.3]]), np.array([True, False]),
                            scale=np.array([0.5, 1.0]))
    assert wheel.i.tolist() == [0, 0]
    np.testing.assert_allclose(wheel.coef_i, [[1.0, 0.8], [1.0, -0.8]])
    assert wheel.upper.tolist() == [0.8, 0.8] and R.wheel_rows(geometry(), np.zeros((1, 3))) == []


def test_a_worlds_geometry_is_derived_once():
    world = load_world(Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml")
    geo = R.Geometry.from_world(world)
    l, s = world.projection, world.safety
    assert geo.r_safe == world.safe_radius_ctrl and geo.wall_margin == world.wall_margin
    assert geo.wall_gamma == min(s.gamma, world.control.rate)
    assert geo.wheels == (l, 0.16, world.unicycle.wheel_speed_limit)
    assert geo.vmax == float(R.speed_bounds(world)[0].max()) and geo.recovery_weight == 100 * world.control.slack_weight
    assert geometry(class_k="cubic", gamma=0.5).wall_gamma == 10.0 and geometry(rate=None).wall_gamma == 2.0
    assert geometry(vmax=math.inf).cull_pairs == math.inf and geometry(vmax=math.inf).obstacle_cull[0] == math.inf


def test_solve_with_fallback_brakes_only_what_fails(monkeypatch):
    """Two independent clusters: when the joint solve and one cluster fail, the other is solved
    alone; a refused problem brakes every robot; split=False brakes every robot at once."""
    u_nom = np.array([[0.3, 0.0], [-0.3, 0.0], [0.2, 0.1], [0.0, 0.0]])
    p = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0], [5.8, 5.0]])
    pairs = np.array([[0, 1], [2, 3]])
    d = p[pairs[:, 0]] - p[pairs[:, 1]]
    rows = R.safety_rows(geometry(), pairs, d, np.einsum("ij,ij->i", d, d) - 0.16)
    problem = build_qp(u_nom, rows, np.full((4, 2), -1.0), np.full((4, 2), 1.0), 1e4)
    out = R.solve_with_fallback(problem, dense=True, dense_max=9)
    assert out.ok and out.status == "solved" and out.braked == [] and out.clusters == 0

    def flaky(prob, **kw):
        sol = solve(prob, **kw)
        if prob.n_robots == 4 or -0.6 in prob.q:  # the joint problem, and robots 0-1's cluster
            return QPSolution(False, "numerics", np.zeros_like(sol.u), sol.slack, sol.binding, 0.1, 0, sol.backend,
                              prob)
        return sol

    monkeypatch.setattr(R, "solve", flaky)
    out = R.solve_with_fallback(problem, dense=True, dense_max=9)
    assert not out.ok and out.braked == [0, 1] and out.clusters == 2
    assert out.status == "numerics: clusters (some braked)"
    np.testing.assert_allclose(out.u[2:], u_nom[2:], atol=1e-6)
    assert np.all(out.u[:2] == 0.0) and out.problem is problem
    out = R.solve_with_fallback(problem, dense=True, split=False)
    assert out.braked == [0, 1, 2, 3] and out.status == "numerics" and out.clusters == 0
    problem.h_u[0] = np.nan
    out = R.solve_with_fallback(problem, dense=True, dense_max=9)
    assert out.status == "invalid_problem" and out.braked == [0, 1, 2, 3] and out.problem is problem
    assert "NaN-free row bounds" in out.error and not out.slack.any()


def test_the_edge_life_cycle_one_tick_at_a_time():
    """waiting -> active (tau, h_tau, Tp fixed) -> connected -> done after the dwell; a waiting
    edge found in range connects without a trigger, but in cyclic mode only once it was apart."""
    law = ReconnectionLaw.for_policy(Policy.parse("adaptive_ptcbf"), 0.5, 0.9, 0.5, 2, 1e4)
    e = EdgeStatus((0, 1))
    assert advance(e, 0.0, -5.0, False, False, 1.0, law) == [] and e.state == WAITING
    assert advance(e, 0.1, -5.0, False, True, 1.0, law) == ["trigger"] and e.state == ACTIVE
    assert e.tau == 0.1 and e.h_tau == -5.0 and e.tp == pytest.approx(float(law.tp(-5.0)))
    assert advance(e, 0.2, 0.1, True, False, 1.0, law) == ["connected"] and e.connected_at == 0.2
    assert advance(e, 1.1, 0.1, True, False, 1.0, law) == [] and e.state == CONNECTED
    assert advance(e, 1.2, 0.1, True, False, 1.0, law) == ["done"] and e.state == DONE
    met = EdgeStatus((0, 1))
    assert advance(met, 0.0, 1.0, True, True, 0.0, law) == ["connected", "done"] and met.tau is None
    near = EdgeStatus((0, 1), apart=False)  # a cycle's first tick right after an exchange
    assert advance(near, 0.0, 1.0, True, True, 0.0, law) == ["trigger", "connected", "done"]
    held = EdgeStatus((0, 1), CONNECTED, connected_at=0.0)
    assert advance(held, 0.1, 1.0, True, False, 5.0, law, released=True) == ["done"]


@pytest.mark.parametrize("gamma,form,vmax,broken", [
    (20.0, "linear", 1.0, None), (20.1, "linear", 1.0, "gamma * dt <= 1"),
    (0.5, "cubic", 1.0, None), (1e4, "cubic", 1.0, "gamma * h^2 * dt <= 1"), (1e4, "cubic", math.inf, None),
])
def test_the_discrete_time_invariance_check(gamma, form, vmax, broken):
    out = invariance(gamma, form, 0.05, vmax, 0.4)
    assert out == broken if broken is None else out.startswith(broken)
