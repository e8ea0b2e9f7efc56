"""Scale: 36 robots through `up` in realtime, 500 robots in one process; the benchmark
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


TEAM = 36  # robots: what a 2-core CI machine keeps in real time (docs/performance.md; scale100 is `bench loop`)


@pytest.mark.realtime
def test_a_team_of_36_runs_in_realtime_through_up(tmp_path):
    """The scale100 layout (a grid of kinematic unicycles 3 m apart, a spanning-tree union
    graph, aux direct, agents sharing processes) at the team size this CI machine keeps in
    real time. 100 robots in real time are a speed, for `distrecon bench loop`: on a 2-core
    machine running Python 3.5x slower than usual they were over budget (docs/performance.md)."""
    d = patrol_world(TEAM, seed=1, spacing=3.0, windows=1)
    d["engine"] = "kinematic"
    d.setdefault("runtime", {}).update({"aux": "direct", "agents_per_process": 12})
    d["data"] = {"enabled": False}
    (tmp_path / "team.toml").write_text(to_toml(d))
    with UpRun(str(tmp_path / "team.toml"), tmp_path / "run", "--clock", "realtime", "--duration", "10",
               "--no-report") as up:
        code, _, stderr = up.wait(timeout=600)
    assert code == 0, stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    ticks = m["nodes"]["world"]["states_published"] / TEAM
    print(json.dumps({"ticks": ticks, "deadline_misses": m["nodes"]["world"].get("deadline_misses", 0),
                      "coordinator_ticks": m["nodes"]["coordinator"]["ticks"]}))
    assert m["safety_ok"] and m["qp"]["fallbacks"] == 0
    assert m["duration_s"] == pytest.approx(10.0, abs=0.2)  # the trace holds the whole run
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
