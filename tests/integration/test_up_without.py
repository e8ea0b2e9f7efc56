"""`up --without channel`: the channel is someone else's to start (another host, real radios'
emulation). `up` waits for it as for its own processes, and a run whose channel never comes
fails at start, naming it, instead of stalling in the world's first tick."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from tests.runtime_helpers import WORLDS, UpRun

pytestmark = pytest.mark.slow


def test_a_channel_started_elsewhere_joins_the_run(tmp_path):
    run_id = f"without-{os.getpid()}"
    args = ("--without", "channel", "--engine", "kinematic", "--duration", "4", "--run", run_id, "--no-report")
    with UpRun("patrol5.toml", tmp_path / "up", *args) as up:
        manifest = up.manifest()
        argv = [sys.executable, "-m", "distrecon", "channel", str(WORLDS / "patrol5.toml"), "--clock", "lockstep",
                "--run", run_id, "--connect", manifest["hub"], "--set", 'engine="kinematic"', "--set", "duration=4"]
        if manifest.get("batch"):
            argv.append("--batch")
        with open(tmp_path / "channel.log", "w") as log:
            channel = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            code, _, stderr = up.wait(timeout=180)
            assert code == 0, stderr + (tmp_path / "channel.log").read_text()[-2000:]
            assert channel.wait(timeout=30) == 0  # it ends with the run, as up's own channel does
        finally:
            if channel.poll() is None:
                os.killpg(channel.pid, signal.SIGKILL)
                channel.wait(timeout=10)
    assert "waiting for channel, not started here" in stderr
    metrics = json.loads((tmp_path / "up" / "metrics.json").read_text())
    assert metrics["run_complete"] and metrics["safety_ok"] and metrics["nodes"]["channel"]["cpu_s"] > 0


def test_a_channel_that_never_comes_fails_the_start_naming_it(tmp_path, monkeypatch):
    from distrecon.launch import up as up_module
    from distrecon.launch.up import Topology, Up
    from distrecon.world.load import load_world

    monkeypatch.setattr(up_module, "READY_TIMEOUT", 15.0)  # s: long enough for the processes started here
    overrides = {"engine": "kinematic", "duration": 4.0}
    world = load_world(WORLDS / "patrol5.toml", overrides=overrides)
    up = Up(world, str(WORLDS / "patrol5.toml"), tmp_path / "up", "lockstep", overrides, progress=False, report=False,
            topology=Topology(without=frozenset({"channel"})))
    assert up.run() == 1
    assert up.failure.startswith("not ready after 15 s: ")
    assert up.failure.endswith("channel (not started here: --without; start it elsewhere, or run with --aux direct)")
