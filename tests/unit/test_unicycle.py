"""The near-identity projection and the wheel-speed rhombus."""

import numpy as np
import pytest

from distrecon.control import unicycle

rng = np.random.default_rng(5)
L, B, W = 0.1, 0.16, 1.6


def test_projection_reproduces_the_commanded_point_velocity():
    """A unicycle driven by (v, omega) from u moves its control point at exactly u."""
    poses = np.column_stack([rng.normal(size=(20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    u = rng.normal(size=(20, 2)) * 0.3
    cmd = unicycle.to_unicycle(u, poses[:, 2], L, B, wheel_limit=1e9)
    v, w = cmd[:, 0], cmd[:, 1]
    th = poses[:, 2]
    p_dot = np.column_stack([v * np.cos(th) - L * w * np.sin(th), v * np.sin(th) + L * w * np.cos(th)])
    assert np.allclose(p_dot, u)
    dt = 1e-6  # and numerically, through the control point of the moved pose
    moved = poses + dt * np.column_stack([v * np.cos(th), v * np.sin(th), w])
    fd = (unicycle.control_points(moved, L) - unicycle.control_points(poses, L)) / dt
    assert np.allclose(fd, u, atol=1e-4)


def test_wheel_rows_are_exactly_the_wheel_limits():
    yaw = rng.uniform(-np.pi, np.pi, 200)
    u = rng.normal(size=(200, 2))
    coef, which = unicycle.wheel_rows(yaw, L, B, W)
    inside_rows = np.all(np.abs(np.einsum("ij,ij->i", coef, u[which])).reshape(2, -1) <= W, axis=0)
    cmd = unicycle.to_unicycle(u, yaw, L, B, wheel_limit=1e9)
    rims = np.maximum(np.abs(cmd[:, 0] + cmd[:, 1] * B / 2), np.abs(cmd[:, 0] - cmd[:, 1] * B / 2))
    assert np.array_equal(inside_rows, rims <= W)


def test_clipping_keeps_curvature_and_limits():
    u = np.array([[5.0, 5.0], [0.1, 0.0]])
    cmd = unicycle.to_unicycle(u, np.array([0.3, 0.0]), L, B, W)
    raw = unicycle.to_unicycle(u, np.array([0.3, 0.0]), L, B, 1e9)
    rim = np.maximum(np.abs(cmd[:, 0] + cmd[:, 1] * B / 2), np.abs(cmd[:, 0] - cmd[:, 1] * B / 2))
    assert rim[0] == pytest.approx(W) and np.allclose(cmd[1], raw[1])
    assert cmd[0, 1] / cmd[0, 0] == pytest.approx(raw[0, 1] / raw[0, 0])


def test_inscribed_speed_fits_the_rhombus():
    r = unicycle.wheel_inscribed_speed(L, B, W)
    ang = np.linspace(0, 2 * np.pi, 721)
    u = r * np.column_stack([np.cos(ang), np.sin(ang)])
    coef, which = unicycle.wheel_rows(np.zeros(721), L, B, W)
    assert np.abs(np.einsum("ij,ij->i", coef, u[which])).max() <= W + 1e-12


@pytest.mark.parametrize("w", [0.0, 1e-12, 0.7, -2.5])
def test_integrate_is_the_exact_arc(w):
    """The closed-form arc against many small Euler steps, straight lines included."""
    pose, v, dt = np.array([0.3, -1.2, 3.0]), 0.8, 0.5
    fine = pose.copy()
    for _ in range(20000):
        fine = fine + dt / 20000 * np.array([v * np.cos(fine[2]), v * np.sin(fine[2]), w])
    got = unicycle.integrate(pose, v, w, dt)
    assert np.allclose(got[:2], fine[:2], atol=1e-4)
    assert np.isclose(np.cos(got[2]), np.cos(fine[2])) and np.isclose(np.sin(got[2]), np.sin(fine[2]))
    assert -np.pi < got[2] <= np.pi
    batch = unicycle.integrate(np.stack([pose, pose]), np.array([v, v]), np.array([w, w]), dt)
    assert np.allclose(batch, [got, got])
