"""Garbage on a robot's state key, over loopback Zenoh, against a realtime `up`: a RobotState
whose seq is far ahead of the run (inside the decoder's bound) once froze the coordinator: it
kept the highest seq seen and waited for a tick that never came, the world's watchdog then
stopped every robot. Now it is refused and counted, and the loop keeps real time. And a world
restarted while such garbage was the newest state on a key resumes from the states the run
accepted (it was offered the garbage and exited, restart after restart, until `up` gave up)."""

import json
import os
import signal
import threading

import pytest

from distrecon.protocol import keys, schemas
from runtime_helpers import UpRun, expected_code, run_bus, wait_for_sim_time

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

DURATION = 8.0  # s
RATE = 20  # Hz, patrol5's control rate


def test_a_state_far_ahead_on_a_robots_key_does_not_stop_the_realtime_loop(tmp_path):
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--duration", str(DURATION),
               "--no-report") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            t = wait_for_sim_time(bus, 2.0, timeout=120)
            garbage = schemas.encode(schemas.robot_state("r3", 999_999, t, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
            for _ in range(5):  # one would do; a few, since a realtime inbox keeps the newest
                bus.publish(keys.state("r3"), garbage)
            wait_for_sim_time(bus, t + 2.0, timeout=60)  # the coordinator's statuses go on
        code, stdout, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == expected_code(m) == 0, stdout[-2000:] + stderr[-2000:]
    coordinator = m["nodes"]["coordinator"]
    assert coordinator.get("rejected.seq_ahead", 0) >= 1, coordinator
    assert coordinator["ticks"] >= 0.9 * DURATION * RATE, coordinator["ticks"]
    assert m["nodes"]["world"].get("watchdog_stops", 0) == 0
    assert "claiming tick 999999" in (tmp_path / "logs" / "coordinator.log").read_text()


def test_a_world_restarted_after_garbage_on_a_state_key_resumes(tmp_path):
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--duration", str(DURATION),
               "--restart", "on-failure", "--no-report") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            t = wait_for_sim_time(bus, 2.0, timeout=120)
            back = threading.Event()
            gone = threading.Event()

            def on_world(key, present):
                if not present:
                    gone.set()
                elif gone.is_set():
                    back.set()  # the restarted world's token

            bus.watch(keys.alive("world"), on_world)
            os.kill(manifest["processes"]["world"], signal.SIGKILL)
            assert gone.wait(30), "the world's liveliness did not go"
            garbage = schemas.encode(schemas.robot_state("r3", 999_999, t, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
            while not back.is_set():  # the newest state on r3's key is garbage until the world is back
                bus.publish(keys.state("r3"), garbage)
                back.wait(0.02)
        code, stdout, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["run"]["restarts"] == {"world": 1}, stdout[-2000:] + stderr[-2000:]
    assert code == expected_code(m), stdout[-2000:] + stderr[-2000:]
    assert m["run_complete"] and m["safety_ok"]
    assert "world resumed at tick" in (tmp_path / "logs" / "world.log").read_text()
