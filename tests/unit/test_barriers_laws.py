"""Barriers, their gradients, the exact cull distance, and the reconnection laws."""

import numpy as np
import pytest

from distrecon.control import barriers
from distrecon.control.laws import ReconnectionLaw, adaptive_tp, ft_bound, mu_integral
from distrecon.world.policy import Policy, PolicyError

rng = np.random.default_rng(7)


def test_barrier_signs():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    pairs = np.array([[0, 1], [0, 2]])
    hs = barriers.safety_h(p, pairs, radius=2.0)
    hc = barriers.comm_h(p, pairs, radius=2.0)
    assert hs[0] < 0 < hs[1]  # 1 m apart is unsafe for R_s = 2, 5 m is safe
    assert hc[0] > 0 > hc[1]  # 1 m apart is in range of R_c = 2, 5 m is not
    on_boundary = barriers.safety_h(np.array([[0.0, 0.0], [2.0, 0.0]]), pairs[:1], 2.0)
    assert on_boundary[0] == pytest.approx(0.0)


@pytest.mark.parametrize("h_fn,grad_fn", [(barriers.safety_h, barriers.safety_grad),
                                          (barriers.comm_h, barriers.comm_grad)])
def test_gradients_match_finite_differences(h_fn, grad_fn):
    p = rng.normal(size=(6, 2)) * 3
    pairs = np.array([[0, 1], [2, 5], [3, 4], [1, 4]])
    gi, gj = grad_fn(p, pairs)
    eps = 1e-6
    for k, (i, j) in enumerate(pairs):
        for robot, g in ((i, gi[k]), (j, gj[k])):
            for axis in range(2):
                dp = np.zeros_like(p)
                dp[robot, axis] = eps
                fd = (h_fn(p + dp, pairs, 1.3)[k] - h_fn(p - dp, pairs, 1.3)[k]) / (2 * eps)
                assert g[axis] == pytest.approx(fd, rel=1e-6, abs=1e-6)


def test_h_dot_is_gradient_times_velocity():
    p = rng.normal(size=(4, 2))
    u = rng.normal(size=(4, 2))
    pairs = np.array([[0, 1], [2, 3]])
    gi, gj = barriers.comm_grad(p, pairs)
    expected = np.einsum("ij,ij->i", gi, u[pairs[:, 0]]) + np.einsum("ij,ij->i", gj, u[pairs[:, 1]])
    assert np.allclose(barriers.comm_h_dot(p, u, pairs), expected)
    dt = 1e-7
    fd = (barriers.comm_h(p + dt * u, pairs, 1.0) - barriers.comm_h(p, pairs, 1.0)) / dt
    assert np.allclose(barriers.comm_h_dot(p, u, pairs), fd, atol=1e-5)


@pytest.mark.parametrize("form,gamma", [("linear", 2.0), ("linear", 0.5), ("cubic", 3.0)])
def test_cull_distance_is_exact(form, gamma):
    """At the cull distance the worst admissible velocities exactly meet the safety row;
    a little closer they violate it. So rows beyond it can never bind, and no smaller
    radius is safe to cull with."""
    v, r = 1.5, 0.6
    d = barriers.cull_distance(2 * v, r, gamma, form)
    for dist, sign in ((d, 0), (0.99 * d, -1), (1.01 * d, 1)):
        # worst case: both robots at full speed straight at each other
        worst = -2 * dist * (2 * v) + barriers.class_k(dist**2 - r**2, gamma, form)
        if sign == 0:
            assert worst == pytest.approx(0.0, abs=1e-6 * dist)
        else:
            assert np.sign(worst) == sign
    if form == "linear":
        assert d == pytest.approx((2 * v + np.sqrt(4 * v * v + gamma**2 * r * r)) / gamma)


def test_adaptive_tp_is_ft_bound_over_one_plus_alpha():
    for _ in range(50):
        h, c, rho, alpha = -rng.uniform(0.1, 80), rng.uniform(0.1, 3), rng.uniform(0.05, 0.95), rng.uniform(0.1, 5)
        assert adaptive_tp(h, c, rho, alpha) == pytest.approx(ft_bound(h, c, rho) / (1 + alpha))


def test_mu_is_capped_and_finite():
    law = ReconnectionLaw("adaptive_ptcbf", c=0.5, rho=0.9, alpha=3.0, m=2, mu_cap=1e4)
    s = np.array([0.0, 5.0, 9.9, 9.99999, 10.0, 11.0, 1e9])
    mu = law.mu(s, 10.0)
    assert mu[0] == pytest.approx(4.0)  # mu(0) = 1 + alpha
    assert np.all(np.isfinite(mu)) and np.all(mu <= 1e4) and np.all(np.diff(mu) >= 0)
    assert mu[-1] == pytest.approx(1e4)
    assert np.all(np.isfinite(law.decay(-30.0, s, 10.0)))


def test_mu_integral_matches_quadrature():
    from scipy.integrate import quad
    for m in (2, 4, 6):
        tp, alpha = 7.0, 1.5
        for s in (0.5, 3.0, 6.5):
            num, _ = quad(lambda r: (tp / (tp - r)) ** m + alpha, 0, s)
            assert mu_integral(s, tp, alpha, m) == pytest.approx(num, rel=1e-8)


def test_decay_terms_of_each_law():
    h, s, tp = -9.0, 1.0, 4.0
    mu = (tp / (tp - s)) ** 2 + 1.0
    kw = dict(c=0.5, rho=0.5, alpha=1.0, m=2, mu_cap=1e4)
    assert ReconnectionLaw("adaptive_ptcbf", **kw).decay(h, s, tp) == pytest.approx(-0.5 * mu * 3.0)
    assert ReconnectionLaw("ptcbf", **kw, fixed_tp=tp).decay(h, s, tp) == pytest.approx(0.5 * mu * h)
    assert ReconnectionLaw("ftcbf", **kw).decay(h, s, tp) == pytest.approx(-0.5 * 3.0)
    assert ReconnectionLaw("ptcbf", **kw, fixed_tp=15.0).tp(-3.0) == 15.0


def test_policy_names():
    assert str(Policy.parse("ptcbf:0.5")) == "ptcbf:0.5"
    assert Policy.parse("adaptive_ptcbf").schedules and not Policy.parse("mccst").schedules
    for bad in ("ptcbf", "ptcbf:-1", "ptcbf:x", "ftcbf:3", "magic", "ptcbf:inf"):
        with pytest.raises(PolicyError):
            Policy.parse(bad)
