"""The local safety layer end to end: real processes over Zenoh (lockstep parity with the
in-process runner, a coordinator SIGKILLed in real time) and the in-process runner (a robot cut
off mid-rendezvous keeps it without the base)."""

import json
import os
import signal
import subprocess
import sys

import pytest
from runtime_helpers import WORLDS, UpRun, expected_code, run_bus, wait_for_sim_time
from test_runtime import by_topic, same

pytestmark = pytest.mark.slow

LOCAL = ("--set", "local.enabled=true")


def run_inprocess(out, *args) -> dict:
    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(WORLDS / "patrol5.toml"), "--out", str(out),
                           "-q", "--engine", "kinematic", *args], capture_output=True, text=True, timeout=300)
    m = json.loads((out / "metrics.json").read_text())
    assert proc.returncode == expected_code(m), proc.stderr
    return m


def test_up_in_lockstep_with_the_local_layer_gives_runs_trace_under_an_outage(tmp_path):
    """outage5s cuts r3 from the base 12-17 s: it runs on its local layer instead of standing,
    and `up` (world, agents, channel, coordinator as processes) and `run` agree to 1e-9."""
    args = ("--engine", "kinematic", "--faults", "outage5s", "--duration", "20", *LOCAL)
    with UpRun("patrol5.toml", tmp_path / "up", "--no-report", *args) as up:
        code, _, stderr = up.wait(timeout=600)
    assert code == 0, stderr
    m_run = run_inprocess(tmp_path / "run", *args[2:])
    a, b = by_topic(tmp_path / "run"), by_topic(tmp_path / "up")
    assert sorted(a) == sorted(b) and "robot/r3/local" in a
    for topic in a:
        assert sorted(a[topic]) == sorted(b[topic]), topic
        for seq, msg in a[topic].items():
            assert same(msg, b[topic][seq]), (topic, seq)
    m_up = json.loads((tmp_path / "up" / "metrics.json").read_text())
    assert m_up["local"] == m_run["local"]
    lo = m_up["local"]
    assert lo["time_local_s"]["r3"] >= 4.0 and lo["stood_still_s"]["r3"] < 0.5 and lo["fallbacks"] == 0
    assert sum(v for k, v in lo["time_local_s"].items() if k != "r3") == 0.0  # nobody else needed it
    assert m_up["safety_ok"] and m_up["nodes"]["world"]["local_takeovers"] == 1


def test_a_robot_cut_off_mid_rendezvous_keeps_it_without_the_base(tmp_path):
    """r3 loses the base at 35 s, while its window-1 reconnection with r1 (triggered at 34.2 s) is
    under way. Central-only, r3 stands on its watchdog and the edge is not realised; with the local
    layer r3 keeps the reconnection row toward r1's last known point and the pair meets."""
    faults = tmp_path / "r3-cut.toml"
    faults.write_text('[[channel.outages]]\nrobot = "r3"\nstart = 35.0\nend = 61.0\n')
    central = run_inprocess(tmp_path / "central", "--faults", str(faults), "--duration", "42")
    local = run_inprocess(tmp_path / "local", "--faults", str(faults), "--duration", "42", *LOCAL)

    def r1_r3(m):
        return next(e for e in m["windows"][1]["edges"] if e["edge"] == ["r1", "r3"])

    assert r1_r3(central)["triggered_at"] < 35.0 and r1_r3(central)["connected_at"] is None
    assert r1_r3(local)["connected_at"] is not None and r1_r3(local)["without_base"]
    assert {"window": 1, "edge": ["r1", "r3"], "connected_at": r1_r3(local)["connected_at"]} in \
        local["local"]["edges_without_base"]
    assert local["local"]["stood_still_s"]["r3"] < 1.0 < central["local"]["stood_still_s"]["r3"]
    assert local["safety_ok"] and central["safety_ok"]


@pytest.mark.realtime
def test_a_lost_coordinator_costs_no_safety_and_no_standing_still(tmp_path):
    """Real time: the coordinator SIGKILLed at t = 6 s and restarted by up 6 s later. Every robot
    runs on its local layer meanwhile (instead of standing on its watchdog), keeps R_s, and hands
    back to the restarted coordinator."""
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--duration", "20",
               "--no-report", "--restart", "on-failure", "--set", "runtime.restart_delay=6", *LOCAL) as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            wait_for_sim_time(bus, 6.0)
        os.kill(manifest["processes"]["coordinator"], signal.SIGKILL)
        code, _, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == expected_code(m), stderr
    assert m["run"]["restarts"] == {"coordinator": 1} and m["run_complete"] and m["safety_ok"]
    lo = m["local"]
    assert all(t >= 3.0 for t in lo["time_local_s"].values()), lo["time_local_s"]
    assert lo["stood_still_total_s"] < 5.0, lo["stood_still_s"]
    world = m["nodes"]["world"]
    assert world["local_takeovers"] >= m["n_robots"] and world["local_handbacks"] >= m["n_robots"]
