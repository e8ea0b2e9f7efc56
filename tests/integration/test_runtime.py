"""The distributed runtime end to end: real processes, real Zenoh sessions, loopback only."""

import collections
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest
from runtime_helpers import WORLDS, UpRun, alive, run_bus, same, wait_for_sim_time

from distrecon.protocol import keys, schemas
from distrecon.protocol.trace import open_trace

pytestmark = pytest.mark.slow


def by_topic(path):
    """{topic: {seq: message}} without wall-clock measurements and per-process bookkeeping."""
    out = collections.defaultdict(dict)
    for topic, msg in open_trace(path).records():
        kind, _ = keys.kind(topic)
        if kind in ("node_status", "end"):
            continue
        msg = dict(msg)
        if "qp" in msg:
            msg["qp"] = {k: v for k, v in msg["qp"].items() if not k.endswith("_ms")}
        out[topic][msg["header"]["seq"]] = msg
    return out


def test_up_lockstep_patrol5_and_parity_with_run(tmp_path):
    # kinematic: parity is a property of the runtime against the in-process runner, which share
    # the engine code (PyBullet lockstep is tested in test_pybullet_world and test_run_end_to_end)
    with UpRun("patrol5.toml", tmp_path / "up", "--engine", "kinematic") as up:
        code, stdout, stderr = up.wait()
    assert code == 0, stderr
    m_up = json.loads((tmp_path / "up" / "metrics.json").read_text())
    assert all(w["satisfied"] for w in m_up["windows"]) and len(m_up["windows"]) == 2
    assert m_up["safety_ok"] and m_up["run_complete"]
    assert {"world.log", "coordinator.log", "recorder.log", "agents-r1.r5.log"} <= {p.name for p in (tmp_path / "up" / "logs").iterdir()}
    assert "window 1" in stdout
    run_dir = tmp_path / "up"
    assert (run_dir / "report.md").exists() and (run_dir / "figures" / "trajectories.png").exists()
    assert len(list((run_dir / "figures").glob("snapshot_*.png"))) == 3

    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(WORLDS / "patrol5.toml"), "--out",
                           str(tmp_path / "run"), "-q", "--engine", "kinematic"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    a, b = by_topic(tmp_path / "run"), by_topic(tmp_path / "up")
    assert sorted(a) == sorted(b)
    for topic in a:
        assert sorted(a[topic]) == sorted(b[topic]), topic
        for seq, msg in a[topic].items():
            other = b[topic][seq]
            assert same(msg, other), (topic, seq, {k: (v, other.get(k)) for k, v in msg.items() if not same(v, other.get(k))})
    m_run = json.loads((tmp_path / "run" / "metrics.json").read_text())
    for key in m_run:
        if key in ("qp", "nodes", "rejected_messages"):
            continue
        assert same(m_run[key], m_up[key]), key
    def counts(qp: dict) -> dict:  # the QP's counts; its times (ms, and the seconds summed) differ run to run
        return {k: v for k, v in qp.items() if not (k.endswith("_ms") or k.endswith("_s"))}

    assert counts(m_run["qp"]) == counts(m_up["qp"])


@pytest.mark.realtime
def test_up_realtime_patrol5(tmp_path):
    with UpRun("patrol5.toml", tmp_path / "rt", "--clock", "realtime", "--duration", "35") as up:
        code, stdout, stderr = up.wait()
    assert code == 0, stderr
    m = json.loads((tmp_path / "rt" / "metrics.json").read_text())
    assert m["windows"][0]["satisfied"] and m["windows_judged"] == 1 and len(m["windows"]) == 2
    assert m["safety_ok"]
    world = m["nodes"]["world"]
    assert world["latency_samples"] > 1000 and world["latency_p50_ms"] > 0
    # without the first second: 20 ticks of 5 robots fewer (a few more if a tick was missed)
    assert 0 < world["latency_samples"] - world["latency_steady_samples"] <= 5 * 30
    assert 0 < world["latency_steady_p50_ms"] <= world["latency_steady_p99_ms"]


@pytest.mark.realtime
@pytest.mark.parametrize("signum, times", [(signal.SIGINT, 1), (signal.SIGHUP, 1), (signal.SIGINT, 50)],
                         ids=["ctrl-c", "terminal-closed", "ctrl-c-held"])
def test_ctrl_c_stops_everything_and_keeps_the_record(tmp_path, signum, times):
    with UpRun("patrol5.toml", tmp_path / "int", "--clock", "realtime") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            wait_for_sim_time(bus, 3.0)
        for _ in range(times):  # a held key repeats: up must not deadlock in its handler
            os.kill(up.proc.pid, signum)
        code, stdout, stderr = up.wait(timeout=60)
        assert code == 130, stderr
        assert not any(alive(pid) for pid in manifest["processes"].values())
    m = json.loads((tmp_path / "int" / "metrics.json").read_text())
    assert 3.0 <= m["duration_s"] < 60.0 and m["run_complete"] is False and m["run"]["stopped_by"] == "interrupt"
    assert m["windows"][0]["satisfied"] is not False  # open, or already satisfied: not judged a failure


@pytest.mark.realtime
def test_sigkilled_process_is_reported_by_name(tmp_path):
    with UpRun("patrol5.toml", tmp_path / "kill", "--clock", "realtime") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            wait_for_sim_time(bus, 2.0)
        os.kill(manifest["processes"]["coordinator"], signal.SIGKILL)
        code, stdout, stderr = up.wait(timeout=60)
        assert code == 1
        assert "coordinator" in stderr and "SIGKILL" in stderr and "coordinator.log" in stderr
        assert not any(alive(pid) for pid in manifest["processes"].values())
    run = json.loads((tmp_path / "kill" / "metrics.json").read_text())["run"]
    assert run["stopped_by"] == "failure" and run["wall_s"] > 1.0  # ready to the failure: known (it was null)


@pytest.mark.realtime
def test_a_sigkilled_up_takes_its_children_with_it(tmp_path):
    """up dies by SIGKILL (no handler runs): every child it started is gone within 2 s."""
    with UpRun("patrol5.toml", tmp_path / "orphans", "--clock", "realtime") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            wait_for_sim_time(bus, 1.0)
        os.kill(up.proc.pid, signal.SIGKILL)
        up.proc.wait(timeout=10)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and any(alive(pid) for pid in manifest["processes"].values()):
            time.sleep(0.05)
        left = [name for name, pid in manifest["processes"].items() if alive(pid)]
    assert not left, f"still running 2 s after up was killed: {left}"


def garbage(rng, robot):
    """Invalid messages of every kind the decoders must refuse."""
    header = {"robot": robot, "seq": 1, "stamp": 0.0}
    yield bytes(rng.integers(0, 256, size=int(rng.integers(0, 64)), dtype=np.uint8))
    yield msgpack.packb({"schema": "distrecon.RobotState/9", "header": header, "pose": [0, 0, 0], "twist": [0, 0, 0]})
    yield msgpack.packb({"schema": "nonsense", "header": header})
    yield msgpack.packb({"schema": "distrecon.RobotState/1", "header": header, "pose": [math.nan, 0, 0], "twist": [0, 0, 0]})
    yield msgpack.packb({"schema": "distrecon.Command/1", "header": header, "mode": "unicycle", "v": [math.inf, 0], "tick": 1})
    yield msgpack.packb({"schema": "distrecon.Nominal/1", "header": {**header, "robot": "ghost"}, "u": [0, 0], "target": [0, 0]})
    yield msgpack.packb({"schema": "distrecon.Nominal/1", "header": header, "u": "fast", "target": [0, 0]})
    yield msgpack.packb([1, 2, 3])
    yield b"\xc1" * 10
    yield msgpack.packb({"schema": "distrecon.RunEnd/1", "header": {**header, "robot": "world"}, "ticks": -1, "reason": 3})
    # schema-valid but extreme: each once killed or froze a process (issue 13)
    big = 2**63 - 1
    yield msgpack.packb({"schema": "distrecon.Nominal/1", "header": {**header, "seq": big}, "u": [0, 0], "target": [0, 0]})
    yield msgpack.packb({"schema": "distrecon.Nominal/1", "header": {**header, "seq": 2**62}, "u": [0, 0],
                         "target": [0, 0]})
    yield msgpack.packb({"schema": "distrecon.Command/1", "header": header, "mode": "unicycle", "v": [0, 0], "tick": big})
    yield msgpack.packb({"schema": "distrecon.Command/1", "header": header, "mode": "unicycle", "v": [1000.0, 0],
                         "tick": 0, "valid_until": 1e300})
    yield msgpack.packb({"schema": "distrecon.Beacon/1", "header": header, "counts": [big] * 5})
    yield msgpack.packb({"schema": "distrecon.Bundle/1", "header": header, "peer": "r1", "items": [[7, 0, 0.0]],
                         "size": 10})
    yield msgpack.packb({"schema": "distrecon.RobotState/1", "header": header, "pose": [1e155, 0, 0], "twist": [0, 0, 0]})
    for stamp in (2e10, 1e300):
        yield msgpack.packb({"schema": "distrecon.RobotState/1", "header": {**header, "stamp": stamp},
                             "pose": [0, 0, 0], "twist": [0, 0, 0]})
    yield msgpack.packb({"schema": "distrecon.CoordStatus/1", "header": {**header, "robot": "coordinator"}, "tick": 1,
                         "policy": "x", "u_nom": [], "u": [], "qp": {}, "edges": [], "events": [], "window": None})
    yield msgpack.packb({"schema": "distrecon.Exchange/1", "header": header,
                         "peers": [{"peer": f"p{k}", "in_sync": True} for k in range(20_000)]})


def test_garbage_on_every_key_is_rejected_and_counted(tmp_path):
    rng = np.random.default_rng(0)
    robots = ["r1", "r2", "r3", "r4", "r5"]
    # every key a process subscribes to: the plain ones (the channel, the recorder) and the
    # channel's deliveries (world, coordinator, agents)
    targets = [keys.run_end(), keys.status(), keys.node_status("world"), keys.aux_tick(keys.BASE),
               keys.aux_tick(keys.WORLD),
               # role names where a robot id belongs: the key's robot is never a process
               keys.cmd("world"), keys.state("recorder"), keys.nominal("coordinator"), keys.beacon("channel"),
               keys.aux_batch()]  # garbage where the channel's batches go: refused by every receiving transport
    for r in robots:
        targets += [keys.state(r), keys.nominal(r), keys.cmd(r), keys.exchange(r), keys.beacon(r),
                    keys.bundle(r, "r1"), keys.delivered(keys.state(r)), keys.delivered(keys.nominal(r)),
                    keys.delivered(keys.exchange(r)), keys.delivered(keys.cmd(r)), keys.mesh_inbox(r, "r2"),
                    keys.aux_tick(keys.agent_dest(r))]
    with UpRun("patrol5.toml", tmp_path / "fuzz", "--duration", "35", "--engine", "kinematic",
               "--no-report") as up:  # the decoders, not the physics
        manifest = up.manifest()
        stop = threading.Event()
        sent = collections.Counter()
        with run_bus(manifest) as bus:
            def fuzz():
                while not stop.is_set():
                    for key in targets:
                        parts = key.split("/")
                        robot = next((p for p in parts if p in robots or p in ("world", "recorder", "coordinator",
                                                                                "channel")), "world")
                        for payload in garbage(rng, robot):
                            bus.publish(key, payload)
                            sent[key] += 1
                    # well-formed batches of garbage: each item is refused by its receiver as if it
                    # had come alone; a batch inside a batch is refused by the transport
                    items = [(keys.delivered(keys.state(r)), g) for r in robots for g in garbage(rng, r)]
                    bus.publish(keys.aux_batch(), schemas.encode_batch(
                        items + [(keys.aux_batch(), schemas.encode_batch(items[:3]))]))
                    sent[keys.aux_batch()] += 1
                    stop.wait(0.25)
            thread = threading.Thread(target=fuzz, daemon=True)
            thread.start()
            code, stdout, stderr = up.wait()
            stop.set()
            thread.join()
    assert code == 0, stderr
    m = json.loads((tmp_path / "fuzz" / "metrics.json").read_text())
    assert m["safety_ok"] and m["windows"][0]["satisfied"] and m["windows_judged"] == 1
    assert sum(sent.values()) > 1000
    for node in ["world", "coordinator", "channel", "agents/r1.r5"]:
        rejected = {k: v for k, v in m["nodes"][node].items() if k.startswith("rejected.")}
        assert sum(rejected.values()) > 0, node
    assert {"rejected.malformed", "rejected.wrong_version", "rejected.bad_field", "rejected.bad_header",
            "rejected.unknown_robot"} <= set(m["nodes"]["coordinator"])
    assert "rejected.unknown_robot" in m["nodes"]["channel"]  # robot/world/cmd: the channel carries commands
    for node in ["world", "coordinator", "agents/r1.r5", "recorder"]:  # every transport that unpacks batches
        assert m["nodes"][node].get("rejected.batch_malformed", 0) > 0 and m["nodes"][node].get("rejected.batch_nested", 0) > 0, node
    for node in m["nodes"].values():  # nothing went wrong inside a handler
        assert not any(k.startswith("handler_error.") for k in node), node
    assert m["rejected_messages"]  # the recorder kept the garbage it saw, and the reader refused it


def test_two_runs_at_once_do_not_interfere(tmp_path):
    with UpRun("patrol5.toml", tmp_path / "a", "--duration", "20") as a, UpRun("reconnect2.toml", tmp_path / "b") as b:
        (ca, _, ea), (cb, _, eb) = a.wait(), b.wait()
    assert ca == 0 and cb == 0, (ea, eb)
    ma = json.loads((tmp_path / "a" / "metrics.json").read_text())
    mb = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert ma["world"] == "patrol5" and mb["world"] == "reconnect2"
    for path, robots, ticks in ((tmp_path / "a", 5, 400), (tmp_path / "b", 2, 750)):
        topics = by_topic(path)
        states = [t for t in topics if keys.kind(t)[0] == "state" and not t.startswith("aux/")]
        assert len(states) == robots
        assert all(len(topics[t]) == ticks + 1 for t in states)
    assert ma["run"]["id"] != mb["run"]["id"]
