"""World files: every shipped world loads; bad files give one clear message and exit code 2."""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from distrecon.cli import main
from distrecon.control.checks import check_world
from distrecon.world.load import load_world, parse_world
from distrecon.world.reader import WorldError

WORLDS = sorted((Path(__file__).resolve().parents[2] / "worlds").glob("*.toml"))
PATROL5 = Path(__file__).resolve().parents[2] / "worlds" / "patrol5.toml"
RECONNECT2 = PATROL5.with_name("reconnect2.toml")


@pytest.mark.parametrize("path", WORLDS, ids=lambda p: p.stem)
def test_every_shipped_world_loads_and_validates(path, capsys):
    world = load_world(path)
    assert world.n >= 1 and world.union_edges
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    assert not world.reconnection.accept_infeasible  # none needs it since Tp_max comes from the tasks
    assert "prescribed-time guarantee: holds" in out and "from the tasks" in out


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


# --- worlds in code, worlds with nothing to reconnect, the nominal controller's key -------------

def test_a_world_with_nothing_to_reconnect_needs_no_reconnection_tables(tmp_path, capsys):
    """No [reconnection] table: policy nominal, no union graph, one window spanning the run;
    and a [reconnection] with a policy but no union graph, or a union graph under nominal,
    needs neither c, rho, alpha nor a [reconnection.window]."""
    from distrecon.world import from_dict
    from distrecon.world.model import DEFAULT_ALPHA, DEFAULT_C, DEFAULT_RHO

    bare = patched(reconnection=None, engine="kinematic")
    world = check_world(from_dict(bare, source="bare.toml"))
    r = world.reconnection
    assert str(r.policy) == "nominal" and world.union_edges == ()
    assert (r.c, r.rho, r.alpha, r.m) == (DEFAULT_C, DEFAULT_RHO, DEFAULT_ALPHA, 2)
    assert (r.window.mode, r.window.length, r.window.start) == ("periodic", world.duration, 0.0)
    for table in ({"policy": "adaptive_ptcbf"}, {"policy": "nominal", "union_graph": [["r1", "r2"]]},
                  {"policy": "mccst", "union_graph": [["r1", "r2"]]}):
        assert check_world(from_dict({**bare, "reconnection": table}, source="t.toml")).reconnection.c == DEFAULT_C
    import tomli_w
    path = tmp_path / "bare.toml"
    path.write_text(tomli_w.dumps(bare))
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    assert "union graph: none (nothing to reconnect)" in out and "guarantee: not applicable" in out


@pytest.mark.parametrize("removed,key", [("reconnection.c", "reconnection.c"), ("reconnection.rho", "reconnection.rho"),
                                         ("reconnection.alpha", "reconnection.alpha"),
                                         ("reconnection.window", "reconnection.window")])
def test_a_world_that_reconnects_needs_its_parameters(removed, key):
    with pytest.raises(WorldError) as info:
        parse_world(patched(**{removed: None}), source="bad.toml", check_assets=False)
    assert str(info.value).startswith(f"bad.toml: {key}: expected this key (policy adaptive_ptcbf reconnects")


def test_an_override_that_asks_for_a_reconnection_names_the_missing_key(tmp_path):
    import tomli_w
    data = patched(**{"reconnection.c": None, "reconnection.window": None, "reconnection.policy": "nominal",
                      "engine": "kinematic"})
    path = tmp_path / "w.toml"
    path.write_text(tomli_w.dumps(data))
    assert str(load_world(path).reconnection.policy) == "nominal"
    with pytest.raises(WorldError) as info:
        load_world(path, overrides={"reconnection.policy": "ftcbf"})
    assert ": reconnection.c: expected this key (policy ftcbf reconnects the union graph)" in str(info.value)


@pytest.mark.parametrize("path", WORLDS, ids=lambda p: p.stem)
def test_to_dict_and_from_dict_round_trip_every_shipped_world(path):
    from distrecon.world import from_dict, to_dict
    world = load_world(path)
    assert from_dict(to_dict(world), source=world.source) == world
    auto = load_world(path, overrides={"reconnection.union_graph": "auto", "reconnection.reach_margin": 0.7})
    assert to_dict(auto)["reconnection"]["union_graph"] == "auto"  # as the file said it, chosen again at load
    assert from_dict(to_dict(auto), source=world.source) == auto


def test_from_dict_takes_dataclasses_and_numpy_values():
    import numpy as np

    from distrecon.world import Arena, Obstacle, Robot, Safety, from_dict
    robots = [Robot("a", (-1.0, 0.0, 0.0), "single_integrator", 1.0, 0.5, ((1.0, 0.0),)),
              {"id": "b", "start": np.array([1.0, 0.0, np.pi]), "dynamics": "single_integrator",
               "speed_limit": np.float64(1.0), "waypoints": np.array([[-1.0, 0.0]])}]
    world = check_world(from_dict({"duration": 5, "arena": Arena((-2.0, 2.0), (-2.0, 2.0), (Obstacle((0.0, 1.5), 0.2),)),
                                   "communication": {"range": 2.5}, "safety": Safety(0.4, 2.0),
                                   "control": {"rate": np.int64(20)}, "robots": robots}))
    assert world.ids == ("a", "b") and world.robots[1].start[2] == pytest.approx(np.pi)
    assert world.arena.obstacles[0].radius == 0.2 and world.control.rate == 20.0
    with pytest.raises(WorldError, match=r"<dict>: robots\[1\].speed_limit"):
        from_dict({"duration": 5, "arena": {"x": [-2, 2], "y": [-2, 2]}, "communication": {"range": 2.5},
                   "safety": {"radius": 0.4, "gamma": 2.0}, "control": {"rate": 20.0},
                   "robots": [robots[0], {**robots[1], "speed_limit": -1.0}]})


@pytest.mark.parametrize("nominal,key,expected", [
    ({"controller": "not a path"}, "nominal.controller", "import path"),
    ({"controller": "distrecon_no_such_module:make"}, "nominal.controller", "importable module"),
    ({"controller": "math:no_such_factory"}, "nominal.controller", "it has no 'no_such_factory'"),
    ({"controller": "math:pi"}, "nominal.controller", "a callable"),
    ({"controller": "patrol", "params": {"speed": 1.0}}, "nominal.params", "no params for the built-in patrol"),
    ({"controller": "math:hypot", "params": "fast"}, "nominal.params", "keyword arguments"),
    ({"contoller": "math:hypot"}, "nominal.contoller", "no such key"),
])
def test_the_nominal_controller_key_is_checked_at_load(nominal, key, expected):
    with pytest.raises(WorldError) as info:
        parse_world({**patched(engine="kinematic"), "nominal": nominal}, source="bad.toml")
    msg = str(info.value)
    assert msg.startswith(f"bad.toml: {key}: ") and expected in msg and "\n" not in msg, msg


def test_a_trace_elsewhere_does_not_import_the_nominal_controller():
    """check_assets=False (a trace read on another machine) checks the path's form only."""
    world = parse_world({**patched(), "nominal": {"controller": "distrecon_no_such_module:make"}},
                        source="w.toml", check_assets=False)
    assert world.nominal.controller == "distrecon_no_such_module:make"


@pytest.mark.parametrize("argv, message", [
    (["validate", "patrol5", "--set", "duration=1e308"], "duration: expected a number in (0, 1e+06]"),
    (["validate", "patrol5", "--set", "control.polygon_sides=200000000"], "control.polygon_sides: expected an integer"),
    (["validate", "patrol5", "--set", "channel.outages=3"], "channel.outages: expected an array"),
    (["validate", "patrol5", "--set", "channel.partitions=1"], "channel.partitions: expected an array"),
    (["validate", "patrol5", "--set", "seed=-1"], "seed: expected an integer in [0,"),
    (["run", "reconnect2", "--duration", "0.01"], "duration: expected at least one control tick (0.02 s"),
    (["sweep", "patrol5", "--robots", "100000", "--out", "never-made"], "--robots must be in [2, 1000]"),
    (["sweep", "patrol5", "--windows", "1e308", "--out", "never-made"], "--windows in (0, 500000] s"),
    (["validate", "patrol5", "--set", "control.rate=0.001", "--set", "local.enabled=true"],
     "control.rate: expected at least 1/60 Hz with [local] enabled"),
])
def test_extreme_values_in_files_and_flags_are_one_line_and_exit_2(argv, message, capsys):
    """Values that once gave a traceback, a hang or a 763 MiB allocation (issue 13)."""
    from distrecon.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and "Traceback" not in err, err


def test_an_out_that_names_a_file_is_one_line(tmp_path, capsys):
    from distrecon.cli import main

    (tmp_path / "afile").write_text("")
    assert main(["run", "reconnect2", "--out", str(tmp_path / "afile")]) == 2
    assert "a file, not a directory" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["run", "reconnect2"], ["up", "reconnect2"], ["compare", "reconnect2", "--policies", "adaptive_ptcbf"],
    ["sweep", "patrol5", "--robots", "3", "--windows", "20", "--configs", "1"], ["tune", "patrol5", "--simulate", "0"],
    ["recorder", "reconnect2"],
], ids=lambda argv: argv[0])
def test_an_out_that_cannot_be_made_is_one_line_and_exit_2(argv, tmp_path, capsys):
    """A parent that is a file (or no permission, a read-only disk): refused before anything
    runs, as a usage error (it once ended in NotADirectoryError from mkdir)."""
    from distrecon.cli import main

    (tmp_path / "afile").write_text("")
    assert main([*argv, "--out", str(tmp_path / "afile" / "sub")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot make the directory (" in err and "is a file)" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing made


def test_paths_written_after_the_work_are_refused_before_it(tmp_path, capsys):
    """tune --write, bench qp --plot and animate --out are written after the work: checked
    first; and a study refused after the path was checked leaves no directory behind (it is
    made by what writes it)."""
    from distrecon.cli import main
    from distrecon.launch.run import run

    world = load_world(RECONNECT2, overrides={"duration": 1.0})
    run(world, tmp_path / "r", world_text=RECONNECT2.read_text(), overrides={"duration": 1.0})
    (tmp_path / "afile").write_text("")
    for argv in (["tune", "patrol5", "--simulate", "0", "--out", str(tmp_path / "t"), "--write",
                  str(tmp_path / "afile" / "w.toml")],
                 ["bench", "qp", "--sizes", "5", "--plot", str(tmp_path / "afile" / "qp.png")],
                 ["animate", str(tmp_path / "r"), "--out", str(tmp_path / "afile" / "a.gif")]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "afile: a file, not a directory" in err, (argv, err)
    assert main(["sweep", "patrol5", "--robots", "3", "--windows", "1", "--configs", "1",
                 "--out", str(tmp_path / "s")]) == 2
    assert "expected windows longer than Tp_max" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "r"]


def _numeric_keys(path: Path) -> list[str]:
    """The dotted keys of a world file's numbers (robots' as robots.*.KEY), for --set."""
    out, data = [], tomllib.loads(path.read_text())

    def walk(node, prefix):
        for k, v in node.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                out.append(key)
    walk({k: v for k, v in data.items() if k != "robots"}, "")
    walk({k: v for k, v in data["robots"][0].items()}, "robots.*.")
    return out


_EXTREME_KEYS = [(p, k) for p in (PATROL5, RECONNECT2) for k in _numeric_keys(p)]


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(_EXTREME_KEYS),
       st.one_of(st.sampled_from([0, -1, 1e-308, 1e308, -1e308, 2**63, 10**30, 1e6, 0.5]),
                 st.floats(allow_nan=False, allow_infinity=False), st.integers(-2**70, 2**70)))
def test_any_number_for_any_world_key_is_refused_in_one_line_or_steps(key, value):
    """Every numeric key of patrol5 and reconnect2 set to any number: the world is refused with
    a WorldError (a usage error: one line), or it loads, passes validate's analysis and the
    controller steps it (a sweep once found a projection of 1e-308 dividing by zero in
    validate, and a logistic phi's exp overflowing in the first tick)."""
    import warnings

    import numpy as np

    from distrecon.control.controller import Controller
    from distrecon.control.feasibility import analyse
    from distrecon.errors import UsageError

    path, name = key
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an extreme gain may overflow inside numpy: NaN rows are refused
        try:
            world = load_world(path, overrides={name: value, "engine": "kinematic"})
            analyse(world)
            ctrl = Controller(world, world.reconnection.policy)
        except UsageError:
            return
        poses = np.array([r.start for r in world.robots], float)
        for k in range(2):
            step = ctrl.step(k * world.control.dt, poses, np.zeros((world.n, 2)))
            assert np.all(np.isfinite(step.commands))
