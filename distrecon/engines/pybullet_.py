"""The PyBullet world engine: differential-drive robots on a ground plane, inside the arena's
walls, around its obstacles.

Same interface as `kinematic.KinematicWorld` (poses, velocities, apply, step, advance), so the
world process does not care which it runs. Every call goes through one explicit client
(DIRECT, or GUI when asked); there is no global PyBullet state.

A unicycle command (v m/s, omega rad/s) becomes wheel speed targets
omega_R,L = (v +- omega b/2) / r, scaled together (the curvature kept) into the wheel speed
limit, and the wheel motors track them with at most `wheel_torque` each (VELOCITY_CONTROL).
Physics runs at `physics_rate` (240 Hz by default) whatever the control rate: `advance(dt)`
steps as many whole physics steps as dt holds and carries the remainder.

The pose published is that of the URDF base frame (the middle of the wheel axle), not
PyBullet's base centre of mass; velocities are those of that point, in the world frame.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from distrecon.engines.quiet import quiet_fds as _quiet_stdout

with _quiet_stdout():
    import pybullet
    from pybullet_utils import bullet_client

from distrecon.control.unicycle import limit_wheels
from distrecon.world.model import World

log = logging.getLogger(__name__)

WALL_HEIGHT = 0.3  # m
WALL_THICKNESS = 0.1  # m
OBSTACLE_HEIGHT = 0.4  # m


class PyBulletWorld:
    def __init__(self, world: World, gui: bool = False):
        self.world = world
        opts = world.pybullet
        self.uni = world.unicycle
        with _quiet_stdout():
            self.bc = bullet_client.BulletClient(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
        bc = self.bc
        bc.resetSimulation()
        bc.setGravity(0, 0, -9.81)
        self.physics_dt = 1.0 / opts.physics_rate
        bc.setTimeStep(self.physics_dt)
        bc.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        self._carry = 0.0
        self._build_scene()
        self.bodies = []
        self.wheels = []  # (left joint, right joint) per robot
        path = str(opts.robot_path(world.source))
        for r in world.robots:
            x, y, yaw = r.start
            body = bc.loadURDF(path, basePosition=[x, y, opts.wheel_radius],
                               baseOrientation=bc.getQuaternionFromEuler([0, 0, yaw]),
                               flags=pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_IMPLICIT_CYLINDER)
            self.bodies.append(body)
            self.wheels.append(self._setup_robot(body, path))
        self.n = world.n
        self.commands = np.zeros((self.n, 2))
        self.max_wheel = self.uni.wheel_speed_limit / opts.wheel_radius  # rad/s
        self._offset = [np.array(bc.getDynamicsInfo(b, -1)[3]) for b in self.bodies]  # CoM in the base frame
        self.poses = np.zeros((self.n, 3))
        self.velocities = np.zeros((self.n, 3))
        self._read()

    # --- scene --------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        bc, ar = self.bc, self.world.arena
        plane = bc.createCollisionShape(pybullet.GEOM_PLANE)
        self.ground = bc.createMultiBody(0, plane)
        bc.changeDynamics(self.ground, -1, lateralFriction=1.0)
        (x0, x1), (y0, y1) = ar.x, ar.y
        t, h = WALL_THICKNESS, WALL_HEIGHT
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        walls = [((x1 - x0) / 2 + t, t / 2, (cx, y0 - t / 2)), ((x1 - x0) / 2 + t, t / 2, (cx, y1 + t / 2)),
                 (t / 2, (y1 - y0) / 2 + t, (x0 - t / 2, cy)), (t / 2, (y1 - y0) / 2 + t, (x1 + t / 2, cy))]
        grey = [0.55, 0.55, 0.55, 1]
        for hx, hy, (px, py) in walls:
            col = bc.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, h / 2])
            vis = bc.createVisualShape(pybullet.GEOM_BOX, halfExtents=[hx, hy, h / 2], rgbaColor=grey)
            bc.createMultiBody(0, col, vis, basePosition=[px, py, h / 2])
        for o in ar.obstacles:
            col = bc.createCollisionShape(pybullet.GEOM_CYLINDER, radius=o.radius, height=OBSTACLE_HEIGHT)
            vis = bc.createVisualShape(pybullet.GEOM_CYLINDER, radius=o.radius, length=OBSTACLE_HEIGHT,
                                       rgbaColor=[0.8, 0.45, 0.2, 1])
            bc.createMultiBody(0, col, vis, basePosition=[o.center[0], o.center[1], OBSTACLE_HEIGHT / 2])

    def _setup_robot(self, body: int, path: str) -> tuple[int, int]:
        bc = self.bc
        joints = {bc.getJointInfo(body, j)[1].decode(): j for j in range(bc.getNumJoints(body))}
        try:
            left, right = joints["left_wheel_joint"], joints["right_wheel_joint"]
        except KeyError:
            raise ValueError(f"{path}: a robot model needs joints left_wheel_joint and right_wheel_joint "
                             f"(has {', '.join(joints)})") from None
        track = abs(bc.getJointInfo(body, left)[14][1] - bc.getJointInfo(body, right)[14][1])
        if abs(track - self.uni.track_width) > 1e-3:
            raise ValueError(f"{path}: wheel track {track:.3f} m, but the world says "
                             f"unicycle.track_width = {self.uni.track_width:g} m")
        radius = bc.getCollisionShapeData(body, left)[0][3][1]
        if abs(radius - self.world.pybullet.wheel_radius) > 1e-3:
            raise ValueError(f"{path}: wheel radius {radius:.3f} m, but the world says "
                             f"pybullet.wheel_radius = {self.world.pybullet.wheel_radius:g} m")
        for link in range(-1, bc.getNumJoints(body)):
            bc.changeDynamics(body, link, lateralFriction=0.0, rollingFriction=0.0, spinningFriction=0.0)
        for wheel in (left, right):
            bc.changeDynamics(body, wheel, lateralFriction=1.0)
        # no default joint motors: only our velocity control drives the wheels
        bc.setJointMotorControlArray(body, [left, right], pybullet.VELOCITY_CONTROL, targetVelocities=[0, 0],
                                     forces=[self.world.pybullet.wheel_torque] * 2)
        return left, right

    # --- the engine interface -----------------------------------------------------------------
    def wheel_targets(self, command) -> tuple[float, float]:
        """(v, omega) -> (left, right) wheel speeds in rad/s within the limit, curvature kept."""
        v, w = float(command[0]), float(command[1])
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError("non-finite velocity command")
        v, w = (float(x) for x in limit_wheels(v, w, self.uni.track_width, self.max_wheel * self.world.pybullet.wheel_radius))
        half = self.uni.track_width / 2
        r = self.world.pybullet.wheel_radius
        left, right = (v - w * half) / r, (v + w * half) / r
        top = max(abs(left), abs(right))
        if top > self.max_wheel:
            left, right = left * self.max_wheel / top, right * self.max_wheel / top
        return left, right

    def apply(self, i: int, command) -> None:
        cmd = np.asarray(command, dtype=float).reshape(2)
        if not np.all(np.isfinite(cmd)):
            raise ValueError("non-finite velocity command")
        self.commands[i] = cmd
        left, right = self.wheel_targets(cmd)
        self.bc.setJointMotorControlArray(self.bodies[i], list(self.wheels[i]), pybullet.VELOCITY_CONTROL,
                                          targetVelocities=[left, right],
                                          forces=[self.world.pybullet.wheel_torque] * 2)

    def step(self, commands, dt: float) -> None:
        cmd = np.asarray(commands, dtype=float).reshape(self.n, 2)
        for i in range(self.n):
            self.apply(i, cmd[i])
        self.advance(dt)

    def advance(self, dt: float) -> None:
        self._carry += dt
        steps = int(math.floor(self._carry / self.physics_dt + 1e-9))
        self._carry -= steps * self.physics_dt
        for _ in range(steps):
            self.bc.stepSimulation()
        if steps:
            self._read()

    def _read(self) -> None:
        bc = self.bc
        for i, body in enumerate(self.bodies):
            com, q = bc.getBasePositionAndOrientation(body)
            lin, ang = bc.getBaseVelocity(body)
            rot = np.array(bc.getMatrixFromQuaternion(q)).reshape(3, 3)
            arm = -rot @ self._offset[i]  # from the CoM to the base frame's origin
            origin = np.array(com) + arm
            yaw = bc.getEulerFromQuaternion(q)[2]
            vel = np.array(lin) + np.cross(ang, arm)
            self.poses[i] = (origin[0], origin[1], yaw)
            self.velocities[i] = (vel[0], vel[1], ang[2])

    def place(self, poses) -> None:
        """Put the robots at poses (N, 3) [axle x, y, yaw], at rest (a world resuming a run)."""
        bc = self.bc
        for i, (x, y, yaw) in enumerate(np.asarray(poses, dtype=float).reshape(self.n, 3)):
            q = bc.getQuaternionFromEuler([0, 0, yaw])
            rot = np.array(bc.getMatrixFromQuaternion(q)).reshape(3, 3)
            com = np.array([x, y, self.world.pybullet.wheel_radius]) + rot @ self._offset[i]
            bc.resetBasePositionAndOrientation(self.bodies[i], com.tolist(), q)
            bc.resetBaseVelocity(self.bodies[i], [0, 0, 0], [0, 0, 0])
            self.apply(i, np.zeros(2))
        self._read()

    def close(self) -> None:
        if self.bc is not None:
            self.bc.disconnect()
            self.bc = None
