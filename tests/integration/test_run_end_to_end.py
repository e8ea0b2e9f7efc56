"""`distrecon run` end to end, as a user runs it: a subprocess, a run directory, metrics.json."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from distrecon.protocol.trace import raw_records

from runtime_helpers import expected_code  # noqa: E402

WORLDS = Path(__file__).resolve().parents[2] / "worlds"
POLICIES = ["adaptive_ptcbf", "ptcbf:0.5", "ptcbf:15", "ftcbf", "mccst", "nominal"]
METRIC_KEYS = {"world", "policy", "n_robots", "duration_s", "windows", "joint_connectivity_ok",
               "min_pair_distance", "safety_radius", "safety_ok", "mean_control_deviation",
               "mean_distance_to_target", "qp"}
EDGE_KEYS = {"edge", "triggered_at", "h_at_trigger", "tp", "connected_at", "within_tp", "slack_used"}
pytestmark = pytest.mark.xdist_group("reconnect2")  # one worker runs the reconnect2 policies


def run(world, out, *args):
    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(WORLDS / world), "--out", str(out), *args],
                          capture_output=True, text=True, timeout=300)
    m = json.loads((out / "metrics.json").read_text())
    assert proc.returncode == expected_code(m), proc.stderr  # 3: finished, but a window missed or unsafe
    return m, proc.stdout


@pytest.fixture(scope="module")
def reconnect2_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("reconnect2")
    return {p: run("reconnect2.toml", base / p.replace(":", "_"), "--policy", p)[0] for p in POLICIES}


@pytest.mark.slow
@pytest.mark.parametrize("policy", POLICIES)
def test_reconnect2_every_policy(reconnect2_runs, policy):
    m = reconnect2_runs[policy]
    assert METRIC_KEYS <= set(m) and m["policy"] == policy and m["n_robots"] == 2
    assert {"solves", "p50_ms", "p99_ms", "fallbacks", "slack_ticks"} <= set(m["qp"])
    assert m["safety_ok"] and m["qp"]["fallbacks"] == 0
    w0 = m["windows"][0]
    assert {"index", "start", "end", "t_max_trigger", "satisfied", "edges"} <= set(w0)
    assert EDGE_KEYS <= set(w0["edges"][0])
    e = w0["edges"][0]
    if policy in ("mccst", "nominal"):
        assert e["triggered_at"] is None and w0["satisfied"] is False
    else:
        assert 0 < e["triggered_at"] < w0["t_max_trigger"]


@pytest.mark.slow
def test_reconnect2_reports_the_half_second_ptcbf_honestly(reconnect2_runs):
    e = reconnect2_runs["ptcbf:0.5"]["windows"][0]["edges"][0]
    assert e["tp"] == 0.5 and e["slack_used"] and e["within_tp"] is False
    adaptive = reconnect2_runs["adaptive_ptcbf"]["windows"][0]["edges"][0]
    assert adaptive["within_tp"] is True and not adaptive["slack_used"]
    assert adaptive["connected_at"] < reconnect2_runs["ptcbf:15"]["windows"][0]["edges"][0]["connected_at"]


@pytest.mark.slow
def test_patrol5_adaptive_satisfies_both_windows_safely(tmp_path):
    m, stdout = run("patrol5.toml", tmp_path / "p5")
    assert len(m["windows"]) == 2
    assert all(w["satisfied"] is True for w in m["windows"])
    assert m["joint_connectivity_ok"] is True and m["safety_ok"] is True
    assert m["min_pair_distance"] >= m["safety_radius"]
    for w in m["windows"]:
        for e in w["edges"]:
            assert e["connected_at"] is not None and w["start"] <= e["connected_at"] <= w["deadline"]
    assert "window 1" in stdout and "safety" in stdout


@pytest.mark.slow
def test_same_seed_same_trace(tmp_path):
    traces = []
    for k in range(2):
        run("patrol5.toml", tmp_path / f"run{k}", "--duration", "10")
        records = list(raw_records(tmp_path / f"run{k}" / "trace.mcap"))
        assert records[0][0] == "meta"
        traces.append([canonical(topic, payload) for topic, payload in records[1:]])
    assert len(traces[0]) > 100 and traces[0] == traces[1]


def canonical(topic, payload):
    """A record without what is measured rather than computed: wall-clock times."""
    msg = json.loads(payload)
    if "qp" in msg:
        msg["qp"] = {k: v for k, v in msg["qp"].items() if not k.endswith("_ms")}
    return topic, msg


def test_run_reads_back_from_memory_what_its_trace_file_holds(tmp_path):
    """`run` computes its metrics from the records it kept in memory; read from the file they
    are the same records, and the same metrics."""
    from distrecon.analysis.metrics import compute_metrics
    from distrecon.launch.run import run_trace
    from distrecon.protocol.trace import open_trace
    from distrecon.world.load import load_world

    world = load_world(WORLDS / "patrol5.toml", overrides={"engine": "kinematic", "duration": 3.0})
    metrics, trace = run_trace(world, tmp_path, world_text=(WORLDS / "patrol5.toml").read_text())
    assert trace.memory is not None and len(trace.memory) > 100
    from_file = open_trace(tmp_path)
    assert list(trace.records()) == list(from_file.records())
    assert compute_metrics(from_file) == metrics


@pytest.mark.slow
def test_an_automatic_union_graph_runs_and_its_trace_rebuilds_it(tmp_path):
    """union_graph = "auto" is chosen at load; the trace (world text + overrides) must give the
    reader the same graph, or the metrics would judge other edges than the run scheduled."""
    from distrecon.protocol.trace import open_trace

    m, stdout = run("patrol5.toml", tmp_path / "auto", "--engine", "kinematic", "--duration", "30",
                    "--set", "reconnection.union_graph=auto")
    assert m["windows"][0]["satisfied"] is True and m["safety_ok"]
    edges = [tuple(e["edge"]) for e in m["windows"][0]["edges"]]
    assert edges == [("r1", "r2"), ("r1", "r3"), ("r2", "r4"), ("r3", "r5")]
    rebuilt = open_trace(tmp_path / "auto").world.reconnection
    assert rebuilt.union_auto and rebuilt.union_graph == tuple(edges)


LOST_R2 = """description = "r2 is cut from the base and the team from 25 s on, across window 1's start"

[[channel.partitions]]
robots = ["r2"]
start = 25.0
end = 1000.0
"""


@pytest.mark.slow
@pytest.mark.parametrize("replan", ["none", "window"])
def test_a_window_replanned_around_a_lost_robot_keeps_the_rest_connected(tmp_path, replan):
    """r2 (between r1 and r4 in patrol5's automatic tree) is lost before window 1 opens: with the
    fixed tree r4 is cut off and the window is missed; re-planned, window 1 requires the live
    robots' tree (r1-r4 instead of r1-r2 and r2-r4), realises it and names r2 as left out."""
    faults = tmp_path / "lost_r2.toml"
    faults.write_text(LOST_R2)
    m, stdout = run("patrol5.toml", tmp_path / replan, "--engine", "kinematic", "--faults", str(faults),
                    "--set", "reconnection.union_graph=auto", "--set", f"reconnection.replan={replan}")
    assert m["safety_ok"] and m["windows"][0]["satisfied"] is True
    window = m["windows"][1]
    edges = {tuple(e["edge"]) for e in window["edges"]}
    if replan == "none":
        assert window["satisfied"] is False and ("r2", "r4") in edges and "left_out" not in window
    else:
        assert window["satisfied"] is True and window["left_out"] == ["r2"]
        assert all("r2" not in e for e in edges) and len(edges) == 3
        assert "left r2 out" in stdout


@pytest.mark.realtime
def test_a_window_replanned_in_real_time_leaves_out_the_lost_robot_only(tmp_path):
    """Real time (processes over Zenoh, the kinematic world): r2 is cut off from 25 s; window 1,
    opening at 30 s, leaves r2 out and requires the live robots' tree; window 0 (everyone live,
    states late only by the loop's jitter) left nobody out."""
    from runtime_helpers import UpRun

    faults = tmp_path / "lost_r2.toml"
    faults.write_text(LOST_R2)
    with UpRun("patrol5.toml", tmp_path / "up", "--clock", "realtime", "--engine", "kinematic", "--duration", "36",
               "--no-report", "--faults", str(faults), "--set", "reconnection.union_graph=auto",
               "--set", "reconnection.replan=window") as up:
        code, _, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "up" / "metrics.json").read_text())
    assert code == expected_code(m), stderr
    w0, w1 = m["windows"][:2]
    assert w0["left_out"] == [] and w0["satisfied"] is True and m["safety_ok"]
    assert w1["left_out"] == ["r2"] and all("r2" not in e["edge"] for e in w1["edges"]) and len(w1["edges"]) == 3
