"""The nominal task: each robot patrols its waypoints in a cycle.

u_nom = sat(k (w - p), v_patrol): proportional control of the control point p towards the
current waypoint w, saturated at the patrol speed. The next waypoint is taken once p is within
the arrive radius. One waypoint means "stay there" (case study 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from distrecon.world.model import Patrol, Robot


@dataclass
class PatrolRoute:
    """One robot's patrol. State: the index of the waypoint it is heading for."""

    robot: Robot
    cfg: Patrol
    target_index: int = 0
    _waypoints: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._waypoints = np.asarray(self.robot.waypoints, dtype=float).reshape(-1, 2)

    @property
    def target(self) -> np.ndarray:
        """The waypoint being headed for, (2,) m."""
        return self._waypoints[self.target_index]

    def step(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p: (2,) control point (m) -> (u_nom (2,) m/s, target (2,) m)."""
        if len(self._waypoints) > 1 and np.linalg.norm(self.target - p) <= self.cfg.arrive_radius:
            self.target_index = (self.target_index + 1) % len(self._waypoints)
        error = self.target - p
        u = self.cfg.gain * error
        speed = float(np.linalg.norm(u))
        if speed > self.robot.patrol_speed:
            u *= self.robot.patrol_speed / speed
        return u, self.target.copy()


def team_routes(robots, cfg: Patrol) -> list[PatrolRoute]:
    return [PatrolRoute(r, cfg) for r in robots]


def team_step(routes: list[PatrolRoute], p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All robots at once: p (N, 2) -> (u_nom (N, 2), targets (N, 2))."""
    out = [r.step(p[k]) for k, r in enumerate(routes)]
    return np.array([o[0] for o in out]).reshape(-1, 2), np.array([o[1] for o in out]).reshape(-1, 2)
