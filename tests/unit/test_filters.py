"""distrecon.filters: the functional safety and reconnection filters, pinned by known answers.

Two robots heading at each other stop at R_s; a nominal that breaks no row comes back unchanged;
the filter gives known answers (closed forms, and PIQP's pinned); the reconnection
filter meets the prescribed time and its closed form (docs/design.md, section 7); unicycle
commands respect the wheel limits; bad parameters name themselves.
"""

import math

import numpy as np
import pytest

from distrecon.control.feasibility import reconnection_fraction
from distrecon.control.laws import adaptive_tp, ft_bound
from distrecon.control.unicycle import advance_team
from distrecon.filters import (ACTIVE, DONE, FilterStatus, reconnection_filter, si_barrier_certificate,
                               uni_barrier_certificate)

rng = np.random.default_rng(11)
L, B, W = 0.1, 0.16, 1.6  # projection, track, wheel limit of the diffbot


def test_two_robots_heading_at_each_other_stop_at_the_safety_distance():
    R_s, dt = 0.4, 0.05
    safe = si_barrier_certificate(R_s, gamma=2.0, max_speed=1.0, dt=dt)
    x = np.array([[-1.0, 0.0], [1.0, 0.0]])
    closest = math.inf
    for _ in range(120):
        u, status = safe(x, np.array([[1.0, 0.0], [-1.0, 0.0]]))
        x = x + dt * u
        closest = min(closest, status.min_distance)
    gap = float(np.linalg.norm(x[0] - x[1]))
    assert status.ok and status.binding.get("safety") == 1
    assert R_s - 1e-6 <= closest and R_s - 1e-6 <= gap <= R_s + 1e-3  # stopped at R_s, never inside
    assert np.abs(u).max() < 1e-3
    assert status.h_min >= -1e-6 and status.slack == 0.0


def test_the_nominal_comes_back_unchanged_when_nothing_binds():
    safe = si_barrier_certificate(0.4, 2.0, max_speed=1.0, arena=((-5, 5), (-5, 5)), obstacles=[((0.0, 3.0), 0.3)])
    x = np.array([[-3.0, 0.0], [0.0, 0.0], [3.0, 0.0]])
    u_nom = np.array([[0.1, 0.2], [-0.3, 0.0], [0.0, -0.5]])
    u, status = safe(x, u_nom)
    assert u is not u_nom and np.array_equal(u, u_nom)
    assert status.ok and status.status == "nominal" and status.min_distance == pytest.approx(3.0)
    uni = uni_barrier_certificate(0.4, 2.0, L, 1.0, track_width=B, wheel_speed_limit=W)
    poses = np.column_stack([x, [0.3, -1.0, 2.0]])
    cmd_nom = np.array([[0.5, 0.3], [0.2, -1.0], [0.0, 0.0]])
    cmd, status = uni(poses, cmd_nom)
    assert np.array_equal(cmd, cmd_nom) and status.status == "nominal"


ARENA, PILLAR = ((-5.0, 5.0), (-4.0, 4.0)), [((0.0, 1.0), 0.5)]
# r0 and r1 0.6 m apart head-on, r2 1 m below the pillar's centre heading in, r3 0.05 m from the
# right wall's margin heading out, r4 asking 1.5 sqrt 2 m/s at 45 degrees
X = np.array([[-2.3, -2.0], [-1.7, -2.0], [0.0, 0.0], [4.75, 2.0], [2.0, -2.5]])
U_NOM = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [1.0, 0.3], [1.5, 1.5]])


def test_one_row_binding_is_the_projection_onto_it():
    """No bound but the safety row: the answer is u_nom projected onto the half-space
    a . u >= b, a = (grad_i h, grad_j h) = (2 d, -2 d), b = -gamma h (closed form)."""
    safe = si_barrier_certificate(0.4, 2.0)
    for _ in range(10):
        x = rng.uniform(-1, 1, size=(2, 2))
        d = x[0] - x[1]
        if np.linalg.norm(d) < 0.5:
            continue
        u_nom = -2.0 * np.stack([d, -d]) + rng.normal(size=(2, 2))  # towards each other
        a, b = np.concatenate([2 * d, -2 * d]), -2.0 * (d @ d - 0.16)
        lam = max(0.0, (b - a @ u_nom.ravel()) / (a @ a))
        u, status = safe(x, u_nom)
        np.testing.assert_allclose(u.ravel(), u_nom.ravel() + lam * a, atol=1e-7)
        assert status.ok and status.binding.get("safety", 0) == (lam > 0)


def test_the_filter_gives_the_known_answers():
    """One scene, every kind of row binding once; the answers in closed form: the pair
    (h = 0.6^2 - 0.4^2, -1.2 (u0x - u1x) >= -2 h: +-1/6 m/s), the pillar (h = 1 - 0.7^2:
    u_y <= gamma h / 2 = 0.51), the wall (u_x <= gamma (4.8 - 4.75) = 0.1) and the speed
    polygon (a 12-gon's vertex at 45 degrees: 1 m/s). Unicycles: PIQP's answers, pinned."""
    si = si_barrier_certificate(0.4, 2.0, 1.0, arena=ARENA, obstacles=PILLAR, dt=0.05)
    u, status = si(X, U_NOM)
    known = [[1 / 6, 0.0], [-1 / 6, 0.0], [0.0, 0.51], [0.1, 0.3], [0.5 ** 0.5, 0.5 ** 0.5]]
    np.testing.assert_allclose(u, known, atol=1e-8)
    assert status.status == "solved" and status.binding == {"safety": 1, "obstacle": 1, "speed": 2}

    uni = uni_barrier_certificate(0.4, 2.0, L, 1.0, track_width=B, wheel_speed_limit=W, arena=ARENA,
                                  obstacles=PILLAR, dt=0.05)
    poses = np.column_stack([X - [[L, 0.0], [-L, 0.0], [0.0, L], [L, 0.0], [0.0, 0.0]],
                             [0.0, np.pi, np.pi / 2, 0.2, 0.7]])  # the same control points (but r4's)
    cmd, status = uni(poses, np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.5], [1.0, 0.0], [1.5, 9.0]]))
    piqp = [[0.0, 0.0], [0.0, 0.0], [0.36, 0.5], [-0.054629938618, 2.1378407230], [0.82022222657, 5.7204501465]]
    np.testing.assert_allclose(cmd, piqp, atol=1e-7)
    assert status.status == "solved" and status.binding == {"safety": 1, "obstacle": 1, "speed": 2, "wall": 1}


def test_a_violated_start_is_recovered_not_refused():
    """A pair already inside R_s (a glitch): recovery rows push it apart, the QP stays feasible."""
    safe = si_barrier_certificate(0.4, 2.0, 1.0, dt=0.05)
    x = np.array([[0.0, 0.0], [0.3, 0.0], [3.0, 0.0]])
    gaps = []
    for _ in range(80):
        u, status = safe(x, np.zeros((3, 2)))
        assert status.ok and status.recovering in ((), (0, 1))
        x = x + 0.05 * u
        gaps.append(np.linalg.norm(x[0] - x[1]))
    # h_s' >= -gamma h_s: h_s climbs back like e^(-gamma t), so 4 s bring it within 1e-4 m^2
    assert np.all(np.diff(gaps) >= -1e-12) and gaps[-1] >= 0.4 - 1e-4 and x[2, 0] == 3.0


def test_walls_and_obstacles_hold():
    arena = ((-2.0, 2.0), (-2.0, 2.0))
    safe = si_barrier_certificate(0.4, 2.0, 1.0, arena=arena, obstacles=[((0.0, 0.0), 0.5)], dt=0.05)
    x = np.array([[-1.5, 0.0], [1.2, 1.2]])
    for _ in range(100):  # r0 drives through the pillar, r1 into the corner
        u, status = safe(x, np.array([[1.0, 0.0], [1.0, 1.0]]))
        x = x + 0.05 * u
        assert np.linalg.norm(x[0]) >= 0.5 + 0.2 - 1e-6  # R_s / 2 clear of the disc
        assert np.all(np.abs(x) <= 2.0 - 0.2 + 1e-6)  # R_s / 2 inside the walls
    assert status.ok


def test_unicycle_commands_respect_the_wheel_limits():
    uni = uni_barrier_certificate(0.4, 2.0, L, track_width=B, wheel_speed_limit=W, dt=0.05)
    for _ in range(10):
        poses = np.column_stack([rng.uniform(-3, 3, size=(6, 2)), rng.uniform(-np.pi, np.pi, 6)])
        poses[1, :2] = poses[0, :2] + [0.7, 0.0]
        cmd_nom = rng.normal(size=(6, 2)) * [3.0, 20.0]  # far beyond the wheels
        cmd, status = uni(poses, cmd_nom)
        rim = np.maximum(np.abs(cmd[:, 0] + cmd[:, 1] * B / 2), np.abs(cmd[:, 0] - cmd[:, 1] * B / 2))
        assert status.ok and rim.max() <= W * (1 + 1e-9)
        assert status.binding.get("wheel", 0) >= 1


def test_unicycles_swapping_stay_apart():
    """Centres stay R_s apart when the control points are filtered (R_s + 2 l between them)."""
    uni = uni_barrier_certificate(0.4, 2.0, L, 1.0, track_width=B, wheel_speed_limit=W, dt=0.05)
    poses = np.array([[-1.5, 0.02, 0.0], [1.5, -0.02, np.pi]])
    closest = math.inf
    for _ in range(100):
        cmd, status = uni(poses, np.array([[1.0, 0.0], [1.0, 0.0]]))
        poses, _ = advance_team(poses, cmd, 0.05, [True, True])
        closest = min(closest, status.min_distance)
    assert closest >= 0.4 - 1e-6


def _reconnect(tp_bound, sep=5.0, steps=200, **kw):
    """Two still single integrators `sep` apart, the pair triggered at t = 0, `steps` ticks per
    tp_bound: (first time in range, the pair's report, the filter, max slack)."""
    dt = tp_bound / steps
    safe = si_barrier_certificate(0.3, 5.0, max_speed=1e3, dt=dt)
    f = reconnection_filter(safe, comm_range=2.5, pairs=[(0, 1)], **kw)
    x = np.array([[-sep / 2, 0.0], [sep / 2, 0.0]])
    slack, first = 0.0, None
    for k in range(int(1.05 * steps) + 1):
        u, status = f(k * dt, x, np.zeros((2, 2)))
        slack = max(slack, status.pairs[0].slack)
        if status.pairs[0].state != ACTIVE:
            first = k * dt
            break
        x = x + dt * u
    return first, status.pairs[0], f, slack


def test_adaptive_reconnection_meets_its_prescribed_time_and_closed_form():
    """V' = -c mu V^rho from V0 = |h_c| = 25 - 6.25: contact at x* Tp < Tp (design.md section 7)."""
    c, rho, alpha = 0.5, 0.5, 3.0
    tp = float(adaptive_tp(-(25.0 - 6.25), c, rho, alpha))
    first, pair, _, slack = _reconnect(tp, c=c, rho=rho, alpha=alpha, m=2)
    assert pair.tau == 0.0 and pair.h_tau == pytest.approx(-18.75) and pair.tp == pytest.approx(tp)
    assert pair.deadline == pytest.approx(tp) and slack < 1e-6
    assert first is not None and first <= tp
    assert first == pytest.approx(reconnection_fraction(alpha, 2) * tp, rel=0.02)
    assert pair.state == DONE and pair.connected_at == first  # hold = 0: released at contact


def test_paper_parameters_reconnect_before_tp():
    """rho = 0.9 (patrol5's c, rho, alpha, m): the deadline holds (the closed-form time converges slowly)."""
    tp = float(adaptive_tp(-(6.0**2 - 6.25), 0.5, 0.9, 0.5))
    first, pair, _, slack = _reconnect(tp, sep=6.0, c=0.5, rho=0.9, alpha=0.5, m=2)
    assert slack < 1e-6 and first is not None and first <= tp


def test_ftcbf_reconnects_at_its_bound():
    t_ft = float(ft_bound(-18.75, 1.0, 0.5))
    first, pair, _, _ = _reconnect(t_ft, c=1.0, rho=0.5, alpha=1.0, policy="ftcbf")
    assert pair.tp == pytest.approx(t_ft) and first == pytest.approx(t_ft, rel=0.01)


def test_an_infeasible_prescribed_time_shows_as_slack():
    """Tp = 0.5 s from 5 m at 3 m/s cannot be met: the row needs slack and the status says so."""
    safe = si_barrier_certificate(0.3, 5.0, max_speed=3.0, dt=0.02)
    f = reconnection_filter(safe, comm_range=2.5, c=0.5, rho=0.9, alpha=1.0, policy="ptcbf:0.5", pairs=[(0, 1)])
    x = np.array([[-2.5, 0.0], [2.5, 0.0]])
    slack = 0.0
    for k in range(25):
        u, status = f(0.02 * k, x, np.zeros((2, 2)))
        slack = max(slack, status.pairs[0].slack)
        x = x + 0.02 * u
    assert slack > 1.0 and status.slack >= status.pairs[0].slack and status.ok


def test_trigger_times_hold_and_rearm():
    """A pair waits for its trigger time; once connected it is held for `hold` s; then it can
    be triggered again."""
    safe = si_barrier_certificate(0.3, 5.0, max_speed=3.0, dt=0.02)
    f = reconnection_filter(safe, comm_range=2.5, c=2.0, rho=0.5, alpha=1.0, pairs=[(1, 0)], trigger_times=[1.0],
                            hold=1.0)
    x = np.array([[-2.0, 0.0], [2.0, 0.0]])
    apart = np.array([[-1.0, 0.0], [1.0, 0.0]])  # the nominal pulls the pair apart at 1 m/s
    states = []
    for k in range(300):
        t = 0.02 * k
        u, status = f(t, x, apart)
        states.append((t, status.pairs[0].state, float(np.linalg.norm(x[0] - x[1]))))
        x = x + 0.02 * u
    pair = status.pairs[0]
    waiting = [s for s in states if s[1] == "waiting"]
    assert waiting and max(s[0] for s in waiting) < 1.0 and pair.tau == pytest.approx(1.0)
    assert pair.pair == (0, 1) and pair.connected_at <= pair.deadline
    held = [s for s in states if s[1] == "connected"]
    assert held and all(s[2] <= 2.5 + 1e-6 for s in held) and held[-1][0] - held[0][0] >= 1.0 - 0.03
    assert states[-1][1] == DONE and states[-1][2] > 2.5  # released, the nominal separates it
    f.trigger((0, 1), 6.0)
    u, status = f(6.0, x, apart)
    assert status.pairs[0].state == ACTIVE and status.pairs[0].tau == 6.0
    with pytest.raises(ValueError, match="active"):
        f.trigger((0, 1), 7.0)
    with pytest.raises(ValueError, match="back in time"):
        f(5.0, x, apart)


def test_the_status_is_frozen():
    u, status = si_barrier_certificate()(np.zeros((1, 2)), np.zeros((1, 2)))
    assert isinstance(status, FilterStatus) and status.min_distance == math.inf
    with pytest.raises(AttributeError):
        status.ok = False


@pytest.mark.parametrize("make,kwargs,name", [
    (si_barrier_certificate, {"safety_radius": -0.4}, "safety_radius"),
    (si_barrier_certificate, {"gamma": 0.0}, "gamma"),
    (si_barrier_certificate, {"gamma": float("nan")}, "gamma"),
    (si_barrier_certificate, {"max_speed": -1.0}, "max_speed"),
    (si_barrier_certificate, {"class_k": "quadratic"}, "class_k"),
    (si_barrier_certificate, {"gamma": 50.0, "dt": 0.05}, "gamma"),
    (si_barrier_certificate, {"polygon_sides": 7}, "polygon_sides"),
    (si_barrier_certificate, {"slack_weight": 1.0}, "slack_weight"),
    (si_barrier_certificate, {"arena": ((1, -1), (0, 1))}, "arena x"),
    (si_barrier_certificate, {"arena": ((-0.1, 0.1), (-1, 1))}, "arena"),
    (si_barrier_certificate, {"obstacles": [((0, 0), -1.0)]}, "obstacles[0] radius"),
    (uni_barrier_certificate, {"projection": 0.0}, "projection"),
    (uni_barrier_certificate, {"track_width": 0.16}, "track_width and wheel_speed_limit"),
    (uni_barrier_certificate, {"track_width": 0.16, "wheel_speed_limit": -1}, "wheel_speed_limit"),
])
def test_bad_safety_parameters_name_the_parameter(make, kwargs, name):
    with pytest.raises(ValueError) as info:
        make(**kwargs)
    assert f"{make.__name__}: {name}" in str(info.value), str(info.value)


@pytest.mark.parametrize("kwargs,name", [
    ({"c": 0.0}, "c"), ({"rho": 1.0}, "rho"), ({"alpha": -1.0}, "alpha"), ({"m": 3}, "m"), ({"m": 2.0}, "m"),
    ({"policy": "nominal"}, "policy"), ({"policy": "ptcbf"}, "policy"), ({"comm_range": 0.42}, "comm_range"),
    ({"mu_cap": 1.5}, "mu_cap"), ({"hold": -1.0}, "hold"), ({"pairs": [(0, 0)]}, "pairs"),
    ({"pairs": [(0, 1)], "trigger_times": [0.0, 1.0]}, "trigger_times"),
])
def test_bad_reconnection_parameters_name_the_parameter(kwargs, name):
    args = {"comm_range": 2.5, "c": 0.5, "rho": 0.9, "alpha": 0.5, **kwargs}
    with pytest.raises(ValueError) as info:
        reconnection_filter(si_barrier_certificate(), **args)
    assert f"reconnection_filter: {name}" in str(info.value), str(info.value)


def test_bad_shapes_are_refused_with_a_hint():
    safe = si_barrier_certificate()
    with pytest.raises(ValueError, match=r"positions \(N, 2\).*pass x.T"):
        safe(np.zeros((2, 5)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="u_nom must be"):
        safe(np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="not finite for robot"):
        safe(np.array([[0.0, np.nan], [1.0, 1.0]]), np.zeros((2, 2)))
    f = reconnection_filter(safe, comm_range=2.5, c=0.5, rho=0.9, alpha=0.5, pairs=[(0, 4)])
    with pytest.raises(ValueError, match="pairs must index"):
        f(0.0, np.array([[0.0, 0.0], [3.0, 0.0]]), np.zeros((2, 2)))


def test_a_refused_or_failed_solve_brakes_and_says_so(monkeypatch, caplog):
    """The filter's fallback is the coordinator's (rows.solve_with_fallback): a refused problem
    brakes every robot, a failed joint solve only the cluster that fails alone; logged, counted."""
    from distrecon.control import rows
    from distrecon.control.qp import QPError, QPSolution, solve

    safe = si_barrier_certificate(0.4, 2.0, 1.0)
    x = np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 0.0], [5.6, 0.0]])  # two clusters of two
    u_nom = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])

    def refuse(problem, **kw):
        raise QPError("invalid QP (a test); refusing to call the solver", problem)

    monkeypatch.setattr(rows, "solve", refuse)
    u, status = safe(x, u_nom)
    assert np.all(u == 0.0) and not status.ok and status.status == "invalid_problem"
    assert status.braked == (0, 1, 2, 3) and safe.fallbacks == 1 and "a test" in caplog.text

    def flaky(problem, **kw):  # the joint problem, and the cluster of robots 0 and 1 (its row's 2 d_x = -1)
        sol = solve(problem, **kw)
        if problem.n_robots == 4 or problem.g_val[0] == -1.0:
            return QPSolution(False, "numerics", np.zeros_like(sol.u), sol.slack, sol.binding, 0.1, 0, sol.backend,
                              problem)
        return sol

    monkeypatch.setattr(rows, "solve", flaky)
    u, status = safe(x, u_nom)
    assert not status.ok and status.status == "numerics: clusters (some braked)" and status.braked == (0, 1)
    np.testing.assert_allclose(u, [[0.0, 0.0], [0.0, 0.0], [1 / 6, 0.0], [-1 / 6, 0.0]], atol=1e-7)
    assert safe.fallbacks == 2
