"""World files: every shipped world loads; bad files give one clear message and exit code 2."""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from distrecon.cli import main
from distrecon.control.checks import check_world
from distrecon.world.load import load_world, parse_world
from distrecon.world.reader import WorldError

WORLDS = sorted((Path(__file__).resolve().parents[2] / "worlds").glob("*.toml"))
PATROL5 = Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml"


@pytest.mark.parametrize("path", WORLDS, ids=lambda p: p.stem)
def test_every_shipped_world_loads_and_validates(path, capsys):
    world = load_world(path)
    assert world.n >= 1 and world.union_edges
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    if world.reconnection.accept_infeasible:  # a world that says so (scale100: a load test)
        assert "does NOT hold (accepted by the world" in out
    else:
        assert "prescribed-time guarantee: holds" in out


def patched(**changes):
    data = tomllib.loads(PATROL5.read_text())
    for path, value in changes.items():
        node = data
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        if value is None:
            del node[keys[-1]]
        else:
            node[keys[-1]] = value
    return data


@pytest.mark.parametrize("changes,key,expected", [
    ({"reconnection.rho": 1.5}, "reconnection.rho", "in (0, 1)"),
    ({"reconnection.m": 3}, "reconnection.m", "even"),
    ({"reconnection.policy": "ptcbf:-2"}, "reconnection.policy", "Tp > 0"),
    ({"reconnection.union_graph": [["r1", "r9"]]}, "reconnection.union_graph", "robot ids"),
    ({"communication.rnage": 2.5}, "communication.rnage", "no such key"),
    ({"communication.range": "far"}, "communication.range", "a number"),
    ({"safety.radius": 3.0}, "safety.radius", "R_s < R_c"),
    ({"control.rate": None}, "control.rate", "required"),
    ({"robots.1.dynamics": "legs"}, "robots[1].dynamics", "single_integrator"),
    ({"robots.1.id": "r1"}, "robots[1].id", "unique"),
    ({"robots.2.start": [0.1, 0.0, 0.0]}, "robots[2].start", "R_s"),
    ({"robots.0.start": [9.0, 0.0, 0.0]}, "robots[0].start", "inside the arena"),
    ({"reconnection.window.mode": "weekly"}, "reconnection.window.mode", "periodic"),
    ({"safety.gamma": 50.0}, "safety.gamma", "gamma * dt <= 1"),
    ({"safety.class_k": "cubic", "safety.gamma": 1e4}, "safety.gamma", "gamma * h^2 * dt <= 1"),
    ({"control.slack_weight": 0.1}, "control.slack_weight", "[100, "),
    ({"robots.1.waypoints": [[-3.95, 1.9]]}, "robots[1].waypoints[0]", "can reach"),
])
def test_bad_values_name_the_key(changes, key, expected):
    """The file's own checks (world.load) and the physics checks (control.checks) alike."""
    with pytest.raises(WorldError) as info:
        check_world(parse_world(patched(**changes), source="bad.toml", check_assets=False))
    msg = str(info.value)
    assert msg.startswith(f"bad.toml: {key}: ") and expected in msg, msg


def test_cli_bad_world_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(PATROL5.read_text().replace("\nrho = 0.9\n", "\nrho = 0.9\nrhoo = 0.9\n"))
    out = subprocess.run([sys.executable, "-m", "distrecon", "validate", str(bad)], capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "reconnection.rhoo" in out.stderr
    assert "Traceback" not in out.stderr
    missing = subprocess.run([sys.executable, "-m", "distrecon", "run", str(tmp_path / "nope.toml")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "no such file" in missing.stderr
    garbage = tmp_path / "garbage.toml"
    garbage.write_text("this is = = not toml")
    out = subprocess.run([sys.executable, "-m", "distrecon", "validate", str(garbage)], capture_output=True, text=True)
    assert out.returncode == 2 and "valid TOML" in out.stderr


def test_a_default_run_directory_never_overwrites_an_earlier_run(tmp_path, monkeypatch):
    from distrecon.cli.args import default_out as _default_out

    monkeypatch.chdir(tmp_path)
    world = load_world(PATROL5)
    first = _default_out(world, "-lockstep")
    assert first == Path("runs/patrol5-adaptive_ptcbf-lockstep")
    first.mkdir(parents=True)
    assert _default_out(world, "-lockstep") == first  # empty: still free
    (first / "trace.mcap").write_bytes(b"an earlier run")
    second = _default_out(world, "-lockstep")
    assert second == Path("runs/patrol5-adaptive_ptcbf-lockstep-2")
    second.mkdir()
    (second / "metrics.json").write_text("{}")
    assert _default_out(world, "-lockstep") == Path("runs/patrol5-adaptive_ptcbf-lockstep-3")


def test_cli_rejects_a_bad_policy_flag():
    with pytest.raises(SystemExit) as info:
        main(["run", str(PATROL5), "--policy", "ptcbf"])
    assert info.value.code == 2


@pytest.mark.parametrize("path", WORLDS, ids=lambda p: p.stem)
def test_every_shipped_world_steps_headless(path, tmp_path):
    """Menagerie-style: each world runs a second in-process on its own engine, safely."""
    from distrecon.launch.run import run
    world = load_world(path, overrides={"duration": 1.0})
    metrics = run(world, tmp_path, world_text=path.read_text())
    assert metrics["qp"]["solves"] == round(world.control.rate) and metrics["qp"]["fallbacks"] == 0
    assert metrics["safety_ok"]
