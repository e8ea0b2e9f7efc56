"""Real time over a real link latency: the most demanding cells of the fault matrix, pinned.

`distrecon bench faults` runs the whole matrix (docs/performance.md); here patrol5 as shipped
(PyBullet) in real time with 200 ms each way (+-50 ms jitter, reordering): safe, its judged
window satisfied, almost no fallbacks, and exit code 0 — before the realtime coordinator
predicted through the delay it collided (min pair 0.22 m against R_s 0.4 m) and exited 0.
"""

import json

import pytest

from runtime_helpers import WORLDS, UpRun, expected_code

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_patrol5_in_real_time_with_200_ms_each_way_is_safe_and_meets_its_window(tmp_path):
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--faults", str(WORLDS / "faults" / "latency200.toml"),
               "--duration", "35", "--no-report") as up:
        code, stdout, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == expected_code(m) == 0, stdout[-2000:] + stderr[-2000:]
    assert m["safety_ok"] and m["min_pair_distance"] >= m["safety_radius"]
    assert m["windows_judged"] == 1 and m["windows_satisfied"] == 1
    assert m["qp"]["fallbacks"] <= 0.01 * m["qp"]["solves"]
    pr = m["prediction"]
    assert pr and 0.3 < pr["horizon_p50_s"] < 1.0  # ~200 ms up + ~200 ms down, predicted through
    assert m["nodes"]["world"]["latency_p50_ms"] > 300  # the link really was that slow


def test_under_loss_every_world_tick_gets_its_control_tick(tmp_path):
    """30% loss on every link: a tick that lost some of its states is computed at its gather
    deadline (half a tick after its first state) on those that came. The coordinator once
    slept past that deadline until the next tick's first state and skipped the tick: 220 of
    400 computed."""
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--faults",
               str(WORLDS / "faults" / "loss30.toml"), "--duration", "15", "--no-report") as up:
        code, stdout, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == expected_code(m) == 0, stdout[-2000:] + stderr[-2000:]
    ticks = m["nodes"]["coordinator"]["ticks"]
    assert ticks >= 0.95 * 15 * 20, ticks  # a tick whose every state was lost has nothing to plan from: 0.3^5
    assert m["safety_ok"]


def test_a_missed_window_or_a_collision_is_exit_code_3(tmp_path):
    """The outcome in the exit code: `up` finished (no process failed) but the nominal policy
    never reconnects, so its judged window is missed: 3, not 0 and not 1."""
    with UpRun("patrol5.toml", tmp_path, "--policy", "nominal", "--engine", "kinematic", "--duration", "31",
               "--no-report") as up:
        code, stdout, _ = up.wait(timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["windows_judged"] == 1 and m["windows_satisfied"] == 0
    assert code == 3 and "outcome: 1 of 1 windows missed" in stdout
