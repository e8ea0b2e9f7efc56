"""Scale: 100 robots through `up` in realtime, 500 robots in one process; the benchmark
commands still run (their numbers are read by people, not asserted here)."""

import json
import subprocess
import sys
import tomllib

import pytest
from runtime_helpers import UpRun

from distrecon.launch.run import run
from distrecon.world.generate import patrol_world, to_toml
from distrecon.world.load import parse_world

pytestmark = pytest.mark.slow


def test_scale100_runs_in_realtime(tmp_path):
    with UpRun("scale100.toml", tmp_path, "--clock", "realtime", "--duration", "10", "--snapshots", "0") as up:
        code, _, stderr = up.wait(timeout=600)
    assert code == 0, stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    ticks = m["nodes"]["world"]["states_published"] / 100
    # deadline misses are a speed, for the benchmarks (docs/performance.md: 0 of 601 on an idle
    # machine); printed, not asserted: a loaded CI machine may miss some, and must still be safe
    print(json.dumps({"ticks": ticks, "deadline_misses": m["nodes"]["world"].get("deadline_misses", 0),
                      "coordinator_ticks": m["nodes"]["coordinator"]["ticks"]}))
    assert m["safety_ok"] and m["qp"]["fallbacks"] == 0
    assert m["nodes"]["coordinator"]["ticks"] >= 0.5 * ticks  # it commands the team, not now and then


def test_500_robots_in_one_process(tmp_path):
    d = patrol_world(500, seed=1, spacing=3.0)
    d.update(engine="kinematic", duration=1.0)
    d["data"] = {"enabled": False}
    text = to_toml(d)
    m = run(parse_world(tomllib.loads(text)), tmp_path, world_text=text)
    assert m["n_robots"] == 500 and m["qp"]["solves"] == 20 and m["qp"]["fallbacks"] == 0 and m["safety_ok"]


def test_the_qp_benchmark_prints_json():
    out = subprocess.run([sys.executable, "-m", "distrecon", "bench", "qp", "--sizes", "5"], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    row = result["sizes"]["N=5"]
    assert {"coordinator_tick", "assembly", "piqp_sparse", "piqp_dense", "osqp", "cvxopt_certificate"} <= set(row)
