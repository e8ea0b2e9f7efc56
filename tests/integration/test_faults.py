"""Fault injection with real processes (lockstep, so every run is reproducible): the shipped
fault files, honest reports, drop statistics, information flow, and process restarts."""

import json
import math
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from runtime_helpers import WORLDS, UpRun, run_bus, wait_for_sim_time, expected_code

from distrecon.analysis.series import Series
from distrecon.protocol.trace import open_trace
from distrecon.world.load import load_world

pytestmark = pytest.mark.slow
FAULTS = sorted((WORLDS / "faults").glob("*.toml"))
PATROL5 = WORLDS / "patrol5.toml"


def run_inprocess(tmp_path, *args):
    """`distrecon run` of patrol5 on the kinematic engine: these tests are about the channel and
    the data, not the physics (the PyBullet engine has its own tests)."""
    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(PATROL5), "--out", str(tmp_path), "-q",
                           "--engine", "kinematic", *args],
                          capture_output=True, text=True, timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert proc.returncode == expected_code(m), proc.stderr
    return m


def check_windows_honestly(run_dir, metrics):
    """Recompute from the raw states what every window claims."""
    trace = open_trace(run_dir)
    world = trace.world
    s = Series(trace)
    for w in metrics["windows"]:
        in_window = (s.stamps >= w["start"] - 1e-9) & (s.stamps < w["deadline"] - 1e-9)
        realised = True
        for e in w["edges"]:
            i, j = world.index(e["edge"][0]), world.index(e["edge"][1])
            gap = np.linalg.norm(s.centres[:, i] - s.centres[:, j], axis=1)
            met = in_window & (gap <= world.comm_range)
            if e["connected_at"] is not None:
                k = int(np.argmin(np.abs(s.stamps - e["connected_at"])))
                assert gap[k] <= world.comm_range, (w["index"], e["edge"], "reported realised but not in range")
            realised &= bool(met.any()) or (e["connected_at"] is not None and e["connected_at"] >= w["deadline"])
            if not met.any():
                realised = False
        if w["satisfied"] is True:
            assert realised, f"window {w['index']} reported satisfied although an edge never came within R_c"
        if w["complete"] and not realised:
            assert w["satisfied"] is False


def cut_offs(world):
    """(robot, start, end) for every scheduled outage and partition."""
    out = [(o.robot, o.start, o.end) for o in world.channel.outages]
    for p in world.channel.partitions:
        out += [(r, p.start, p.end) for r in p.robots]
    return out


def check_cut_off_robots_stop(run_dir, world):
    s = Series(open_trace(run_dir))
    twist = {}
    for topic, msg in open_trace(run_dir).records():
        if topic.startswith("robot/") and topic.endswith("/state"):
            twist.setdefault(msg["header"]["robot"], []).append((msg["header"]["stamp"], msg["twist"]))
    timeout = world.runtime.cmd_timeout
    for robot, start, end in cut_offs(world):
        series = [(t, np.linalg.norm(v[:2]), abs(v[2])) for t, v in twist[robot] if start <= t < end]
        stopped = [t for t, v, w in series if v < 0.02 and w < 0.05]
        assert stopped and stopped[0] <= start + timeout + 0.25, (robot, start, stopped[:1])
        settled = [(t, v) for t, v, w in series if t >= start + timeout + 0.25]
        assert all(v < 0.02 for _, v in settled), f"{robot} moved while cut off"



def needed_duration(faults) -> str:
    """Long enough for the file's scheduled faults and a window after them (30 s otherwise)."""
    world = load_world(PATROL5, faults=faults)
    ends = [end for _, _, end in cut_offs(world)]
    return "60" if ends and max(ends) > 25 else "30"


@pytest.mark.parametrize("faults", FAULTS, ids=lambda p: p.stem)
def test_every_fault_file_completes_safely(faults, tmp_path):
    with UpRun("patrol5.toml", tmp_path, "--faults", str(faults), "--no-report", "--engine", "kinematic",
               "--duration", needed_duration(faults)) as up:  # the faults, not the physics: kinematic
        code, _, stderr = up.wait(timeout=600)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == expected_code(m), stderr
    assert m["run_complete"] and m["safety_ok"], m["min_pair_distance"]
    assert m["min_pair_distance"] >= m["safety_radius"]
    world = load_world(PATROL5, faults=faults)
    check_windows_honestly(tmp_path, m)
    check_cut_off_robots_stop(tmp_path, world)
    if cut_offs(world):
        assert m["nodes"]["world"].get("watchdog_stops", 0) >= len(cut_offs(world))
    for loss in (world.channel.uplink.loss, world.channel.downlink.loss):
        if loss:
            assert sum(d["up"].get("dropped.loss", 0) for d in m["links"]["aux"].values()) > 0


@pytest.mark.parametrize("name,p", [("loss10", 0.1), ("loss30", 0.3)])
def test_drop_counts_match_the_configured_loss_and_repeat_with_the_seed(name, p, tmp_path):
    faults = WORLDS / "faults" / f"{name}.toml"
    a = run_inprocess(tmp_path / "a", "--faults", str(faults), "--duration", "30")
    b = run_inprocess(tmp_path / "b", "--faults", str(faults), "--duration", "30")
    assert a["links"] == b["links"]  # the same seed, the same drops
    for direction in ("up", "down"):
        sent = sum(d[direction]["sent"] for d in a["links"]["aux"].values())
        dropped = sum(d[direction].get("dropped.loss", 0) for d in a["links"]["aux"].values())
        bound = 4 * math.sqrt(p * (1 - p) / sent)
        assert abs(dropped / sent - p) <= bound, (direction, dropped, sent)
    other_seed = run_inprocess(tmp_path / "c", "--faults", str(faults), "--duration", "30", "--seed", "7")
    assert other_seed["links"] != a["links"]


def test_the_summary_says_what_the_faults_did(tmp_path):
    """r3 off the auxiliary layer from 12 s to 17 s: the summary names the drops, the watchdog
    stop and the robot the coordinator planned around without a fresh state, and when."""
    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(PATROL5), "--out", str(tmp_path), "-q",
                           "--engine", "kinematic", "--faults", "outage5s", "--duration", "20"],
                          capture_output=True, text=True, timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert proc.returncode == expected_code(m) == 0, proc.stderr
    assert list(m["stale_robots"]) == ["r3"]
    r3 = m["stale_robots"]["r3"]
    assert 12.0 <= r3["from_s"] <= 13.0 and 16.5 <= r3["to_s"] <= 17.5 and 3.5 <= r3["seconds"] <= 5.0, r3
    lines = proc.stdout.splitlines()
    dropped = next(line for line in lines if line.startswith("auxiliary layer dropped: "))
    assert "up " in dropped and "down " in dropped
    assert any(line.startswith("watchdog stops") for line in lines) == bool(m["nodes"]["world"].get("watchdog_stops"))
    assert any(line.startswith("robots planned around without a fresh state") and "r3 " in line for line in lines)


def test_reports_are_honest_when_windows_fail(tmp_path):
    """nominal never reconnects: its windows must be reported unsatisfied, edge by edge."""
    m = run_inprocess(tmp_path, "--policy", "nominal")
    assert any(w["satisfied"] is False for w in m["windows"])
    check_windows_honestly(tmp_path, m)


def test_information_flows_across_the_team(tmp_path):
    """Four windows without faults: every robot's data reaches every other robot (store and
    forward through r1), and the age of information stays within about two windows."""
    m = run_inprocess(tmp_path, "--duration", "120")
    aoi = m["age_of_information"]
    assert aoi["all_data_reached_everyone"]
    assert aoi["max_s"] <= 2.5 * 30.0
    assert m["data"]["bytes_delivered"] > 0 and m["data"]["contacts_with_data"] > 0
    exchanged = [e for w in json.loads((tmp_path / "metrics.json").read_text())["windows"] for e in w["edges"]]
    assert exchanged


@pytest.mark.parametrize("victim, aux", [("coordinator", "channel"), ("world", "channel"), ("agents/r1.r5", "channel"),
                                         ("channel", "channel"), ("coordinator", "direct"), ("world", "direct")])
def test_a_killed_process_is_restarted_and_the_run_recovers(victim, aux, tmp_path):
    """aux = direct: the run's messages are team messages, and a restarted world resumes from the
    recorder's newest TeamState, a restarted coordinator from its rows."""
    with UpRun("patrol5.toml", tmp_path, "--restart", "on-failure", "--no-report", "--duration", "40",
               "--engine", "kinematic", "--set", f"runtime.aux={aux}") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            wait_for_sim_time(bus, 15.0, timeout=120)
        os.kill(manifest["processes"][victim], signal.SIGKILL)
        code, _, stderr = up.wait(timeout=600)
    assert code == 0, stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["run"]["restarts"] == {victim: 1}
    assert m["run_complete"] and m["safety_ok"]
    assert m["duration_s"] == pytest.approx(40.0)
    assert m["windows"][0]["satisfied"] is True and all(w["satisfied"] is not False for w in m["windows"])
    assert "restarted by up" in (tmp_path / "logs" / f"{victim.replace('/', '-')}.log").read_text()
