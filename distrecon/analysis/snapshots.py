"""Top-down snapshots of a run, like the paper's: rendered headless from a trace.

PyBullet's TinyRenderer (no display needed) draws the arena, its walls and obstacles, and the
robots at the poses recorded at each chosen time, with their trails of the last `trail` seconds.
Communication edges are drawn as thin bars between robots within R_c: green for an edge of the
union graph, grey for other pairs in range; union-graph edges out of range are drawn as thin red
bars. Labels (robot ids, time, window) are written with Pillow. The robot model is the world's
URDF when the file is still where the world says, else a disc. Because it renders from the trace,
it works for any world engine, and for runs of real robots.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from distrecon.analysis.series import Series
from distrecon.engines.quiet import quiet_fds as _quiet_stdout
from distrecon.protocol.trace import Trace

with _quiet_stdout():
    import pybullet
    from pybullet_utils import bullet_client

log = logging.getLogger(__name__)

COLOURS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
           (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]
PIXELS_PER_M = 80


def _bar(bc, a, b, width, rgba, z=0.012):
    """A thin flat box from a to b (visual only)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    if length < 1e-6:
        return
    mid = (a + b) / 2
    yaw = math.atan2(b[1] - a[1], b[0] - a[0])
    vis = bc.createVisualShape(pybullet.GEOM_BOX, halfExtents=[length / 2, width / 2, 0.002], rgbaColor=rgba)
    bc.createMultiBody(0, -1, vis, basePosition=[mid[0], mid[1], z], baseOrientation=bc.getQuaternionFromEuler([0, 0, yaw]))


def render(trace: Trace, times: list[float], out_dir: str | Path, trail: float = 10.0) -> list[Path]:
    """Write <out_dir>/snapshot_<tttt.tt>s.png for each time t (s), named by the time of the tick
    drawn: the first at or after t at which every robot's state is known (times past the end:
    the last such tick; a tick asked for twice is drawn once). Returns the paths written."""
    world = trace.world
    s = Series(trace)
    if not len(s.stamps):
        raise ValueError(f"{trace.path}: no robot states to draw")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    urdf = world.pybullet.robot_path(world.source)
    # ticks at which every robot has been seen (robot bridges join one by one)
    complete = np.flatnonzero(np.isfinite(s.poses).all(axis=(1, 2)))
    if not len(complete):
        raise ValueError(f"{trace.path}: no tick at which every robot's state is known")
    ticks = [int(complete[min(np.searchsorted(s.stamps[complete], t - 1e-9), len(complete) - 1)]) for t in times]
    return [_render_one(world, s, k, urdf if urdf.is_file() else None, out, trail) for k in dict.fromkeys(ticks)]


def _render_one(world, s: Series, k: int, urdf: Path | None, out: Path, trail: float) -> Path:
    with _quiet_stdout():
        bc = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    try:
        ar = world.arena
        (x0, x1), (y0, y1) = ar.x, ar.y
        floor = bc.createVisualShape(pybullet.GEOM_BOX, halfExtents=[(x1 - x0) / 2, (y1 - y0) / 2, 0.005],
                                     rgbaColor=[0.96, 0.96, 0.94, 1])
        bc.createMultiBody(0, -1, floor, basePosition=[(x0 + x1) / 2, (y0 + y1) / 2, -0.005])
        for a, b in (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))):
            _bar(bc, a, b, 0.06, [0.35, 0.35, 0.35, 1], z=0.05)
        for o in ar.obstacles:
            vis = bc.createVisualShape(pybullet.GEOM_CYLINDER, radius=o.radius, length=0.4, rgbaColor=[0.8, 0.45, 0.2, 1])
            bc.createMultiBody(0, -1, vis, basePosition=[o.center[0], o.center[1], 0.2])
        centres = s.centres[k]
        # trails
        first = int(np.searchsorted(s.stamps, s.stamps[k] - trail))
        for i in range(world.n):
            rgb = COLOURS[i % len(COLOURS)]
            pts = s.centres[first:k + 1:4, i]
            for a, b in zip(pts[:-1], pts[1:]):
                _bar(bc, a, b, 0.025, [*rgb, 0.6], z=0.004)
        # communication edges
        union = {tuple(e) for e in world.union_edges}
        for i in range(world.n):
            for j in range(i + 1, world.n):
                d = np.linalg.norm(centres[i] - centres[j])
                required = (i, j) in union
                if d <= world.comm_range:
                    _bar(bc, centres[i], centres[j], 0.05 if required else 0.025,
                         [0.1, 0.7, 0.2, 1] if required else [0.6, 0.6, 0.6, 1], z=0.02)
                elif required:
                    _bar(bc, centres[i], centres[j], 0.015, [0.85, 0.2, 0.2, 0.8], z=0.016)
        # robots
        for i, pose in enumerate(s.poses[k]):
            rgb = COLOURS[i % len(COLOURS)]
            quat = bc.getQuaternionFromEuler([0, 0, pose[2]])
            if urdf is not None and world.robots[i].dynamics == "unicycle":
                body = bc.loadURDF(str(urdf), basePosition=[pose[0], pose[1], world.pybullet.wheel_radius],
                                   baseOrientation=quat, useFixedBase=True)
                bc.changeVisualShape(body, -1, rgbaColor=[*rgb, 1])
            else:
                vis = bc.createVisualShape(pybullet.GEOM_CYLINDER, radius=world.safety.radius / 2, length=0.08,
                                           rgbaColor=[*rgb, 1])
                bc.createMultiBody(0, -1, vis, basePosition=[pose[0], pose[1], 0.04], baseOrientation=quat)
        # camera: straight down from far away (nearly orthographic), arena filling the image
        margin = 0.4
        width = int((x1 - x0 + 2 * margin) * PIXELS_PER_M)
        height = int((y1 - y0 + 2 * margin) * PIXELS_PER_M)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        dist = 60.0
        fov = math.degrees(2 * math.atan((y1 - y0 + 2 * margin) / 2 / dist))
        view = bc.computeViewMatrix([cx, cy, dist], [cx, cy, 0], [0, 1, 0])
        proj = bc.computeProjectionMatrixFOV(fov, width / height, dist - 2, dist + 2)
        _, _, rgba, _, _ = bc.getCameraImage(width, height, view, proj, renderer=pybullet.ER_TINY_RENDERER,
                                             lightDirection=[0.3, 0.4, 1.0], shadow=0)
        image = Image.fromarray(np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3])
        pixel = _projector(view, proj, width, height)
        draw = ImageDraw.Draw(image)
        for i, rid in enumerate(world.ids):
            u, v = pixel(centres[i])
            draw.text((u + 10, v - 18), rid, fill=(20, 20, 20))
        t = float(s.stamps[k])
        window = _window_at(s, t)
        draw.text((8, 6), f"{world.name}  t = {t:.2f} s" + (f"  window {window}" if window is not None else ""),
                  fill=(20, 20, 20))
        path = out / f"snapshot_{t:07.2f}s.png"
        image.save(path)
        return path
    finally:
        bc.disconnect()


def _projector(view, proj, width, height):
    """World point (x, y) on the floor -> pixel (u, v), through the camera's own matrices."""
    V = np.array(view).reshape(4, 4).T
    P = np.array(proj).reshape(4, 4).T
    M = P @ V

    def pixel(p):
        clip = M @ np.array([p[0], p[1], 0.0, 1.0])
        ndc = clip[:3] / clip[3]
        return (ndc[0] + 1) / 2 * width, (1 - ndc[1]) / 2 * height

    return pixel


def _window_at(s: Series, t: float):
    index = None
    for msg in s.status:
        if msg["header"]["stamp"] > t + 1e-9:
            break
        if msg.get("window"):
            index = msg["window"]["index"]
    return index
