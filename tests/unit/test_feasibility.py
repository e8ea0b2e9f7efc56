"""`distrecon validate`: derived quantities and the feasibility check."""

import pytest
from helpers import two_robot_dict, world_from

from distrecon.cli import main
from distrecon.control.feasibility import analyse, check_edge
from distrecon.control.laws import adaptive_tp


def test_tp_max_and_t_max_trigger():
    """Two robots holding still 5 m apart (R_s = 0.3 m): no trigger farther than 5 + 2 R_s."""
    world = world_from(two_robot_dict(mode="periodic", length=30.0, t_max_trigger=None))
    f = analyse(world)
    D = world.arena.diagonal
    assert f.reach_from_task and f.edges[0].reach == pytest.approx(5.6)
    assert f.tp_max == pytest.approx(adaptive_tp(5.6**2 - 2.5**2, 0.5, 0.9, 3.0))
    assert f.tp_max_arena == pytest.approx(adaptive_tp(D**2 - 2.5**2, 0.5, 0.9, 3.0))
    assert f.tp_max_arena > f.tp_max
    assert f.t_max_offset == pytest.approx(30.0 - f.tp_max)
    assert [w[2] for w in f.windows] == pytest.approx([30.0 - f.tp_max])
    arena = analyse(world_from(two_robot_dict(mode="periodic", length=30.0, t_max_trigger=None),
                               reconnection__reach="arena"))
    assert not arena.reach_from_task and arena.tp_max == pytest.approx(f.tp_max_arena)


def test_infeasible_speed_limit_is_found_and_largest_c_is_the_boundary():
    slow = world_from(two_robot_dict(speed=0.5, arena=8.0))
    f = analyse(slow)
    assert not f.ok and any("speed" in p for p in f.problems)
    # at the largest c the worst ratio is 1: demand scales with c along normalised time
    at_boundary = world_from(two_robot_dict(speed=0.5, arena=8.0, c=f.largest_c))
    assert check_edge(at_boundary, 0, 1).worst_ratio == pytest.approx(1.0, rel=1e-6)


def test_demand_peaks_at_the_trigger_for_the_shipped_parameters():
    world = world_from(two_robot_dict(speed=3.0, arena=8.0, alpha=3.0))
    assert check_edge(world, 0, 1).worst_fraction == 0.0


def test_validate_exit_codes(tmp_path, capsys):
    import tomllib
    from pathlib import Path
    text = (Path(__file__).resolve().parents[2] / "worlds" / "reconnect2.toml").read_text()
    late = tmp_path / "late.toml"
    late.write_text(text.replace("length = 13.0", "length = 9.0"))
    assert main(["validate", str(late)]) == 1
    assert "exceeds the window length" in capsys.readouterr().out
    # accept_infeasible excuses a row the robots are too slow for, never a window too short
    short = tmp_path / "short.toml"
    short.write_text(text.replace("length = 13.0", "length = 9.0").replace(
        'union_graph = [["r1", "r2"]]', 'union_graph = [["r1", "r2"]]\naccept_infeasible = true'))
    tomllib.loads(short.read_text())
    assert main(["validate", str(short)]) == 1
    assert "too short for the deadline: not accepted" in capsys.readouterr().out
    accepted = tmp_path / "accepted.toml"
    accepted.write_text(text.replace('union_graph = [["r1", "r2"]]', 'union_graph = [["r1", "r2"]]\naccept_infeasible = true'))
    assert main(["validate", str(accepted), "--policy", "ptcbf:0.5"]) == 0
    out = capsys.readouterr().out
    assert "row needs" in out and "accepted by the world" in out


def test_baselines_are_checked_against_their_own_laws(capsys):
    from pathlib import Path
    world = str(Path(__file__).resolve().parents[2] / "worlds" / "reconnect2.toml")
    assert main(["validate", world, "--policy", "ptcbf:0.5"]) == 1
    assert "ptcbf:0.5 row needs" in capsys.readouterr().out
    assert main(["validate", world, "--policy", "ftcbf"]) == 1
    assert "ftcbf deadline" in capsys.readouterr().out
    assert main(["validate", world, "--policy", "nominal"]) == 0
    assert "not applicable" in capsys.readouterr().out
