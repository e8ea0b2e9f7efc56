"""Coordinator shards end to end: `up --shards M` starts M coordinator processes over real Zenoh
sessions; lockstep gives the trace `run --shards M` gives; in real time a shard SIGKILLed is a
lost coordinator for its robots only, restarted, and the run stays safe."""

import json
import os
import signal
import subprocess
import sys

import pytest
from runtime_helpers import (DIRECT, SHORT, WORLDS, UpRun, alive, assert_same_messages, control_messages, run_bus,
                             wait_for_sim_time)

from test_trace_schemas import check_trace

from distrecon.protocol import keys
from distrecon.protocol.trace import open_trace

pytestmark = pytest.mark.slow

def test_up_lockstep_with_two_shards_gives_the_trace_of_run_with_two_shards(tmp_path):
    with UpRun("patrol5.toml", tmp_path / "up", *DIRECT, *SHORT, "--shards", "2", "--no-report") as up:
        code, stdout, stderr = up.wait()
    assert code == 0, stderr
    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(WORLDS / "patrol5.toml"), "--out",
                           str(tmp_path / "run"), "-q", *DIRECT, *SHORT, "--shards", "2"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    a, b = control_messages(tmp_path / "run" / "trace.mcap"), control_messages(tmp_path / "up" / "trace.mcap")
    assert_same_messages(a, b)
    assert {keys.schedule(), keys.shard_status(0), keys.shard_status(1), keys.status()} <= set(a)
    # read by a tool not ours: jsonschema validates every Schedule and shard status on its channel
    seen = check_trace(tmp_path / "up" / "trace.mcap")
    assert seen["Schedule"] == len(a[keys.schedule()]) and seen["CoordStatus"] >= 3 * len(a[keys.schedule()])
    m = json.loads((tmp_path / "up" / "metrics.json").read_text())
    assert m["safety_ok"] and m["run_complete"] and m["windows"][0]["satisfied"]
    assert {"coordinator/0", "coordinator/1"} <= set(m["nodes"])
    # every robot had one shard: each command came from the robot's owner at its tick
    schedules = a[keys.schedule()]
    ids = [f"r{i}" for i in range(1, 6)]
    for topic, msgs in a.items():
        if keys.kind(topic)[0] == "cmd":
            robot = ids.index(keys.kind(topic)[1])
            assert all(msg["shard"] == schedules[msg["tick"]]["owner"][robot] for msg in msgs.values())
    assert all(s["shard"]["missing"] is None if "missing" in s["shard"] else True for s in a[keys.status()].values())


def test_bad_shard_counts_are_one_line_and_exit_2(tmp_path):
    for args, words in ((("--shards", "6"), "takes 1 to 5 shards"),
                        (("--shards", "2"), "needs runtime.aux")):  # patrol5 as shipped has the channel process
        proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(WORLDS / "patrol5.toml"), "--out",
                               str(tmp_path / "bad"), "-q", *args], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and words in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.realtime
def test_a_shard_sigkilled_in_real_time_is_restarted_and_the_team_stays_safe(tmp_path):
    out = tmp_path / "kill"
    with UpRun("patrol5.toml", out, *DIRECT, "--shards", "2", "--clock", "realtime", "--duration", "14",
               "--set", "runtime.restart=on-failure", "--set", "local.enabled=true", "--no-report") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            wait_for_sim_time(bus, 3.0)
            os.kill(manifest["processes"]["coordinator/1"], signal.SIGKILL)
            wait_for_sim_time(bus, 10.0)  # the scheduling shard kept publishing the team's record
        code, stdout, stderr = up.wait(timeout=120)
        assert not any(alive(pid) for pid in up.pids().values())
    m = json.loads((out / "metrics.json").read_text())
    assert m["safety_ok"] and m["run_complete"], stderr
    assert code in (0, 3), stderr  # 3 only if the loop was judged not to keep real time on this host
    restarted = m["run"].get("restarts") or {}
    assert restarted.get("coordinator/1", 0) >= 1 or "coordinator/1" in stderr, (m["run"], stderr)
    counters = m["nodes"]["coordinator/0"]
    assert counters.get("merged_without_shards", 0) >= 1  # the ticks shard 1 missed were merged without it
    logs = (out / "logs" / "coordinator-0.log").read_text()
    assert "shard 1 is gone" in logs
    # a lost coordinator for its robots only: shard 1's robots went local, shard 0's never did
    owner = next(msg for topic, msg in open_trace(out / "trace.mcap").records() if topic == keys.schedule())["owner"]
    local = m["local"]["time_local_s"]
    ids = sorted(local, key=lambda r: int(r[1:]))
    assert all(local[r] > 0 for r, o in zip(ids, owner) if o == 1), (owner, local)
    assert all(local[r] == 0 for r, o in zip(ids, owner) if o == 0), (owner, local)
