"""`distrecon bench local`: what the local safety layer buys, central-only against with it.

Per cell (world x fault x clock x layer) one run: min pair distance (and whether it kept R_s),
the time robots stood still (planar speed below 1 mm/s, summed over the team), the time on the
local layer, mean control deviation, windows satisfied / judged, the edges realised without the
base, local solves and fallbacks, watchdog stops.

Faults: the shipped fault files, and "base-lost" — the coordinator gone for `BASE_LOST` s from
t = 15 s. In lockstep that is every robot losing the auxiliary layer for those 10 s (a scheduled
outage of the whole team: reproducible, and `run` and `up` give the same trace); in real time it
is the coordinator process SIGKILLed at t = 15 s and restarted by `up` 10 s later
(`runtime.restart_delay`), the real thing.

Lockstep cells run in process (`launch.run`, the same trace as `up` in lockstep: tested); realtime
cells through `up --clock realtime`, one at a time (they must not share the two cores).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from distrecon.world.shipped import FAULTS_DIR, WORLDS_DIR

log = logging.getLogger(__name__)

BASE_LOST = 10.0  # s the coordinator is gone
BASE_LOST_AT = 15.0  # s of run time it goes
FAULTS = ("none", "loss10", "loss30", "burst", "latency200", "latency500", "outage5s", "partition10s", "base-lost")
WORLDS = ("patrol5", "obstacles")
LAYERS = ("central", "local")


def base_lost_faults(world_path: Path) -> str:
    """A faults file cutting every robot of the world from the base for BASE_LOST s."""
    from distrecon import load_world

    ids = load_world(world_path).ids
    rows = [f'[[channel.outages]]\nrobot = "{rid}"\nstart = {BASE_LOST_AT}\nend = {BASE_LOST_AT + BASE_LOST}\n'
            for rid in ids]
    return f'description = "the base is lost for {BASE_LOST:g} s: every robot loses the auxiliary layer"\n\n' + \
        "\n".join(rows)


def _figures(m: dict, code: int) -> dict:
    lo = m["local"]
    w = m["nodes"].get("world", {})
    return {
        "exit_code": code, "complete": m["run_complete"], "safe": m["safety_ok"],
        "min_pair_distance_m": m["min_pair_distance"], "safety_radius_m": m["safety_radius"],
        "stood_still_s": lo["stood_still_total_s"], "time_local_s": sum(lo["time_local_s"].values()),
        "mean_control_deviation": m["mean_control_deviation"],
        "windows_satisfied": m["windows_satisfied"], "windows_judged": m["windows_judged"],
        "edges_without_base": len(lo["edges_without_base"]),
        "local_solves": lo["solves"], "local_fallbacks": lo["fallbacks"], "local_takeovers": lo["takeovers"],
        "watchdog_stops": w.get("watchdog_stops", 0), "deadline_misses": w.get("deadline_misses", 0),
    }


def lockstep_cell(world_path: Path, fault: str, layer: str, out: Path, seconds: float | None) -> dict:
    """One in-process lockstep run."""
    from distrecon import load_world
    from distrecon.analysis.metrics import outcome
    from distrecon.launch.run import run

    overrides = {"engine": "kinematic", "local.enabled": layer == "local", **({"duration": seconds} if seconds else {})}
    faults_path = None
    if fault == "base-lost":
        faults_path = out.parent / f"{world_path.stem}-base-lost.toml"
        faults_path.write_text(base_lost_faults(world_path))
    elif fault != "none":
        faults_path = FAULTS_DIR / f"{fault}.toml"
    world = load_world(world_path, faults=faults_path, overrides=overrides)
    m = run(world, out, world_text=world_path.read_text(), overrides=overrides,
            faults_text=None if faults_path is None else faults_path.read_text())
    return _figures(m, outcome(m)[0])


def realtime_cell(world_path: Path, fault: str, layer: str, out: Path, seconds: float | None) -> dict:
    """One `up --clock realtime` run; for base-lost its coordinator is SIGKILLed at
    BASE_LOST_AT and restarted BASE_LOST s later."""
    from distrecon import load_world
    from distrecon.protocol import keys, schemas
    from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus

    if fault not in ("none", "base-lost"):
        load_world(world_path, faults=FAULTS_DIR / f"{fault}.toml")  # WorldError: the fault does not fit the world

    argv = [sys.executable, "-m", "distrecon", "up", str(world_path), "--clock", "realtime", "--out", str(out), "-q",
            "--no-report", "--set", f"local.enabled={str(layer == 'local').lower()}"]
    argv += ["--duration", str(seconds)] if seconds else []
    if fault == "base-lost":
        argv += ["--restart", "on-failure", "--set", f"runtime.restart_delay={BASE_LOST}"]
    elif fault != "none":
        argv += ["--faults", str(FAULTS_DIR / f"{fault}.toml")]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        if fault == "base-lost":
            manifest = out / "processes.json"
            deadline = time.monotonic() + 120
            while not manifest.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)  # up writes its manifest once its processes run: polled, bounded
            info = json.loads(manifest.read_text())
            reached = threading.Event()
            decoder = schemas.Decoder(())

            def on_status(key, payload):
                try:
                    if decoder.decode(payload, schemas.COORD_STATUS)["header"]["stamp"] >= BASE_LOST_AT:
                        reached.set()
                except schemas.Rejected:
                    pass

            with ZenohBus(SessionOptions(connect=(info["hub"],)), info["run"]) as bus:
                bus.subscribe(keys.status(), on_status)
                if reached.wait(180):
                    os.kill(info["processes"]["coordinator"], signal.SIGKILL)
        _, err = proc.communicate(timeout=900)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=30)
    m = json.loads((out / "metrics.json").read_text())
    cell = _figures(m, proc.returncode)
    cell["restarts"] = (m.get("run") or {}).get("restarts", {})
    return cell


def matrix(worlds=WORLDS, faults=FAULTS, clocks=("lockstep", "realtime"), layers=LAYERS,
           seconds: float | None = None, progress=None) -> dict:
    """Every cell, and a summary: unsafe cells (there must be none), and per (world, fault,
    clock) the local layer against central-only: stood still, deviation, windows."""
    from distrecon.world.reader import WorldError

    cells: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for clock in clocks:
            for name in worlds:
                path = WORLDS_DIR / f"{name}.toml"
                for fault in faults:
                    for layer in layers:
                        key = f"{name} x {fault} x {clock} x {layer}"
                        log.info("local layer: %s", key)
                        cell_fn = lockstep_cell if clock == "lockstep" else realtime_cell
                        try:
                            cells[key] = cell_fn(path, fault, layer, tmp / key.replace(" x ", "-"), seconds)
                        except WorldError as exc:  # a fault file naming robots the world does not have
                            cells[key] = {"skipped": str(exc)}
                        if progress:
                            progress(key, cells[key])
    ran = {k: c for k, c in cells.items() if "skipped" not in c}
    pairs = {}
    for key, c in ran.items():
        base, layer = key.rsplit(" x ", 1)
        pairs.setdefault(base, {})[layer] = c
    compare = {base: {"stood_still_s": [p["central"]["stood_still_s"], p["local"]["stood_still_s"]],
                      "mean_control_deviation": [p["central"]["mean_control_deviation"],
                                                 p["local"]["mean_control_deviation"]],
                      "windows_satisfied": [p["central"]["windows_satisfied"], p["local"]["windows_satisfied"]],
                      "min_pair_distance_m": [p["central"]["min_pair_distance_m"], p["local"]["min_pair_distance_m"]]}
               for base, p in pairs.items() if {"central", "local"} <= set(p)}
    return {"machine": {"cpus": os.cpu_count()}, "cells": cells, "summary": {
        "cells": len(ran), "skipped": [k for k in cells if k not in ran],
        "unsafe_cells": [k for k, c in ran.items() if c["safe"] is False],
        "local_fallbacks": sum(c["local_fallbacks"] for c in ran.values()),
        "central_vs_local": compare}}
