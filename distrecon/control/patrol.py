"""Nominal task controllers: the contract every agent's task fulfils, and patrol, the built-in one.

The contract (`NominalController`): one object per robot with

    step(t, pose) -> (u_nominal, target)
        t          simulation time, s
        pose       (3,) [x m, y m, yaw rad], the robot's centre in the world frame (yaw 0 for a
                   single integrator)
        u_nominal  (2,) m/s, the velocity the task wants for the robot's *control point*: its
                   position for a single integrator, the point `projection` ahead of the axle for
                   a unicycle (docs/design.md, section 1.5); the joint QP stays as close to it as
                   safety and reconnection allow
        target     (2,) m, the point the task is heading for (recorded and drawn), or None

called once per control tick, in time order; it may keep state. A world chooses it with
`[nominal] controller = "package.module:callable"` (default "patrol"); the agent calls that
factory once per robot as factory(world, robot_id, **params) (`make_nominal`). Wire messages
are the same whichever controller runs.

Patrol (`PatrolController`, on `PatrolRoute`): u_nom = sat(k (w - p), v_patrol), proportional
control of the control point p towards the current waypoint w, saturated at the patrol speed.
The next waypoint is taken once p is within the arrive radius. One waypoint means "stay there"
(case study 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from distrecon.control.unicycle import control_point
from distrecon.world.load import import_callable
from distrecon.world.model import Patrol, Robot, World
from distrecon.world.reader import WorldError


@runtime_checkable
class NominalController(Protocol):
    """A robot's nominal task: step(t s, pose (3,) [x m, y m, yaw rad]) -> (u_nominal (2,) m/s
    of the control point, target (2,) m or None). See the module docstring."""

    def step(self, t: float, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        ...


# factory(world, robot_id, **params) -> NominalController, named by [nominal] controller
NominalFactory = Callable[..., NominalController]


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
        if len(self._waypoints) > 1 and math.dist(self.target, p) <= self.cfg.arrive_radius:
            self.target_index = (self.target_index + 1) % len(self._waypoints)
        error = self.target - p
        u = self.cfg.gain * error
        speed = math.hypot(*u)
        if speed > self.robot.patrol_speed:
            u *= self.robot.patrol_speed / speed
        return u, self.target.copy()


class PatrolController:
    """Patrol as a `NominalController`: the robot's control point (`projection` m ahead for a
    unicycle, 0 for a single integrator) follows its `PatrolRoute`."""

    def __init__(self, robot: Robot, cfg: Patrol, projection: float = 0.0):
        self.route = PatrolRoute(robot, cfg)
        self.projection = float(projection)

    def step(self, t: float, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = control_point(pose, self.projection)
        return self.route.step(p)


def patrol_controller(world: World, robot_id: str) -> PatrolController:
    """The built-in factory: `robot_id`'s patrol in `world`."""
    robot = world.robots[world.index(robot_id)]
    return PatrolController(robot, world.patrol, world.projection if robot.dynamics == "unicycle" else 0.0)


def make_nominal(world: World, robot_id: str) -> NominalController:
    """The nominal controller `world.nominal` names, built for `robot_id`: patrol, or the user's
    factory(world, robot_id, **params). Raises one WorldError naming the key (nominal.controller
    or nominal.params) when the factory cannot be imported, rejects the params, or returns no
    object with a step method."""
    cfg = world.nominal
    if cfg.builtin:
        return patrol_controller(world, robot_id)
    key = "nominal.controller"
    factory = import_callable(cfg.controller, world.source, key)
    try:
        controller = factory(world, robot_id, **cfg.params)
    except TypeError as exc:
        raise WorldError(world.source, "nominal.params" if cfg.params else key,
                         f"arguments {cfg.controller} accepts as factory(world, robot_id, **params) ({exc})",
                         has_got=False) from exc
    if not isinstance(controller, NominalController) or not callable(getattr(controller, "step", None)):
        raise WorldError(world.source, key, f"a factory returning an object with step(t, pose) (it returned "
                         f"a {type(controller).__name__})", cfg.controller)
    return controller


def nominal_output(out, p: np.ndarray, who: str) -> tuple[np.ndarray, np.ndarray]:
    """A controller's step() result checked: (u (2,) finite m/s, target (2,) finite m; None
    becomes p, the control point). Raises ValueError naming the robot otherwise."""
    try:
        u, target = out
        u = np.asarray(u, dtype=float).reshape(2)
        target = np.asarray(p if target is None else target, dtype=float).reshape(2)
    except (TypeError, ValueError):
        raise ValueError(f"the nominal controller of {who} returned {out!r}; expected (u_nominal (2,) m/s, "
                         "target (2,) m or None)") from None
    if not (np.isfinite(u).all() and np.isfinite(target).all()):
        raise ValueError(f"the nominal controller of {who} returned a non-finite u_nominal {u} or target {target}")
    return u, target


def team_routes(robots, cfg: Patrol) -> list[PatrolRoute]:
    return [PatrolRoute(r, cfg) for r in robots]


def team_step(routes: list[PatrolRoute], p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All robots at once: p (N, 2) -> (u_nom (N, 2), targets (N, 2))."""
    out = [r.step(p[k]) for k, r in enumerate(routes)]
    return np.array([o[0] for o in out]).reshape(-1, 2), np.array([o[1] for o in out]).reshape(-1, 2)
