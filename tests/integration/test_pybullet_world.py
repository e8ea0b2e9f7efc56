"""The PyBullet engine: fidelity against the kinematic unicycle, its model, and snapshots."""

from pathlib import Path

import numpy as np
import pytest

from distrecon.control.controller import Controller
from distrecon.control.patrol import team_routes, team_step
from distrecon.control.unicycle import control_points
from distrecon.engines.kinematic import KinematicWorld
from distrecon.engines.pybullet_ import PyBulletWorld
from distrecon.world.load import load_world

PATROL5 = Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml"


def test_one_tick_tracking_error_against_the_kinematic_unicycle():
    """Drive PyBullet with the coordinator's commands; from each PyBullet pose, predict one tick
    with the exact kinematic unicycle. Measured: p50 < 0.1 mm, p99 1.7 cm, max 2.7 cm (patrol5,
    60 s); asserted with some margin over 20 s."""
    world = load_world(PATROL5)
    pb, kin = PyBulletWorld(world), KinematicWorld(world)
    ctrl = Controller(world)
    routes = team_routes(world.robots, world.patrol)
    dt = world.control.dt
    errors = []
    try:
        for k in range(int(20 / dt)):
            u_nom, _ = team_step(routes, control_points(pb.poses, ctrl.l_robot))
            cmd = ctrl.step(k * dt, pb.poses, u_nom).commands
            kin.poses = pb.poses.copy()
            pb.step(cmd, dt)
            kin.step(cmd, dt)
            errors.append(np.linalg.norm(pb.poses[:, :2] - kin.poses[:, :2], axis=1))
    finally:
        pb.close()
    errors = np.concatenate(errors)
    assert np.median(errors) < 1e-3
    assert np.percentile(errors, 99) < 0.03 and errors.max() < 0.05


def test_the_model_matches_the_world_file(tmp_path):
    text = PATROL5.read_text().replace("track_width = 0.16", "track_width = 0.20")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('robot = "assets/diffbot/diffbot.urdf"',
                                f'robot = "{PATROL5.parent / "assets/diffbot/diffbot.urdf"}"'))
    with pytest.raises(ValueError, match="track"):
        PyBulletWorld(load_world(bad))


def test_pose_is_the_axle_and_wheel_limits_hold():
    world = load_world(PATROL5)
    pb = PyBulletWorld(world)
    try:
        start = pb.poses.copy()
        assert np.allclose(start[:, :2], [r.start[:2] for r in world.robots], atol=1e-3)
        left, right = pb.wheel_targets([5.0, 20.0])  # far beyond the limits
        limit = world.unicycle.wheel_speed_limit / world.pybullet.wheel_radius
        assert max(abs(left), abs(right)) == pytest.approx(limit)
        assert (right - left) / (right + left) == pytest.approx(20.0 * 0.08 / 5.0)  # curvature kept
    finally:
        pb.close()


def test_snapshots_are_rendered_headless(tmp_path):
    from PIL import Image

    from distrecon.cli import main
    from distrecon.launch.run import run

    world = load_world(PATROL5, overrides={"duration": 2.0, "engine": "kinematic"})
    run(world, tmp_path, world_text=PATROL5.read_text())
    assert main(["snapshot", str(tmp_path), "--at", "0,1,2"]) == 0
    pngs = sorted((tmp_path / "figures").glob("snapshot_*.png"))
    assert len(pngs) == 3
    img = np.asarray(Image.open(pngs[-1]))
    assert img.shape[0] > 300 and img.shape[1] > 500
    assert len(np.unique(img.reshape(-1, img.shape[2]), axis=0)) > 20  # robots, edges, walls, not a blank
    # times past the trace's end draw its last tick, once (an early-ended run's middle and end)
    from distrecon.analysis.snapshots import render
    from distrecon.protocol.trace import open_trace

    again = render(open_trace(tmp_path), [2.0, 30.0, 60.0], tmp_path / "late")
    assert [p.name for p in again] == [pngs[-1].name] and len(list((tmp_path / "late").iterdir())) == 1
