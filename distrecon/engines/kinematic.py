"""The kinematic world engine: robots integrated exactly from their velocity commands.

Commands per robot (N, 2): single integrators take (v_x, v_y) in the world frame (m/s);
unicycles take (v m/s, omega rad/s) and move along the exact arc over each step. The engine
holds the command each robot is executing: `apply` changes one, `advance` integrates all.
"""

from __future__ import annotations

import numpy as np

from distrecon.control import unicycle
from distrecon.world.model import World


class KinematicWorld:
    """Poses (N, 3) [x m, y m, yaw rad], the commands being executed (N, 2) and the
    world-frame velocities (N, 3) [vx, vy, yaw rate] they produce."""

    def __init__(self, world: World):
        self.world = world
        self.poses = np.array([r.start for r in world.robots], dtype=float).reshape(-1, 3)
        self.unicycle = np.array(world.unicycle_mask)
        self.commands = np.zeros((world.n, 2))
        self.velocities = np.zeros((world.n, 3))

    def apply(self, i: int, command) -> None:
        """Robot i executes `command` (2,) from now on."""
        cmd = np.asarray(command, dtype=float).reshape(2)
        if not np.all(np.isfinite(cmd)):
            raise ValueError("non-finite velocity command")
        self.commands[i] = cmd

    def step(self, commands: np.ndarray, dt: float) -> None:
        """Apply commands (N, 2) to every robot, then advance dt seconds."""
        cmd = np.asarray(commands, dtype=float).reshape(self.world.n, 2)
        if not np.all(np.isfinite(cmd)):
            raise ValueError("non-finite velocity command")
        self.commands = cmd.copy()
        self.advance(dt)

    def advance(self, dt: float) -> None:
        """Integrate every robot over dt seconds with the commands it is executing."""
        self.poses, self.velocities = unicycle.advance_team(self.poses, self.commands, dt, self.unicycle)

    def close(self) -> None:
        """Nothing to release (the PyBullet engine disconnects its client here)."""

    def place(self, poses: np.ndarray) -> None:
        """Put the robots at poses (N, 3), at rest (a world resuming a run)."""
        self.poses = np.asarray(poses, dtype=float).reshape(self.world.n, 3).copy()
        self.commands = np.zeros((self.world.n, 2))
        self.velocities = np.zeros((self.world.n, 3))
