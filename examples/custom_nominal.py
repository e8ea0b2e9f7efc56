"""A user's nominal task for distrecon's agents, in place of patrol.

Each robot orbits a circle of its own (`Orbit`, a `distrecon.control.patrol.NominalController`:
step(t, pose) -> (u_nominal, target)), neighbours in opposite directions; the circles cross, so
the joint QP bends the orbits to keep every pair R_s apart. The world is built in code
(`distrecon.world.from_dict`, checked like a file) and names the controller's factory by
import path:

    [nominal]
    controller = "custom_nominal:make_controller"     # factory(world, robot_id, **params)
    params = { radius = 1.2, speed = 0.6 }

It has no [reconnection] table: with nothing to reconnect none is needed (add one, with a union
graph, and the same controller runs under the reconnection schedule).

    python examples/custom_nominal.py                    # 20 s in one process (launch.run)
    python examples/custom_nominal.py --duration 3 --out runs/orbits

The run writes OUT/world.toml, OUT/trace.mcap and OUT/metrics.json and prints the outcome. The
same world runs as separate processes once this folder is importable:

    PYTHONPATH=examples distrecon up OUT/world.toml
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import tomli_w

from distrecon import check_world
from distrecon.launch.run import run
from distrecon.world import World, from_dict

SAFETY_RADIUS = 0.4  # R_s, m


class Orbit:
    """Orbit `centre` (m) at `radius` (m) and `speed` (m/s), counter-clockwise (direction +1) or
    clockwise (-1): the velocity of the robot's control point is the circle's tangent plus a
    pull back onto the circle (gain 1/s)."""

    def __init__(self, centre, radius: float, speed: float, direction: int = 1, projection: float = 0.0,
                 gain: float = 1.0):
        self.centre = np.asarray(centre, dtype=float)
        self.radius, self.speed, self.l, self.gain = float(radius), float(speed), float(projection), float(gain)
        self.direction = 1.0 if direction >= 0 else -1.0

    def step(self, t: float, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """t s, pose (3,) [x m, y m, yaw rad] -> (u_nominal (2,) m/s of the control point, target (2,) m)."""
        p = pose[:2] + self.l * np.array([math.cos(pose[2]), math.sin(pose[2])])
        r = p - self.centre
        dist = max(float(np.linalg.norm(r)), 1e-9)
        radial = r / dist
        tangent = self.direction * np.array([-radial[1], radial[0]])
        u = self.speed * tangent + self.gain * (self.radius - dist) * radial
        norm = float(np.linalg.norm(u))
        if norm > self.speed:
            u *= self.speed / norm
        target = self.centre + self.radius * (radial * math.cos(0.5) + tangent * math.sin(0.5))  # a bit ahead
        return u, target


def make_controller(world: World, robot_id: str, radius: float = 1.2, speed: float = 0.6) -> Orbit:
    """The factory the world names: robot k orbits around a point `radius` inside its start,
    every other robot the other way round (so the orbits meet head-on)."""
    k = world.index(robot_id)
    robot = world.robots[k]
    start = np.array(robot.start[:2])
    centre = start * (1.0 - radius / max(float(np.linalg.norm(start)), 1e-9))
    projection = world.projection if robot.dynamics == "unicycle" else 0.0
    return Orbit(centre, radius, speed, 1 if k % 2 == 0 else -1, projection)


def world_data(duration: float, n: int = 4, radius: float = 1.2, speed: float = 0.6) -> dict:
    """n single integrators 1.6 m from the origin whose orbits (of `radius`) all cross near it."""
    robots = []
    for k in range(n):
        a = 2 * math.pi * k / n
        robots.append({"id": f"r{k + 1}", "start": [1.6 * math.cos(a), 1.6 * math.sin(a), 0.0],
                       "dynamics": "single_integrator", "speed_limit": 1.0})
    return {"name": "orbits", "duration": duration, "seed": 1,
            "arena": {"x": [-3.5, 3.5], "y": [-3.5, 3.5]},
            "communication": {"range": 2.5},
            "safety": {"radius": SAFETY_RADIUS, "gamma": 2.0},
            "control": {"rate": 20.0},
            "nominal": {"controller": "custom_nominal:make_controller", "params": {"radius": radius, "speed": speed}},
            "data": {"enabled": False},
            "robots": robots}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    ap.add_argument("--out", help="run directory (default: a temporary one)")
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="orbits-"))
    out.mkdir(parents=True, exist_ok=True)
    data = world_data(args.duration)
    text = tomli_w.dumps(data)
    (out / "world.toml").write_text(text)
    world = check_world(from_dict(data, source=str(out / "world.toml")))  # what `distrecon run` checks too
    metrics = run(world, out, world_text=text)
    ok = bool(metrics["safety_ok"]) and metrics["qp"]["fallbacks"] == 0
    print(f"{world.n} robots orbiting for {args.duration:g} s (nominal: {world.nominal.controller}): "
          f"min pair distance {metrics['min_pair_distance']:.4f} m (safety radius {SAFETY_RADIUS:.4f} m), "
          f"{metrics['qp']['solves']} QP ticks, {metrics['qp']['fallbacks']} fallbacks -> {'ok' if ok else 'FAILED'}")
    print(f"run: {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
