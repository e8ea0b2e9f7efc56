"""Coordinator shards on the command line, refused in one line and exit 2 before any process,
session or file: `up --shards M` (0, more than the robots, M > 1 with the channel process),
`coordinator --shard I/M` (not I/M, an index out of range), `world --shards`, `deploy
--shards`, `bench shards --up`."""

from __future__ import annotations

import pytest

from distrecon.cli import main

DIRECT = ["--set", "runtime.aux=direct"]


def _refused(capsys, argv, says) -> None:
    """argv exits 2 with one line of error (argparse's usage lines before its one `error:` line)
    that says `says`, and no traceback."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse: usage, then one error line
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert says in err[-1] and not any("Traceback" in line for line in err), err
    assert len([line for line in err if not line.startswith(" ") and "usage:" not in line]) == 1, err


@pytest.mark.parametrize("flags,says", [
    (["--shards", "0"], "expected a whole number >= 1, got '0'"),
    (["--shards", "x"], "expected a whole number >= 1, got 'x'"),
    (["--shards", "6", *DIRECT], "a team of 5 robots takes 1 to 5 shards"),
    (["--shards", "2"], "needs runtime.aux = \"direct\""),  # patrol5 ships with the channel process
])
def test_up_refuses_shards_it_cannot_run_before_anything_starts(capsys, tmp_path, flags, says):
    _refused(capsys, ["up", "patrol5", "--out", str(tmp_path / "run"), "-q", *flags], says)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("shard,says", [
    ("3/2", "shard index 3 is out of range for 2 shards (0 to 1)"),
    ("2/2", "shard index 2 is out of range for 2 shards"),
    ("x", "--shard must be I/M"),
    ("1", "--shard must be I/M"),
    ("-1/2", "--shard must be I/M"),
    ("0/6", "a team of 5 robots takes 1 to 5 shards"),
    ("0/0", "a team of 5 robots takes 1 to 5 shards"),
])
def test_coordinator_refuses_a_shard_it_cannot_be(capsys, shard, says):
    # no session is opened: the connect endpoint is never tried
    _refused(capsys, ["coordinator", "patrol5", f"--shard={shard}", *DIRECT, "--connect", "tcp/127.0.0.1:9"], says)


def test_coordinator_shards_need_the_direct_link(capsys):
    _refused(capsys, ["coordinator", "patrol5", "--shard", "0/2", "--connect", "tcp/127.0.0.1:9"],
             "needs runtime.aux = \"direct\"")


def test_world_refuses_more_shards_than_robots(capsys):
    _refused(capsys, ["world", "patrol5", "--shards", "6", *DIRECT, "--connect", "tcp/127.0.0.1:9"],
             "a team of 5 robots takes 1 to 5 shards")


@pytest.mark.parametrize("world,shards,says", [("lab3", "4", "a team of 3 robots takes 1 to 3 shards"),
                                               ("patrol5", "2", "needs runtime.aux = \"direct\"")])
def test_deploy_refuses_shards_it_cannot_run(capsys, tmp_path, world, shards, says):
    _refused(capsys, ["deploy", world, "--out", str(tmp_path / "d"), "--router", "tcp/127.0.0.1:7447", "--insecure",
                      "--shards", shards], says)
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("up,says", [("x", "--up must be WORLD:M"), ("scale100:", "--up must be WORLD:M"),
                                     ("scale100:2,y", "--up must be WORLD:M"),
                                     ("scale100:200", "a team of 100 robots takes 1 to 100 shards"),
                                     ("patrol5:2", "needs runtime.aux = \"direct\""),
                                     ("nowhere:2", "the name of a shipped one")])
def test_bench_shards_refuses_an_end_to_end_cell_it_cannot_run(capsys, up, says):
    _refused(capsys, ["bench", "shards", "--up", up], says)


def test_bench_shards_refuses_seconds_it_cannot_simulate(capsys):
    _refused(capsys, ["bench", "shards", "--up", "scale100:2", "--seconds", "0"], "--seconds")
