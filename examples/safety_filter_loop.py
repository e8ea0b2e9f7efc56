"""distrecon's safety filter in a plain user loop: N robots swap places across a circle.

Each robot starts on a circle and heads for the opposite point with its own simple nominal
controller; the loop integrates the robots itself (explicit Euler, dt seconds) and asks
the filter, every step, for the velocities closest to the nominal ones that keep every pair
R_s apart (distrecon.filters, the same joint QP as the coordinator's). No world file, no
processes.

    python examples/safety_filter_loop.py                 # 12 single integrators
    python examples/safety_filter_loop.py --unicycle      # 12 unicycles (v, omega), wheel limits
    python examples/safety_filter_loop.py --robots 20 --steps 300

Prints the smallest pair distance seen against R_s and how many robots reached their goal;
exits 1 if a pair came closer than R_s (beyond a 1e-6 m tolerance).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from distrecon.filters import si_barrier_certificate, uni_barrier_certificate

SAFETY_RADIUS = 0.4  # R_s, m between robot centres
GAMMA = 2.0  # 1/s, class-K gain (gamma * dt <= 1)
MAX_SPEED = 1.0  # m/s
PROJECTION = 0.1  # l, m: the unicycles' control point ahead of the axle
TRACK_WIDTH, WHEEL_SPEED_LIMIT = 0.16, 1.6  # m, m/s at the rim (the diffbot of worlds/assets)


def saturate(u: np.ndarray, limit: float) -> np.ndarray:
    """Rows of u scaled down to norm <= limit."""
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return u * np.minimum(1.0, limit / np.maximum(norm, 1e-12))


def go_to(goal: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The nominal task: towards the goal, veering a little to the right (a swap through a
    circle is symmetric: straight lines would meet head-on at the centre and stay there)."""
    e = goal - p
    return saturate(e + 0.4 * np.stack([e[:, 1], -e[:, 0]], axis=1), MAX_SPEED)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=12, help="team size (default 12)")
    ap.add_argument("--steps", type=int, default=500, help="loop iterations (default 500)")
    ap.add_argument("--dt", type=float, default=0.02, help="step, s (default 0.02)")
    ap.add_argument("--radius", type=float, default=2.0, help="circle radius, m (default 2)")
    ap.add_argument("--unicycle", action="store_true", help="unicycles (v, omega) instead of single integrators")
    args = ap.parse_args(argv)

    n, dt = args.robots, args.dt
    angles = 2 * math.pi * np.arange(n) / n
    start = args.radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    goal = -start
    arena = ((-args.radius - 1.0, args.radius + 1.0), (-args.radius - 1.0, args.radius + 1.0))
    if args.unicycle:
        safe = uni_barrier_certificate(SAFETY_RADIUS, GAMMA, PROJECTION, MAX_SPEED, track_width=TRACK_WIDTH,
                                       wheel_speed_limit=WHEEL_SPEED_LIMIT, arena=arena, dt=dt)
        x = np.concatenate([start, (angles + math.pi)[:, None]], axis=1)  # poses (N, 3), facing the centre
    else:
        safe = si_barrier_certificate(SAFETY_RADIUS, GAMMA, MAX_SPEED, arena=arena, dt=dt)
        x = start.copy()  # positions (N, 2)

    min_distance, fallbacks = math.inf, 0
    for _ in range(args.steps):
        if args.unicycle:
            # the nominal task steers the control point l ahead: (v, omega) from its velocity
            th = x[:, 2]
            p = x[:, :2] + PROJECTION * np.stack([np.cos(th), np.sin(th)], axis=1)
            u = go_to(goal, p)
            v = np.cos(th) * u[:, 0] + np.sin(th) * u[:, 1]
            w = (-np.sin(th) * u[:, 0] + np.cos(th) * u[:, 1]) / PROJECTION
            cmd, status = safe(x, np.stack([v, w], axis=1))
            x = x + dt * np.stack([cmd[:, 0] * np.cos(th), cmd[:, 0] * np.sin(th), cmd[:, 1]], axis=1)
        else:
            u, status = safe(x, go_to(goal, x))
            x = x + dt * u
        min_distance = min(min_distance, status.min_distance)
        fallbacks += not status.ok
    centres = x[:, :2]
    gaps = np.linalg.norm(centres[:, None] - centres[None, :], axis=2) + np.eye(n) * 1e9
    min_distance = min(min_distance, float(gaps.min()))
    reached = int(np.sum(np.linalg.norm(centres - goal, axis=1) < 0.2))
    kind = "unicycles" if args.unicycle else "single integrators"
    print(f"{n} {kind}, {args.steps} steps of {dt:g} s: min pair distance {min_distance:.4f} m "
          f"(safety radius {SAFETY_RADIUS:.4f} m), {reached}/{n} reached their goal, {fallbacks} fallbacks")
    return 0 if min_distance >= SAFETY_RADIUS - 1e-6 else 1


if __name__ == "__main__":
    sys.exit(main())
