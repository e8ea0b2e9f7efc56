"""compare, sweep and report: every figure and table, re-drawn from traces; the claims are
computed, and fail when their facts are false; traces are MCAP that standard readers open."""

import json
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest

from distrecon.analysis.claims import check_claims
from distrecon.analysis.metrics import compute_metrics
from distrecon.studies.sweep import _sweep_one as _real_sweep_one
from distrecon.protocol.trace import open_trace

WORLDS = Path(__file__).resolve().parents[2] / "worlds"
CASE1 = ["edge_weight.png", "h_c.png", "distance.png", "mean_speed.png"]
CASE2 = ["trajectories.png", "distance_to_target.png", "control_deviation.png", "edge_progress.png"]


def cli(*args, timeout=600):
    proc = subprocess.run([sys.executable, "-m", "distrecon", *args], capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.slow
def test_compare_draws_every_figure_and_table_and_report_redraws_them(tmp_path):
    out = tmp_path / "cmp"
    stdout = cli("compare", str(WORLDS / "reconnect2.toml"), "--policies", "adaptive_ptcbf,ptcbf:0.5,ptcbf:15,ftcbf",
                 "--out", str(out), "--duration", "10", "-q")
    for name in CASE1 + CASE2:
        assert (out / "figures" / name).stat().st_size > 10_000, name
    report = (out / "report.md").read_text()
    assert "| policy | windows satisfied | reconnection time" in report and "ptcbf:0.5" in report
    assert "The paper's claims" in report and "claims held" in stdout
    for policy in ("adaptive_ptcbf", "ptcbf_0.5", "ptcbf_15", "ftcbf"):
        assert (out / policy / "trace.mcap").exists() and len(list((out / policy / "figures").glob("snapshot_*.png"))) == 3
    claims = {c["id"]: c for c in json.loads((out / "claims.json").read_text())}
    assert claims["C1-short"]["held"] is True
    assert claims["C1-trigger"]["held"] is True and len(claims["C1-trigger"]["measured"]["laws"]) == 4
    for f in (out / "figures").glob("*.png"):
        f.unlink()
    cli("report", str(out))
    assert all((out / "figures" / name).exists() for name in CASE1 + CASE2)


@pytest.mark.slow
def test_sweep_over_size_window_and_a_world_key_draws_every_plot(tmp_path):
    out = tmp_path / "sweep"
    stdout = cli("sweep", str(WORLDS / "patrol5.toml"), "--robots", "3,4", "--windows", "10", "--configs", "1",
                 "--vary", "reconnection.c=1,1.2", "--out", str(out), "-q", "--json")  # c >= 1: Tp_max < T = 10 s
    result = json.loads(stdout)
    assert result["rows"]  # --json: JSON alone on stdout
    # two team sizes, one config each: Spearman per slice (Page needs 3 values); one window: S2 unmeasurable
    s1, s2 = result["trends"]
    assert s1["id"] == "S1-size" and all(sl["test"] == "kendall" for sl in s1["measured"]["slices"])
    assert s2["held"] is None and "two or more values" in s2["why"]
    rows = json.loads((out / "sweep.json").read_text())
    assert {(r["n_robots"], r["window"], r["vary"]["reconnection.c"]) for r in rows} == {
        (3, 10.0, 1.0), (3, 10.0, 1.2), (4, 10.0, 1.0), (4, 10.0, 1.2)}
    assert all(r["mean_control_deviation"] is not None for r in rows)
    worlds = {r["vary"]["reconnection.c"]: (out / r["run"] / "world.toml").read_text() for r in rows if r["n_robots"] == 3}
    assert "c = 1.0" in worlds[1.0] and "c = 1.2" in worlds[1.2]  # the value reached the run's world
    for name in ("deviation_vs_robots.png", "deviation_vs_window.png", "deviation_vs_reconnection_c.png"):
        assert (out / "figures" / name).stat().st_size > 10_000
        (out / "figures" / name).unlink()
    cli("report", str(out))
    assert (out / "figures" / "deviation_vs_reconnection_c.png").exists()
    assert "| robots | window (s) | reconnection.c |" in (out / "report.md").read_text()
    assert "## The paper's sweep trends" in (out / "report.md").read_text()


def test_sweep_refuses_a_varied_key_that_makes_no_world_before_any_run(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "distrecon", "sweep", "patrol5", "--robots", "3", "--windows", "10",
                           "--vary", "reconnection.cc=0.4,0.5", "--out", str(tmp_path / "s")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "reconnection.cc" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "s" / "runs").exists()


@pytest.mark.slow
def test_tune_runs_the_best_candidates_and_writes_the_chosen_world(tmp_path):
    out, tuned = tmp_path / "tune", tmp_path / "tuned.toml"
    result = json.loads(cli("tune", str(WORLDS / "reconnect2.toml"), "--simulate", "1", "--out", str(out),
                            "--write", str(tuned), "-q", "--json"))
    mine, best = result["rows"][0], result["rows"][1]
    assert mine["name"] == "current" and best["tp_max"] < mine["tp_max"]
    for row in (mine, best):  # both were run, in process, and measured
        assert row["measured"]["windows_judged"] >= 1 and (out / "runs" / row["name"] / "trace.mcap").exists()
    # measured (lockstep: reproducible): the candidate keeps both cycles, safely, 1.5x its floor against 9.8x
    assert result["chosen"] == "candidate1" and best["measured"]["safety_ok"]
    assert best["measured"]["over_floor_median"] < mine["measured"]["over_floor_median"]
    assert f"c = {best['c']}" in tuned.read_text()
    validate = subprocess.run([sys.executable, "-m", "distrecon", "validate", str(tuned)], capture_output=True,
                              text=True, timeout=120)
    assert validate.returncode == 0 and "guarantee: holds" in validate.stdout, validate.stdout


def test_sweep_refuses_windows_too_short_for_the_deadline_before_any_run(tmp_path):
    """patrol5's c = 0.5 gives Tp_max ~ 18 s: a 10 s window would force every edge at its start."""
    proc = subprocess.run([sys.executable, "-m", "distrecon", "sweep", "patrol5", "--robots", "3", "--windows", "10,30",
                           "--out", str(tmp_path / "s")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "T = 10 s < Tp_max" in proc.stderr and "T = 30" not in proc.stderr, proc.stderr
    assert not (tmp_path / "s").exists()


def edge(connected, triggered=1.0, tp=5.0, within=True, slack=False):
    return {"edge": ["r1", "r2"], "triggered_at": triggered, "h_at_trigger": -10.0, "weight_at_trigger": 0.2,
            "tp": tp, "connected_at": connected,
            "reconnection_time": None, "within_tp": within, "slack_used": slack, "max_slack": 0.0}


def metrics(edges_per_window, deviation=0.1, target=1.0, initially_connected=True):
    return {"windows": [{"index": k, "start": 30.0 * k, "deadline": 30.0 * (k + 1), "satisfied": all(
        e["connected_at"] is not None for e in es), "edges": es} for k, es in enumerate(edges_per_window)],
        "mean_control_deviation": deviation, "mean_distance_to_target": target,
        "initially_connected": initially_connected}


def claims_of(runs):
    return {c.id: c for c in check_claims(runs)}


def test_claims_hold_when_their_facts_do():
    runs = {"adaptive_ptcbf": metrics([[edge(4.0)], [edge(34.0)]], deviation=0.03, target=0.8),
            "ftcbf": metrics([[edge(None, within=None)]]), "ptcbf:15": metrics([[edge(9.0)]]),
            "ptcbf:0.5": metrics([[edge(3.0, tp=0.5, within=False, slack=True)]]),
            "mccst": metrics([[edge(None, within=None)]], deviation=0.4, target=1.0)}
    c = claims_of(runs)
    assert all(c[k].held for k in ("C1-first", "C1-short", "C2-edges", "C2-deviation", "C2-target"))
    assert c["C2-deviation"].measured["ratio"] == pytest.approx(0.4 / 0.03)
    # the paper's "earlier than the baselines" includes PT-CBF 0.5 s, which got there first here
    assert c["C1-every"].held is False and "ptcbf:0.5 reconnected at 3.00 s, adaptive at 4.00 s" in c["C1-every"].why
    runs["ptcbf:0.5"] = metrics([[edge(5.0, tp=0.5, within=False, slack=True)]])
    assert claims_of(runs)["C1-every"].held is True
    assert c["C1-boundary"].held is None and "ftcbf: no triggered reconnection" in c["C1-boundary"].why
    runs["ftcbf"] = metrics([[dict(edge(8.0), closing_speed_near_boundary=0.4)]])
    runs["adaptive_ptcbf"]["windows"][0]["edges"][0]["closing_speed_near_boundary"] = 1.5
    assert claims_of(runs)["C1-boundary"].held is True
    runs["ftcbf"]["windows"][0]["edges"][0]["closing_speed_near_boundary"] = 2.0
    assert "FT-CBF 2.000 m/s >= adaptive 1.500" in claims_of(runs)["C1-boundary"].why
    assert c["C2-connected"].held is None and "connected_fraction missing" in c["C2-connected"].why
    runs["mccst"]["connected_fraction"], runs["adaptive_ptcbf"]["connected_fraction"] = 1.0, 0.4
    assert claims_of(runs)["C2-connected"].held is True
    assert claims_of(runs)["C2-connected"].measured == {"mccst": 1.0, "adaptive_ptcbf": 0.4}
    runs["mccst"]["connected_fraction"] = 0.97
    assert "connected at 97.0% of the states" in claims_of(runs)["C2-connected"].why
    assert c["C2-stall"].held is None and "stood_still_s missing" in c["C2-stall"].why
    for p, still in (("mccst", 40.0), ("adaptive_ptcbf", 0.1)):
        runs[p].update(duration_s=60.0, local={"stood_still_s": {"r1": still, "r2": still}})
    assert claims_of(runs)["C2-stall"].held is True
    assert claims_of(runs)["C2-stall"].measured["mccst_still_fraction"] == pytest.approx(40 / 60)
    runs["mccst"]["local"]["stood_still_s"] = {"r1": 0.0, "r2": 0.0}
    assert "MCCST 0.0% <= adaptive" in claims_of(runs)["C2-stall"].why
    assert c["C1-trigger"].held is True and c["C1-trigger"].measured["spread_t_s"] == 0.0
    runs["ftcbf"]["windows"][0]["edges"][0]["weight_at_trigger"] = None  # +inf on the wire: not comparable
    assert claims_of(runs)["C1-trigger"].held is None and "ftcbf weight_at_trigger" in claims_of(runs)["C1-trigger"].why
    runs["ftcbf"]["windows"][0]["edges"][0]["weight_at_trigger"] = 0.2
    runs["ptcbf:15"]["windows"][0]["edges"][0]["triggered_at"] = 1.05  # one tick later: another start
    assert claims_of(runs)["C1-trigger"].held is False and "t_s 0.05" in claims_of(runs)["C1-trigger"].why


def test_claims_fail_when_their_facts_are_false():
    runs = {"adaptive_ptcbf": metrics([[edge(10.0)], [edge(None, within=None)]], deviation=0.5, target=1.2),
            "ftcbf": metrics([[edge(6.0)]]), "ptcbf:15": metrics([[edge(9.0)]]),
            "ptcbf:0.5": metrics([[edge(1.2, tp=0.5, within=True, slack=False)]]),
            "mccst": metrics([[edge(None)]], deviation=0.4, target=1.0)}
    c = claims_of(runs)
    assert [c[k].held for k in ("C1-first", "C1-short", "C2-edges", "C2-deviation", "C2-target")] == [False] * 5
    assert "ftcbf reconnected at 6.00" in c["C1-first"].why and "r1-r2 in window 1" in c["C2-edges"].why


def test_claims_on_runs_cut_short_are_not_judged():
    """An interrupted run would make a law that had no time look merely slow."""
    runs = {"adaptive_ptcbf": metrics([[edge(4.0)], [edge(34.0)]], deviation=0.03, target=0.8),
            "ftcbf": {**metrics([[edge(None, within=None)]]), "run_complete": False, "duration_s": 8.0},
            "ptcbf:15": metrics([[edge(9.0)]])}
    c = claims_of(runs)
    assert c["C1-first"].held is None and "ftcbf ended at 8.00 s" in c["C1-first"].why
    assert c["C2-edges"].held is True
    runs["adaptive_ptcbf"] = {**runs["adaptive_ptcbf"], "run_complete": False, "duration_s": 31.0}
    assert claims_of(runs)["C2-edges"].held is None


def test_claims_outside_their_premise_are_not_judged():
    runs = {"adaptive_ptcbf": metrics([[edge(4.0)]]), "mccst": metrics([[edge(None)]], initially_connected=False)}
    c = claims_of(runs)
    assert c["C2-deviation"].held is None and "disconnected" in c["C2-deviation"].why
    assert c["C1-first"].held is None  # its policies were not run


def test_traces_are_mcap_with_declared_json_schemas(tmp_path):
    import jsonschema
    from mcap.reader import make_reader

    from distrecon.launch.run import run
    from distrecon.world.load import load_world

    world = load_world(WORLDS / "patrol5.toml", overrides={"duration": 3.0, "engine": "kinematic"})
    run(world, tmp_path, world_text=(WORLDS / "patrol5.toml").read_text())
    seen = set()
    with open(tmp_path / "trace.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count > 500
        validators = {}
        scene = set()
        for schema, channel, message in reader.iter_messages():
            if channel.topic.startswith("/foxglove/"):  # the scene channels: the SDK's protobuf schemas
                assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
                scene.add(channel.topic)
                continue
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            v = validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data)))
            v.validate(json.loads(message.data))
            seen.add(schema.name)
        assert "distrecon" in {m.name for m in reader.iter_metadata()}
    assert scene == {"/foxglove/tf", "/foxglove/scene", "/foxglove/log"}
    assert {"distrecon.RobotState/1", "distrecon.Command/1", "distrecon.CoordStatus/1", "distrecon.TraceMeta/1"} <= seen


def test_older_msgpack_traces_are_still_read(tmp_path):
    """A trace of the first format: a msgpack stream of [topic, payload]."""
    from distrecon.launch.run import run
    from distrecon.protocol.trace import raw_records
    from distrecon.world.load import load_world

    world = load_world(WORLDS / "reconnect2.toml", overrides={"duration": 2.0})
    run(world, tmp_path / "new", world_text=(WORLDS / "reconnect2.toml").read_text())
    packer = msgpack.Packer(use_bin_type=True)
    with open(tmp_path / "trace.msgpack", "wb") as f:
        for topic, data in raw_records(tmp_path / "new" / "trace.mcap"):
            f.write(packer.pack([topic, msgpack.packb(json.loads(data), use_bin_type=True)]))
    old, new = compute_metrics(open_trace(tmp_path)), compute_metrics(open_trace(tmp_path / "new"))
    assert old["windows"] == new["windows"] and old["min_pair_distance"] == new["min_pair_distance"]


def test_report_on_a_folder_of_runs_redraws_each_and_keeps_what_up_recorded(tmp_path):
    """`distrecon report runs/`: each run on its own, nothing merged, metrics.json untouched."""
    from distrecon.analysis.pages import _recomputed, report
    from distrecon.launch.run import run
    from distrecon.world.load import load_world

    world = load_world(WORLDS / "reconnect2.toml", overrides={"duration": 1.0})
    for name in ("a", "b"):
        run(world, tmp_path / "runs" / name, world_text=(WORLDS / "reconnect2.toml").read_text(),
            overrides={"duration": 1.0})
    metrics_a = tmp_path / "runs" / "a" / "metrics.json"
    # as up records a run whose agent was killed once and restarted, and whose coordinator died
    up_record = {"wall_s": 1.5, "processes": {"world": "exit code 0", "coordinator": "killed by SIGKILL"},
                 "restarts": {"agents/r1.r2": 1}}
    metrics_a.write_text(json.dumps({**json.loads(metrics_a.read_text()), "run": up_record}))
    before = metrics_a.read_text()
    assert report(tmp_path / "runs") == [tmp_path / "runs" / d / "report.md" for d in ("a", "b")]
    assert metrics_a.read_text() == before
    # the page says how the run went before its numbers: the outcome, what died, what restarted
    page_a = (tmp_path / "runs" / "a" / "report.md").read_text().splitlines()
    assert page_a[2] == "**outcome: complete, safe, every judged window satisfied**"
    assert "Processes that did not exit cleanly: coordinator (killed by SIGKILL)." in page_a
    assert "Restarted: agents/r1.r2 1 time." in page_a
    page_b = (tmp_path / "runs" / "b" / "report.md").read_text()
    assert "outcome: complete" in page_b and "Restarted" not in page_b and "did not exit" not in page_b
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["a", "b"]
    merged = _recomputed(tmp_path / "runs" / "a", {"windows": []})
    assert merged["run"] == up_record and merged["windows"] == []


def test_unusable_results_are_one_line_and_exit_2(tmp_path):
    from distrecon.protocol.trace import TraceWriter, meta_message
    from distrecon.world.load import load_world

    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "sweep.json").write_text("{not json")
    (tmp_path / "cmp").mkdir()
    (tmp_path / "cmp" / "compare.json").write_text('{"x": 1}')  # JSON, but not a compare's
    world = load_world(WORLDS / "reconnect2.toml")
    (tmp_path / "died").mkdir()
    with TraceWriter(tmp_path / "died" / "trace.mcap", world.ids) as tw:  # the meta record, then nothing
        tw.write("meta", meta_message(world, (WORLDS / "reconnect2.toml").read_text()))
    cases = [(["report", str(tmp_path / "sweep")], "sweep.json: unreadable"),
             (["report", str(tmp_path / "cmp")], "compare.json: not a compare's results"),
             (["report", str(tmp_path / "died")], "no robot state recorded"),
             (["report", str(tmp_path / "nowhere")], "not a directory"),
             (["compare", str(WORLDS / "reconnect2.toml"), "--policies", "ptcbf:15,ptcbf:15.0", "--out",
               str(tmp_path / "c")], "given twice"),
             (["sweep", str(WORLDS / "patrol5.toml"), "--jobs", "0", "--out", str(tmp_path / "s")], "expected a whole"),
             (["run", str(WORLDS / "reconnect2.toml"), "--out", str(tmp_path / "sweep" / "sweep.json")], "a file")]
    for args, message in cases:
        proc = subprocess.run([sys.executable, "-m", "distrecon", *args], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, (args, proc.stderr)
        assert message in proc.stderr.strip().splitlines()[-1], (args, proc.stderr)


def _fails_for_four_robots(world_text, out):
    """A sweep run that breaks for the 4-robot world (workers are forked: they see the patch)."""
    if "sweep-n4-" in world_text:
        raise RuntimeError("this run broke")
    return _real_sweep_one(world_text, out)


def test_a_failing_sweep_run_keeps_the_others(tmp_path, monkeypatch):
    from distrecon.errors import RunFailure
    from distrecon.studies import sweep

    monkeypatch.setattr(sweep, "_sweep_one", _fails_for_four_robots)
    with pytest.raises(RunFailure, match="1 of 2 runs failed"):
        sweep.sweep(str(WORLDS / "patrol5.toml"), [3, 4], [10.0], 1, tmp_path / "s", vary={"reconnection.c": [1.0]})
    rows = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert [("error" in r, r["n_robots"]) for r in rows] == [(False, 3), (True, 4)]
    assert "this run broke" in rows[1]["error"] and "failed: RuntimeError" in (tmp_path / "s" / "report.md").read_text()
