"""Simulators behind one interface: what a world process drives (`nodes.world`) and what the
in-process runner steps (`launch.run`).

    kinematic.py   exact integration of the commands (single integrators and unicycles)
    pybullet_.py   PyBullet: a differential-drive URDF, wheel motors, contacts
    quiet.py       silencing what C libraries print on file descriptors 1 and 2

Only this package (and `analysis.snapshots`, which renders with PyBullet) imports pybullet.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from distrecon.world.model import World


class Engine(Protocol):
    """A simulated team. poses: (N, 3) [x m, y m, yaw rad]; velocities: (N, 3) world frame
    [vx m/s, vy m/s, yaw rate rad/s]; commands per robot (2,): (vx, vy) m/s for a single
    integrator, (v m/s, omega rad/s) for a unicycle."""

    poses: np.ndarray
    velocities: np.ndarray

    def apply(self, i: int, command) -> None:
        """Robot i executes `command` from now on."""

    def step(self, commands: np.ndarray, dt: float) -> None:
        """Apply commands (N, 2) to every robot, then advance dt seconds."""

    def advance(self, dt: float) -> None:
        """Integrate dt seconds with the commands being executed."""

    def place(self, poses: np.ndarray) -> None:
        """Put the robots at poses (N, 3), at rest."""

    def close(self) -> None:
        """Release what the engine holds."""


def make_engine(world: World, gui: bool = False) -> Engine:
    """The engine the world file names (`engine = "kinematic" | "pybullet"`)."""
    if world.engine == "kinematic":
        from distrecon.engines.kinematic import KinematicWorld

        return KinematicWorld(world)
    if world.engine == "pybullet":
        from distrecon.engines.pybullet_ import PyBulletWorld

        return PyBulletWorld(world, gui=gui)
    raise ValueError(f"world engine {world.engine!r} is not available")
