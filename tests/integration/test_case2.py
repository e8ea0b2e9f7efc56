"""worlds/case2.toml: the paper's case study 2 with the paper's stated numbers.

`distrecon validate case2` prints the paper's Tp_max = 7.36 s and t_max_trigger = 22.63 s and
52.63 s and says the guarantee holds; a lockstep run satisfies both windows, safely, with every
triggered edge inside its deadline (the patrol alone, policy nominal, misses both); and beside
MCCST the paper's case study 2 claims hold.
"""

import subprocess
import sys

import pytest

from distrecon.analysis.claims import check_claims
from distrecon.control.feasibility import analyse
from distrecon.launch.run import run
from distrecon.world.load import load_world
from distrecon.world.shipped import world_path

PAPER_TP_MAX = 7.36  # s, the paper's "maximum expected reconnection time"
PAPER_T_MAX_TRIGGER = (22.63, 52.63)  # s, the paper's trigger deadlines of its two 30 s windows


def test_validate_prints_the_papers_numbers_and_the_guarantee_holds():
    proc = subprocess.run([sys.executable, "-m", "distrecon", "validate", "case2"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert f"Tp_max = {PAPER_TP_MAX:.2f} s from the tasks" in out
    assert "c = 0.5, rho = 0.9, alpha = 3, m = 2" in out and "R_c = 2.5 m" in out
    for k, tm in enumerate(PAPER_T_MAX_TRIGGER):
        assert f"window {k}: [{30.0 * k:.2f}, {30.0 * (k + 1):.2f}) s, t_max_trigger = {tm:.2f} s" in out
    assert "union graph: r1-r2, r1-r3, r1-r4, r1-r5  -> connected" in out
    assert "INFEASIBLE" not in out and "PROBLEM" not in out
    assert out.rstrip().endswith("prescribed-time guarantee: holds")

    f = analyse(load_world(world_path("case2")))
    assert abs(f.tp_max - PAPER_TP_MAX) < 0.005 and f.ok and f.deadline_ok
    assert [round(tm, 2) for _, _, tm, _ in f.windows] == list(PAPER_T_MAX_TRIGGER)
    assert all(tm + f.tp_max <= end for _, _, tm, end in f.windows)  # a trigger at the latest still fits
    assert all(e.worst_ratio >= 1.2 for e in f.edges)  # feasible with a margin, not just at the edge


@pytest.fixture(scope="module")
def case2_runs(tmp_path_factory):
    """Lockstep in-process runs of case2 (60 s, ~2 s each): adaptive PT-CBF, MCCST and the patrol alone."""
    base = tmp_path_factory.mktemp("case2")
    path = world_path("case2")
    runs = {}
    for policy in ("adaptive_ptcbf", "mccst", "nominal"):
        world = load_world(path, overrides={"reconnection.policy": policy})
        runs[policy] = run(world, base / policy, world_text=path.read_text(),
                           overrides={"reconnection.policy": policy})
    return runs


@pytest.mark.slow
def test_a_lockstep_run_satisfies_both_windows_safely(case2_runs):
    m = case2_runs["adaptive_ptcbf"]
    assert m["run_complete"] is not False and m["duration_s"] == pytest.approx(60.0)
    assert m["safety_ok"] is True and m["min_pair_distance"] >= m["safety_radius"]
    assert m["qp"]["fallbacks"] == 0 and m["qp"]["slack_ticks"] == 0
    assert [w["satisfied"] for w in m["windows"]] == [True, True]
    assert [round(w["t_max_trigger"], 2) for w in m["windows"]] == list(PAPER_T_MAX_TRIGGER)
    triggered = 0
    for w in m["windows"]:
        for e in w["edges"]:
            assert e["connected_at"] is not None and w["start"] <= e["connected_at"] < w["deadline"]
            if e["triggered_at"] is not None:
                triggered += 1
                assert e["triggered_at"] < w["t_max_trigger"] and e["tp"] <= PAPER_TP_MAX + 0.005
                assert e["within_tp"] is True and not e["slack_used"]
    assert triggered >= 4  # the reconnection law did the work, not the patrol routes alone:
    assert not any(w["satisfied"] for w in case2_runs["nominal"]["windows"])  # the patrol alone misses both
    assert m["joint_connectivity_ok"] is True


@pytest.mark.slow
def test_the_case_study_2_claims_hold_beside_mccst(case2_runs):
    claims = {c.id: c for c in check_claims({p: case2_runs[p] for p in ("adaptive_ptcbf", "mccst")})}
    for cid in ("C2-edges", "C2-deviation", "C2-target", "C2-connected", "C2-stall"):
        assert claims[cid].held is True, (cid, claims[cid].measured, claims[cid].why)
    assert all(c.held is None for cid, c in claims.items() if cid.startswith("C1-"))  # case study 1's need its laws
