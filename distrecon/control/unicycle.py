"""Unicycles through the near-identity projection (the Robotarium's map).

The QP steers a control point a distance l ahead of the axle, which is a single integrator:

    p = [x + l cos th, y + l sin th]
    p_dot = R(th) [v, l omega]   so   v = cos th u_x + sin th u_y,
                                      omega = (-sin th u_x + cos th u_y) / l

The wheel rim speeds of a differential drive with track b are v -+ omega b / 2, i.e. in the
robot's frame (u_f, u_l) = (v, l omega):  v_R,L = u_f +- k u_l  with k = b / (2 l). The wheel
limit |v_R|, |v_L| <= w is therefore the rhombus |u_f + k u_l| <= w, |u_f - k u_l| <= w, which
the QP takes as two two-sided rows per robot (`wheel_rows`): the QP only asks for what the
wheels can do, and the final clip in `to_unicycle` is a guard against solver tolerance.
"""

from __future__ import annotations

import math

import numpy as np


def integrate(pose, v, omega, dt):
    """Exact unicycle motion over dt (s) at constant (v m/s, omega rad/s) along the arc.
    pose: (..., 3) [x m, y m, yaw rad], v, omega and dt broadcast to pose[..., 0]. Returns the
    new pose, yaw wrapped to (-pi, pi]."""
    pose = np.asarray(pose, dtype=float)
    x, y, th0 = pose[..., 0], pose[..., 1], pose[..., 2]
    v, w = np.asarray(v, dtype=float), np.asarray(omega, dtype=float)
    th1 = th0 + w * dt
    straight = np.abs(w) < 1e-9
    safe_w = np.where(straight, 1.0, w)
    dx = np.where(straight, v * dt * np.cos(th0), v / safe_w * (np.sin(th1) - np.sin(th0)))
    dy = np.where(straight, v * dt * np.sin(th0), -v / safe_w * (np.cos(th1) - np.cos(th0)))
    return np.stack([x + dx, y + dy, np.arctan2(np.sin(th1), np.cos(th1))], axis=-1)


def advance_team(poses: np.ndarray, commands: np.ndarray, dt, is_unicycle) -> tuple[np.ndarray, np.ndarray]:
    """The exact motion of a mixed team over dt (s, a number or (N,) per robot) at constant
    commands: single integrators move by (v_x, v_y) dt in the world frame, unicycles along the
    arc of (v, omega). poses: (N, 3) [x m, y m, yaw rad]; commands: (N, 2); is_unicycle: (N,)
    bool. Returns (poses (N, 3), world-frame velocities (N, 3) [vx, vy, yaw rate] at the end)."""
    poses = np.asarray(poses, dtype=float)
    cmd = np.asarray(commands, dtype=float).reshape(len(poses), 2)
    uni = np.asarray(is_unicycle, dtype=bool)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (len(poses),))
    out, vel = poses.copy(), np.zeros((len(poses), 3))
    si = ~uni
    out[si, :2] += cmd[si] * dt[si, None]
    vel[si, :2] = cmd[si]
    if uni.any():
        v, w = cmd[uni, 0], cmd[uni, 1]
        out[uni] = integrate(poses[uni], v, w, dt[uni])
        th1 = out[uni, 2]
        vel[uni] = np.stack([v * np.cos(th1), v * np.sin(th1), w], axis=1)
    return out, vel


def control_points(poses: np.ndarray, l) -> np.ndarray:
    """poses: (N, 3) [x m, y m, yaw rad] -> (N, 2) control points l ahead (m). l: a float or
    (N,) per robot (0 for a single integrator, whose control point is its position)."""
    th = poses[:, 2]
    l = np.asarray(l, dtype=float)
    heading = np.empty((len(th), 2))
    np.cos(th, out=heading[:, 0])
    np.sin(th, out=heading[:, 1])
    return poses[:, :2] + (l[:, None] if l.ndim else l) * heading


def control_point(pose, l: float) -> np.ndarray:
    """One robot's control point: pose [x m, y m, yaw rad] (any sequence of 3) -> (2,) m, l (m)
    ahead. `control_points` for one robot without numpy's per-call overhead (a robot's own
    agent calls it several times a tick)."""
    x, y, th = pose
    return np.array((x + l * math.cos(th), y + l * math.sin(th)))


def to_unicycle(u: np.ndarray, yaw: np.ndarray, l: float, track: float, wheel_limit: float) -> np.ndarray:
    """Control-point velocities u (N, 2) m/s -> (N, 2) [v m/s, omega rad/s], wheel-clipped.

    Clipping scales v and omega together (the curvature is kept) so that no rim speed exceeds
    wheel_limit.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    v = c * u[:, 0] + s * u[:, 1]
    w = (-s * u[:, 0] + c * u[:, 1]) / l
    return np.stack(limit_wheels(v, w, track, wheel_limit), axis=1)


def limit_wheels(v, omega, track: float, wheel_limit: float):
    """(v m/s, omega rad/s), floats or arrays, scaled together (the curvature kept) so that no
    rim speed |v +- omega track / 2| exceeds wheel_limit (m/s). Floats in, floats out."""
    if isinstance(v, float) and isinstance(omega, float):  # one robot: without numpy's per-call overhead
        rim = max(abs(v + omega * track / 2), abs(v - omega * track / 2))
        scale = wheel_limit / max(rim, 1e-300) if rim > wheel_limit else 1.0
        return v * scale, omega * scale
    v, w = np.asarray(v, dtype=float), np.asarray(omega, dtype=float)
    half = w * track / 2
    rim = np.maximum(np.abs(v + half), np.abs(v - half))
    if not rim.max(initial=0.0) > wheel_limit:  # no rim too fast (or NaN: it stays NaN either way)
        return v, w
    scale = np.where(rim > wheel_limit, wheel_limit / np.maximum(rim, 1e-300), 1.0)
    return v * scale, w * scale


def wheel_rows(yaw: np.ndarray, l: float, track: float, wheel_limit: float) -> tuple[np.ndarray, np.ndarray]:
    """The wheel-speed rhombus as rows coef . u in [-w, w] for robots with yaws (R,).

    Returns coef (2R, 2) and the repeated robot order index (2R,) into yaw.
    """
    k = track / (2.0 * l)
    c, s = np.cos(yaw), np.sin(yaw)
    forward = np.stack([c, s], axis=1)
    lateral = np.stack([-s, c], axis=1)
    coef = np.concatenate([forward + k * lateral, forward - k * lateral])
    which = np.concatenate([np.arange(len(yaw)), np.arange(len(yaw))])
    return coef, which


def wheel_inscribed_speed(l: float, track: float, wheel_limit: float) -> float:
    """Radius of the largest disc inside the wheel rhombus: the control-point speed every
    direction can reach whatever the heading (m/s)."""
    k = track / (2.0 * l)
    return wheel_limit / np.sqrt(1.0 + k * k)


def wheel_max_speed(l: float, track: float, wheel_limit: float) -> float:
    """The fastest control-point speed inside the rhombus (its farthest vertex), m/s."""
    k = track / (2.0 * l)
    return wheel_limit * max(1.0, 1.0 / k)
