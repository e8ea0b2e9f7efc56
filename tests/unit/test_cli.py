"""Command-line conventions: --version on every verb, --json as JSON alone on stdout, shipped
worlds and fault files by name, sweep's --vary parsed and refused like the file."""

import argparse
import json
import math

import pytest

from distrecon.cli import args as a
from distrecon.cli import build_parser, main
from distrecon.protocol import provenance
from distrecon.world import shipped
from distrecon.world.reader import WorldError


def test_every_verb_answers_version(capsys):
    parser = build_parser()
    verbs = next(x for x in parser._actions if isinstance(x, argparse._SubParsersAction)).choices
    assert len(verbs) >= 15
    for verb in [None, *verbs]:
        with pytest.raises(SystemExit) as exit_:
            main(["--version"] if verb is None else [*verb.split(), "--version"])
        assert exit_.value.code == 0
        line = capsys.readouterr().out
        assert line.startswith(f"distrecon {provenance.versions()['distrecon']} (") and "piqp" in line, verb


def test_versions_name_the_libraries_that_shape_the_numbers():
    v = provenance.versions()
    assert {"distrecon", "python", "numpy", "scipy", "piqp", "zenoh", "pybullet", "msgpack", "mcap"} <= set(v)
    assert all(isinstance(x, str) and x for x in v.values())


def test_a_directory_that_is_no_checkout_has_no_git_revision(tmp_path):
    assert provenance.git_revision(tmp_path) is None


def test_validate_json_is_strict_json_alone_on_stdout(capsys):
    assert main(["validate", "patrol5", "--json"]) == 0
    out, err = capsys.readouterr()
    data = json.loads(out)  # nothing else on stdout
    assert data["world"] == "patrol5" and data["ok"] and data["tp_max"] > 0
    assert "Tp_max" in err  # the readable report went to stderr


def test_worlds_lists_every_shipped_world_and_fault_file(capsys):
    assert main(["worlds"]) == 0
    out = capsys.readouterr().out
    for s in shipped.worlds() + shipped.faults():
        assert s.summary, s.name  # each has its one line
        assert any(line.split()[0] == s.name and s.summary in line for line in out.splitlines() if line.strip())


def test_shipped_names_resolve_and_a_path_that_exists_wins(tmp_path, monkeypatch):
    assert shipped.world_path("patrol5") == shipped.WORLDS_DIR / "patrol5.toml"
    assert shipped.world_path("patrol5.toml") == shipped.WORLDS_DIR / "patrol5.toml"
    assert shipped.faults_path("latency200") == shipped.FAULTS_DIR / "latency200.toml"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "patrol5").write_text("mine")
    assert shipped.world_path("patrol5") == tmp_path.joinpath("patrol5").relative_to(tmp_path)
    with pytest.raises(WorldError, match="no such file.*lab3, obstacles, patrol5"):
        shipped.world_path("nowhere/patrol5")
    with pytest.raises(WorldError, match="latency200"):
        shipped.faults_path("latency9000")
    assert a.world_file("nowhere/patrol5") == "nowhere/patrol5"  # load() reports it, in one line


def test_plain_makes_strict_json():
    import numpy as np

    data = {"a": np.float64(1.5), "b": [math.inf, -math.inf, math.nan], "c": (np.int64(3), np.bool_(True)),
            1: shipped.WORLDS_DIR}
    text = json.dumps(a.plain(data), allow_nan=False)
    assert json.loads(text) == {"a": 1.5, "b": [None, None, None], "c": [3, True], "1": str(shipped.WORLDS_DIR)}


@pytest.mark.parametrize("text, expected", [
    ("reconnection.c=0.3,0.5", ("reconnection.c", [0.3, 0.5])),
    ("reconnection.m=2,4", ("reconnection.m", [2, 4])),
    ("robots.*.speed_limit=0.8,1.25", ("robots.*.speed_limit", [0.8, 1.25])),
])
def test_variation_parses_a_key_and_its_numbers(text, expected):
    key, values = a.variation(text)
    assert (key, values) == expected
    assert all(type(v) is type(x) for v, x in zip(values, expected[1]))


@pytest.mark.parametrize("text, message", [
    ("c", "KEY=V1,V2"), ("=1,2", "KEY=V1,V2"), ("a..b=1", "KEY=V1,V2"), ("c=", "finite numbers"),
    ("c=x", "finite numbers"), ("c=inf", "finite numbers"), ("c=nan", "finite numbers"), ("c=1,1", "twice"),
])
def test_variation_refuses_what_is_not_a_key_and_numbers(text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        a.variation(text)


def test_sweep_refuses_a_key_varied_twice(capsys, tmp_path):
    code = main(["sweep", "patrol5", "--vary", "reconnection.c=0.3", "--vary", "reconnection.c=0.4",
                 "--out", str(tmp_path / "s")])
    assert code == 2 and "given twice" in capsys.readouterr().err


@pytest.mark.parametrize("argv,says", [(["--simulate", "-1"], "--simulate -1"),
                                       (["--set", "reconnection.policy=ftcbf"], "adaptive law's parameters"),
                                       (["--margin", "0.5"], "must be >= 1")])
def test_tune_refuses_what_it_cannot_do_in_one_line(argv, says, capsys, tmp_path):
    assert main(["tune", "patrol5", "--out", str(tmp_path / "t"), *argv]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
    assert not (tmp_path / "t").exists()
