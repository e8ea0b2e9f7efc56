"""Benchmarks: commands that print JSON. Speed is measured here, never asserted in tests.

    distrecon bench loop   control-loop latency (state published -> command applied at the
                           world) in realtime for N = 5 and 20, the raw Zenoh round trip
                           measured in the same run, and lockstep speed on patrol5
    distrecon bench sim    real-time factor of the PyBullet world for N = 5, 20, 50 robots at
                           240 Hz physics
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from distrecon.config import load_world
from distrecon.generate import patrol_world, to_toml
from distrecon.session import SessionOptions, ZenohBus, free_port

log = logging.getLogger(__name__)

WORLDS = Path(__file__).resolve().parent.parent / "worlds"


def zenoh_round_trip(samples: int = 1000, payload: int = 200) -> dict:
    """Ping-pong between this process and a child process over loopback peers (s)."""
    port = free_port()
    run = f"bench-{os.getpid()}"
    with ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)), run) as bus:
        got = threading.Event()
        ready = threading.Event()
        bus.subscribe("pong", lambda key, data: got.set())
        bus.watch("alive/pong", lambda key, alive: alive and ready.set())
        child = subprocess.Popen([sys.executable, "-m", "distrecon.bench", "pong", f"tcp/127.0.0.1:{port}", run],
                                 start_new_session=True)
        try:
            if not ready.wait(30):
                raise RuntimeError("the pong process did not come up")
            data = b"x" * payload
            times = []
            for k in range(samples + 50):
                got.clear()
                start = time.perf_counter()
                bus.publish("ping", data)
                if not got.wait(5):
                    raise RuntimeError("no pong")
                if k >= 50:
                    times.append(time.perf_counter() - start)
        finally:
            child.terminate()
            child.wait(10)
    t = np.array(times) * 1e3
    return {"samples": samples, "payload_bytes": payload, "p50_ms": float(np.percentile(t, 50)),
            "p99_ms": float(np.percentile(t, 99))}


def _pong(hub: str, run: str) -> int:
    stop = threading.Event()
    import signal
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with ZenohBus(SessionOptions(connect=(hub,)), run) as bus:
        bus.subscribe("ping", lambda key, data: bus.publish("pong", data))
        bus.token("alive/pong")
        stop.wait()
    return 0


def _up(world_path: Path, out: Path, clock: str, duration: float | None) -> dict:
    from distrecon.up import Up

    world = load_world(world_path)
    overrides = []
    if duration is not None:
        world = world.with_overrides(duration=duration)
        overrides = ["--duration", repr(duration)]
    up = Up(world, str(world_path), out, clock, overrides, progress=False, report=False)
    code = up.run()
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["exit_code"] = code
    return metrics


def loop(seconds: float = 20.0) -> dict:
    """The `bench loop` figures."""
    out = {"machine": {"cpus": os.cpu_count()}, "zenoh_round_trip": zenoh_round_trip()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        worlds = {5: WORLDS / "patrol5.toml"}
        gen = tmp / "patrol20.toml"
        gen.write_text(to_toml(patrol_world(20, seed=1)))
        worlds[20] = gen
        out["realtime"] = {}
        for n, path in worlds.items():
            m = _up(path, tmp / f"rt{n}", "realtime", seconds)
            world = m["nodes"].get("world", {})
            coord = m["nodes"].get("coordinator", {})
            out["realtime"][f"N={n}"] = {
                "sim_seconds": m["duration_s"], "latency_p50_ms": world.get("latency_p50_ms"),
                "latency_p99_ms": world.get("latency_p99_ms"), "latency_samples": world.get("latency_samples"),
                "deadline_misses": world.get("deadline_misses", 0), "world_ticks": round(m["duration_s"] * 20),
                "coordinator_ticks": coord.get("ticks"), "qp_p50_ms": m["qp"]["p50_ms"], "exit_code": m["exit_code"],
            }
        m = _up(WORLDS / "patrol5.toml", tmp / "lock", "lockstep", None)
        wall = m["run"]["wall_s"]
        out["lockstep_patrol5"] = {"sim_seconds": m["duration_s"], "wall_seconds": wall,
                                   "sim_per_wall": m["duration_s"] / wall if wall else None,
                                   "exit_code": m["exit_code"]}
    return out


def sim(seconds: float = 10.0, sizes=(5, 20, 50)) -> dict:
    """Real-time factor of the PyBullet world engine alone (no processes, no QP): N robots
    driving gentle arcs, physics at 240 Hz, stepped at the 20 Hz control rate."""
    from distrecon.config import parse_world
    from distrecon.pybullet_engine import PyBulletWorld
    import tomllib

    out = {"machine": {"cpus": os.cpu_count()}, "physics_rate_hz": 240.0, "control_rate_hz": 20.0, "sizes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            d = patrol_world(n, seed=1)
            d["engine"] = "pybullet"
            d["pybullet"] = {"robot": str(WORLDS / "assets" / "diffbot" / "diffbot.urdf")}
            path = Path(tmp) / f"sim{n}.toml"
            path.write_text(to_toml(d))
            world = parse_world(tomllib.loads(path.read_text()), source=str(path))
            engine = PyBulletWorld(world)
            cmd = np.tile([[0.3, 0.2]], (n, 1))
            ticks = int(seconds * 20)
            start = time.perf_counter()
            for _ in range(ticks):
                engine.step(cmd, 0.05)
            wall = time.perf_counter() - start
            engine.close()
            out["sizes"][f"N={n}"] = {"sim_seconds": seconds, "wall_seconds": wall, "real_time_factor": seconds / wall,
                                      "physics_steps_per_second": ticks * 12 / wall}
    return out


def main(argv: list[str]) -> int:
    if argv and argv[0] == "pong":
        return _pong(argv[1], argv[2])
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
