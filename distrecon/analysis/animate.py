"""An animation of a recorded run: a GIF (or an MP4 where ffmpeg exists), drawn headless from its trace.

Top down, with matplotlib (Agg): the arena and its obstacles; each robot as its footprint with a
heading tick, its trail, its R_s disc (no other robot's centre may enter it) and its R_c disc (the
short-range radio's reach); the union graph's edges coloured by their life-cycle state (grey
waiting, orange active, green connected, blue done, red once a deadline was missed, see
analysis.scene.edge_view); time and window in the title. Frame k shows the run at k * speed / fps
seconds of run time, so a run of D s gives floor(D * fps / speed) + 1 frames: the same trace,
fps and speed give the same frames.
"""

from __future__ import annotations

import logging
import math
import shutil
import sys
from pathlib import Path

import numpy as np

from distrecon.analysis.scene import (ACTIVE, CONNECTED, DONE, MISSED, ROBOT_COLOURS, STATE_COLOURS, WAITING,
                                      edge_view, footprint)
from distrecon.analysis.series import Series
from distrecon.errors import UsageError
from distrecon.protocol.trace import Trace

WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}


class AnimationError(UsageError, ValueError):
    """The animation cannot be made (an unknown format, no ffmpeg for an MP4, no states)."""


def frame_times(duration: float, fps: float, speed: float) -> np.ndarray:
    """Run times (s) of the frames: every speed / fps s from 0 through `duration`."""
    n = int(math.floor(duration * fps / speed + 1e-9)) + 1
    return np.arange(n) * (speed / fps)


def animate(trace: Trace, out: str | Path, fps: float = 10.0, speed: float = 1.0, trail: float = 10.0,
            width_px: int = 640, dpi: int = 80, progress: bool = False) -> dict:
    """Write the animation of `trace` to `out` (.gif, or .mp4 with ffmpeg). Returns
    {"out", "frames", "fps", "speed", "duration"}."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in WRITERS:
        raise AnimationError(f"{out}: the animation must be a .gif or an .mp4")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise AnimationError(f"{out}: an MP4 needs ffmpeg on the PATH (not found); write a .gif instead")
    if not (fps > 0 and speed > 0 and math.isfinite(fps) and math.isfinite(speed)):
        raise AnimationError(f"fps and speed must be positive, got fps {fps}, speed {speed}")

    import matplotlib

    matplotlib.use("Agg")
    logging.getLogger("matplotlib.animation").setLevel(logging.WARNING)  # not "Animation.save using ..."
    from matplotlib import animation
    from matplotlib import pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    world = trace.world
    s = Series(trace)
    known = np.flatnonzero(np.isfinite(s.centres).all(axis=(1, 2)))
    if not len(known):
        raise AnimationError(f"{trace.path}: no tick at which every robot's state is known: nothing to draw")
    stamps = s.stamps[known]
    poses = s.poses[known]
    t0, t_end = float(stamps[0]), float(stamps[-1])
    times = t0 + frame_times(t_end - t0, fps, speed)
    status_stamps = np.array([m["header"]["stamp"] for m in s.status]) if s.status else np.zeros(0)

    ar = world.arena
    (x0, x1), (y0, y1) = ar.x, ar.y
    margin = 0.3
    aspect = (y1 - y0 + 2 * margin) / (x1 - x0 + 2 * margin)
    width_in = width_px / dpi
    header = 0.5  # in: the title, and the legend below it
    height_in = width_in * aspect + header
    fig = plt.figure(figsize=(width_in, height_in), dpi=dpi)
    ax = fig.add_axes((0.0, 0.0, 1.0, (width_in * aspect) / height_in))
    ax.set_xlim(x0 - margin, x1 + margin)
    ax.set_ylim(y0 - margin, y1 + margin)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=True, facecolor=(0.97, 0.97, 0.95),
                                              edgecolor=(0.3, 0.3, 0.3), linewidth=2))
    for o in ar.obstacles:
        ax.add_patch(Circle(o.center, o.radius, color=(0.8, 0.45, 0.2)))
    title = fig.text(0.5, 1 - 0.13 / height_in, "", ha="center", va="center", fontsize=9)
    edges = LineCollection([], linewidths=2.0, zorder=2)
    ax.add_collection(edges)
    r = footprint(world)
    robots = []
    for i, rid in enumerate(world.ids):
        rgb = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
        rc = Circle((0, 0), world.comm_range, facecolor=(*rgb, 0.05), edgecolor=(*rgb, 0.35), linewidth=0.6,
                    linestyle="--", zorder=1)
        rs = Circle((0, 0), world.safety.radius, facecolor=(*rgb, 0.12), edgecolor=(*rgb, 0.6), linewidth=0.6, zorder=1)
        body = Circle((0, 0), r, color=rgb, zorder=4)
        for patch in (rc, rs, body):
            ax.add_patch(patch)
        trail_line, = ax.plot([], [], color=rgb, linewidth=1.0, alpha=0.6, zorder=3)
        heading, = ax.plot([], [], color="k", linewidth=1.5, zorder=5)
        label = ax.text(0, 0, rid, fontsize=8, zorder=6)
        robots.append((rc, rs, body, trail_line, heading, label))
    fig.legend(handles=[Line2D([], [], color=STATE_COLOURS[k], linewidth=2, label=k)
                       for k in (WAITING, ACTIVE, CONNECTED, DONE, MISSED)],
               loc="center", bbox_to_anchor=(0.5, 1 - 0.36 / height_in), fontsize=7, frameon=False, ncol=5,
               handlelength=1.2, columnspacing=0.8)

    def draw(f: int):
        t = float(times[f])
        k = int(min(np.searchsorted(stamps, t + 1e-9, side="right") - 1, len(stamps) - 1))
        k = max(k, 0)
        first = int(np.searchsorted(stamps, t - trail))
        for i, (rc, rs, body, trail_line, heading, label) in enumerate(robots):
            x, y, yaw = poses[k, i]
            for patch in (rc, rs, body):
                patch.center = (x, y)
            trail_line.set_data(poses[first:k + 1, i, 0], poses[first:k + 1, i, 1])
            heading.set_data([x, x + 1.6 * r * math.cos(yaw)], [y, y + 1.6 * r * math.sin(yaw)])
            label.set_position((x + r, y + r))
        j = int(np.searchsorted(status_stamps, t + 1e-9, side="right")) - 1
        status = s.status[j] if j >= 0 else None
        view = edge_view(world, status, t)
        edges.set_segments([[poses[k, e.i, :2], poses[k, e.j, :2]] for e in view])
        edges.set_color([e.colour for e in view])
        edges.set_linestyles(["dotted" if e.state == WAITING and not e.missed else "solid" for e in view])
        window = (status or {}).get("window")
        text = f"{world.name}   t = {t:6.2f} s"
        if window:
            text += f"   window {window['index']} [{window['start']:.0f}, {window['deadline']:.0f}) s"
            active = [e for e in view if e.state == ACTIVE]
            if active:
                text += f"   {len(active)} active"
        title.set_text(text)
        return []

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(times), desc=f"animate {out.name}", unit="frame", file=sys.stderr, leave=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        if suffix == ".gif":
            _gif(fig, ax, [edges, title] + [a for parts in robots for a in parts], draw, len(times), out, fps, bar)
        else:  # matplotlib's ffmpeg writer, every frame drawn in full
            writer = animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
            with writer.saving(fig, str(out), dpi):
                for f in range(len(times)):
                    draw(f)
                    writer.grab_frame()
                    if bar is not None:
                        bar.update(1)
    finally:
        plt.close(fig)
        if bar is not None:
            bar.close()
    return {"out": out, "frames": int(len(times)), "fps": fps, "speed": speed, "duration": t_end - t0}


def _gif(fig, ax, moving, draw, n: int, out: Path, fps: float, bar) -> None:
    """Blitted frames into a GIF with Pillow: the still part (arena, obstacles, legend) is drawn
    once, each frame only redraws what moves; palettes without dithering (small, deterministic)."""
    from PIL import Image

    for a in moving:
        a.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    order = sorted(moving, key=lambda a: a.get_zorder())
    frames = []
    for f in range(n):
        canvas.restore_region(background)
        draw(f)
        for a in order:
            (ax if a.axes is ax else fig).draw_artist(a)
        rgb = np.asarray(canvas.buffer_rgba())[:, :, :3]
        frames.append(Image.fromarray(rgb.copy()).quantize(colors=128, method=Image.Quantize.FASTOCTREE,
                                                           dither=Image.Dither.NONE))
        if bar is not None:
            bar.update(1)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=int(round(1000 / fps)), loop=0,
                   disposal=1)
