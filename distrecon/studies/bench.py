"""Benchmarks: commands that print JSON. Speed is measured here, never asserted in tests.

    distrecon bench loop   control-loop latency (state published -> command applied at the
                           world) in realtime for N = 5, 20 and 100, the raw Zenoh round trip
                           measured in the same run, back to back and after 45 ms asleep
                           (and the latencies as multiples of the first),
                           lockstep speed on patrol5 through `up`, and `distrecon run` as a
                           whole command on patrol5 (60 s) and scale100 (10 s); then
                           `floors`: each performance target beside the best this host
                           allows it, bounded by the loop's own measurements; every run's
                           cpu_per_robot_tick_ms (all its processes' CPU per robot-tick);
                           `--cells` picks cells (CELLS), lock1000 (lockstep scale1000
                           through `up`) only when asked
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

import msgpack
import numpy as np

from distrecon.protocol import schemas
from distrecon.stats import p50_p99_ms
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus, free_port
from distrecon.world.generate import patrol_world, to_toml
from distrecon.world.shipped import WORLDS_DIR

log = logging.getLogger(__name__)



def zenoh_round_trip(samples: int = 1000, payload: int = 200, idle: float = 0.0) -> dict:
    """Ping-pong between this process and a child process over loopback peers (s); with `idle`
    > 0 both sleep that long (s) before each ping, as a loop's processes do between ticks."""
    port = free_port()
    run = f"bench-{os.getpid()}"
    with ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)), run) as bus:
        got = threading.Event()
        ready = threading.Event()
        bus.subscribe("pong", lambda key, data: got.set())
        bus.watch("alive/pong", lambda key, alive: alive and ready.set())
        child = subprocess.Popen([sys.executable, "-m", "distrecon.studies.peers", "pong", f"tcp/127.0.0.1:{port}", run],
                                 start_new_session=True)
        try:
            if not ready.wait(30):
                raise RuntimeError("the pong process did not come up")
            data = b"x" * payload
            times = []
            for k in range(samples + 50):
                got.clear()
                if idle > 0:
                    time.sleep(idle)
                start = time.perf_counter()
                bus.publish("ping", data)
                if not got.wait(5):
                    raise RuntimeError("no pong")
                if k >= 50:
                    times.append(time.perf_counter() - start)
        finally:
            child.terminate()
            child.wait(10)
    return {"samples": samples, "payload_bytes": payload, "idle_s": idle, **p50_p99_ms(times)}


def _up(world_path: Path, out: Path, clock: str, overrides: dict) -> dict:
    from distrecon import load_world
    from distrecon.launch.up import Up

    world = load_world(world_path, overrides=overrides)
    up = Up(world, str(world_path), out, clock, overrides, progress=False, report=False)
    code = up.run()
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["exit_code"], metrics["control_dt"] = code, world.control.dt
    return metrics


def _variant(path: Path, out_dir: Path, tag: str, variant: str) -> Path:
    """The world as shipped; "lean": no channel process, every agent in one process; "channel":
    with the channel process (for a world that ships without one: scale100)."""
    if variant == "shipped":
        return path
    import tomllib

    import tomli_w

    data = tomllib.loads(path.read_text())
    data.setdefault("runtime", {}).update({"channel": {"aux": "channel"},
                                           "lean": {"aux": "direct", "agents_per_process": 1000}}[variant])
    dst = out_dir / f"{tag}-{variant}.toml"
    dst.write_text(tomli_w.dumps(data))
    if "pybullet" in data and not Path(data["pybullet"].get("robot", "x")).is_absolute():
        data["pybullet"]["robot"] = str(path.parent / data["pybullet"]["robot"])
        dst.write_text(tomli_w.dumps(data))
    return dst


IDLE = 0.045  # s: how long the processes on a 20 Hz loop's path sleep between a tick's bursts
LOCK1000_SECONDS = 2.0  # s simulated by the lockstep N = 1,000 cell (40 ticks; ~15 s of wall time here)

# `bench loop`'s cells by name (`--cells`): the round trips; realtime N = 5, 20, 100 as shipped and
# lean (scale100 ships lean: its second cell adds the channel); lockstep patrol5 through `up` as
# shipped and lean; lockstep scale1000 through `up` (opt-in: not in DEFAULT_CELLS); `run` as a
# command and in a sweep's worker, patrol5 and scale100; the interpreter's imports
REALTIME_CELLS = {"rt5": (5, "shipped"), "rt5-lean": (5, "lean"), "rt20": (20, "shipped"),
                  "rt20-lean": (20, "lean"), "rt100": (100, "shipped"), "rt100-channel": (100, "channel")}
LOCKSTEP_CELLS = {"lock5": ("patrol5", "shipped"), "lock5-lean": ("patrol5", "lean"),
                  "lock1000": ("scale1000", "shipped")}
RUN_CELLS = ("run5", "run100", "warm5", "warm100", "imports")
CELLS = ("rtt", *REALTIME_CELLS, *LOCKSTEP_CELLS, *RUN_CELLS)
DEFAULT_CELLS = tuple(c for c in CELLS if c != "lock1000")


def cpu_per_robot_tick_ms(metrics: dict, dt: float) -> float | None:
    """CPU of all the run's processes (their statuses' cpu_s) per robot per control tick due, ms:
    sum(cpu_s) / (n_robots x round(duration_s / dt)); dt the control tick, s. None if a
    process did not say."""
    return _per_robot_tick(metrics, dt, lambda node: node.get("cpu_s"))


def cpu_per_robot_tick_after_start_ms(metrics: dict, dt: float) -> float | None:
    """The same without each process's start-up (imports, session: its status's cpu_start_s),
    which a short run of a few robots otherwise mostly measures."""
    return _per_robot_tick(metrics, dt, lambda node: None if node.get("cpu_s") is None or node.get("cpu_start_s") is None
                           else node["cpu_s"] - node["cpu_start_s"])


def _per_robot_tick(metrics: dict, dt: float, cpu_of) -> float | None:
    cpu = [cpu_of(node) for node in metrics["nodes"].values()]
    due = metrics["n_robots"] * round(metrics["duration_s"] / dt)
    if not cpu or any(c is None for c in cpu) or due <= 0:
        return None
    return 1e3 * sum(cpu) / due


def loop(seconds: float = 20.0, cells=DEFAULT_CELLS) -> dict:
    """The `bench loop` figures of `cells` (names of CELLS; the default all but lock1000): each
    as shipped (the channel process, one agent per process) and lean (aux direct, all agents in
    one process), with `cpu_per_robot_tick_ms` for each run through `up` or `run`."""
    unknown = [c for c in cells if c not in CELLS]
    if unknown:
        raise ValueError(f"unknown bench loop cells {', '.join(unknown)} (known: {', '.join(CELLS)})")
    out = {"machine": {"cpus": os.cpu_count()}, "cells": list(cells)}
    if "rtt" in cells:
        out["zenoh_round_trip"] = zenoh_round_trip()
        # the same after each side slept most of a 20 Hz tick, as the loop's processes do
        out["zenoh_round_trip_after_idle"] = zenoh_round_trip(300, idle=IDLE)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        gen = tmp / "patrol20.toml"
        gen.write_text(to_toml(patrol_world(20, seed=1)))
        worlds = {5: WORLDS_DIR / "patrol5.toml", 20: gen, 100: WORLDS_DIR / "scale100.toml"}
        for name, (n, variant) in REALTIME_CELLS.items():
            if name not in cells:
                continue
            tag = f"N={n} {variant}"
            m = _up(_variant(worlds[n], tmp, f"rt{n}", variant), tmp / f"rt{n}{variant}", "realtime",
                    {"engine": "kinematic", "duration": seconds})
            world = m["nodes"].get("world", {})
            coord = m["nodes"].get("coordinator", {})
            rtt = out.get("zenoh_round_trip", {}).get("p50_ms")
            p50, p99 = world.get("latency_p50_ms"), world.get("latency_p99_ms")
            out.setdefault("realtime", {})[tag] = {
                "sim_seconds": m["duration_s"], "latency_p50_ms": p50,
                "latency_p99_ms": p99, "deadline_misses": world.get("deadline_misses", 0),
                # the same without the run's first second (nodes/world.py STARTUP)
                "latency_steady_p50_ms": world.get("latency_steady_p50_ms"),
                "latency_steady_p99_ms": world.get("latency_steady_p99_ms"),
                "world_ticks": round(m["duration_s"] / m["control_dt"]), "coordinator_ticks": coord.get("ticks"),
                "coordinator_wait_ms_p50": coord.get("tick_wait_ms_p50"),
                "coordinator_compute_ms_p50": coord.get("tick_compute_ms_p50"),
                "coordinator_compute_ms_p99": coord.get("tick_compute_ms_p99"),
                "hops": 4 if "channel" in m["nodes"] else 2,  # through the channel process, or direct
                "qp_p50_ms": m["qp"]["p50_ms"], "exit_code": m["exit_code"],
                "latency_p50_over_round_trip": p50 / rtt if p50 is not None and rtt else None,
                "latency_p99_over_round_trip": p99 / rtt if p99 is not None and rtt else None,
                "cpu_s": _cpu(m), "cpu_per_robot_tick_ms": cpu_per_robot_tick_ms(m, m["control_dt"]),
                "cpu_per_robot_tick_after_start_ms": cpu_per_robot_tick_after_start_ms(m, m["control_dt"])}
            log.info("bench loop: realtime %s: p50 %s ms", tag, p50)
        for name, (world_name, variant) in LOCKSTEP_CELLS.items():
            if name not in cells:
                continue
            overrides = {"engine": "kinematic"} if world_name == "patrol5" else {"duration": LOCK1000_SECONDS}
            m = _up(_variant(WORLDS_DIR / f"{world_name}.toml", tmp, f"lock{world_name}", variant),
                    tmp / f"lock{world_name}{variant}", "lockstep", overrides)
            wall = m["run"]["wall_s"]
            cell = out.setdefault(f"lockstep_{world_name}_kinematic", {})[variant] = {
                "sim_seconds": m["duration_s"], "wall_seconds": wall, "robots": m["n_robots"],
                "sim_per_wall": m["duration_s"] / wall if wall else None, "exit_code": m["exit_code"],
                "cpu_s": _cpu(m), "cpu_per_robot_tick_ms": cpu_per_robot_tick_ms(m, m["control_dt"]),
                "cpu_per_robot_tick_after_start_ms": cpu_per_robot_tick_after_start_ms(m, m["control_dt"])}
            log.info("bench loop: lockstep %s %s: %.2fx real time", world_name, variant, cell["sim_per_wall"] or 0)
        runs = {"run5": ("patrol5_kinematic", lambda: _run_command("patrol5", tmp / "run5", [])),
                "run100": ("scale100_10s", lambda: _run_command("scale100", tmp / "run100", ["--duration", "10"])),
                "warm5": ("patrol5_kinematic_in_sweep", lambda: _run_warm("patrol5", tmp / "warm5", {})),
                "warm100": ("scale100_10s_in_sweep", lambda: _run_warm("scale100", tmp / "warm100", {"duration": 10.0})),
                "imports": ("imports_seconds", _imports_seconds)}
        for name, (key, measure) in runs.items():
            if name in cells:
                out.setdefault("run", {})[key] = measure()
    out["floors"] = floors(out)
    return out


# The performance targets for `bench loop`'s cells: (cell path, figure, comparison, target).
TARGETS = (
    (("realtime", "N=5 shipped"), "latency_p50_ms", "<=", 2.0),
    (("realtime", "N=5 shipped"), "latency_p99_ms", "<=", 5.0),
    (("realtime", "N=20 shipped"), "latency_p99_ms", "<=", 25.0),
    (("realtime", "N=20 shipped"), "deadline_misses", "<=", 0),
    (("realtime", "N=100 channel"), "miss_fraction", "<", 0.01),
    (("lockstep_patrol5_kinematic", "shipped"), "sim_per_wall", ">=", 20.0),
    (("run", "patrol5_kinematic"), "sim_per_wall", ">=", 100.0),
    (("run", "scale100_10s"), "sim_per_wall", ">=", 10.0),
)
_COMPARE = {"<=": lambda a, b: a <= b, "<": lambda a, b: a < b, ">=": lambda a, b: a >= b}


def floors(loop: dict) -> list[dict]:
    """What this host allows each target at best, from the loop's own measurements (a bound
    the code of the cell's critical part sets, whatever the rest of the loop costs):

    * a realtime latency cannot be below the coordinator's tick (compute and publish, its
      status's p50 / p99) plus the hops on the path at the measured one-way wire time between
      processes that slept as the loop's do (half the round trip after idle, or half the
      back-to-back one if that was not measured; 4 hops through the channel process, 2 without);
    * lockstep cannot run faster than the team's CPU seconds allow on this host's cores (the
      sum over its processes over the cores), nor than its busiest process alone;
    * `run` cannot be faster than a fresh interpreter's imports plus the controller's QP
      assembly and solves (`qp.assemble_solve_s`, itself a lower bound of the controller).

    Each row: the figure, the target, what was measured, the best the bound allows, and
    whether the bound leaves the target reachable (None where no bound applies: misses). A
    latency row also gives the figure without the run's first second (`steady`, `steady_met`):
    the verdict `met` is the whole run's."""
    rtt = loop.get("zenoh_round_trip_after_idle") or loop.get("zenoh_round_trip", {})
    cpus = loop.get("machine", {}).get("cpus") or 1
    rows = []
    for path, figure, op, target in TARGETS:
        cell = loop
        for part in path:
            cell = cell.get(part, {}) if isinstance(cell, dict) else {}
        measured, bound, steady = cell.get(figure), None, {}
        if figure == "miss_fraction" and cell.get("world_ticks"):
            measured = cell.get("deadline_misses", 0) / cell["world_ticks"]
        elif figure in ("latency_p50_ms", "latency_p99_ms"):
            q = figure.split("_")[1]  # p50 / p99
            compute, wire = cell.get(f"coordinator_compute_ms_{q}"), rtt.get(f"{q}_ms")
            if compute is not None and wire is not None:
                bound = compute + cell.get("hops", 4) * wire / 2
            value = cell.get(f"latency_steady_{q}_ms")
            steady = {"steady": value, "steady_met": None if value is None else _COMPARE[op](value, target)}
        elif path[0] == "lockstep_patrol5_kinematic" and cell.get("cpu_s"):
            cpu = [c for c in cell["cpu_s"].values() if c]
            if cpu and cell.get("sim_seconds"):
                bound = cell["sim_seconds"] / max(sum(cpu) / cpus, max(cpu))
        elif path[0] == "run" and cell.get("assemble_solve_s") is not None and cell.get("sim_seconds"):
            bound = cell["sim_seconds"] / (loop["run"].get("imports_seconds", 0.0) + cell["assemble_solve_s"])
        met = None if measured is None else _COMPARE[op](measured, target)
        reachable = None if bound is None else _COMPARE[op](bound, target)
        rows.append({"cell": " / ".join(path), "figure": figure, "target": f"{op} {target}", "measured": measured,
                     "met": met, "bound": bound, "bound_allows_target": reachable, **steady})
    return rows


def _cpu(metrics: dict) -> dict:
    """CPU seconds by process of a run (its node statuses)."""
    return {name: node.get("cpu_s") for name, node in sorted(metrics["nodes"].items())}


def _run_command(world: str, out: Path, extra: list[str]) -> dict:
    """`distrecon run WORLD --engine kinematic` as a user runs it (a fresh interpreter: imports,
    the run, the trace, metrics), timed from start to exit."""
    import resource

    from distrecon import load_world

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", world, "--engine", "kinematic", "--out", str(out),
                           *extra], capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)  # the command's, imports included
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    sim = metrics.get("duration_s")
    due = metrics.get("n_robots", 0) * round(sim / load_world(WORLDS_DIR / f"{world}.toml").control.dt) if sim else 0
    log.info("bench loop: run %s: %.1f s", world, wall)
    return {"sim_seconds": sim, "wall_seconds": wall, "sim_per_wall": sim / wall if sim else None,
            "assemble_solve_s": metrics.get("qp", {}).get("assemble_solve_s"), "exit_code": proc.returncode,
            "cpu_s": cpu, "cpu_per_robot_tick_ms": 1e3 * cpu / due if due else None}


def _imports_seconds(repeats: int = 3) -> float:
    """A fresh interpreter importing what `distrecon run` imports, start to exit (the fastest of
    `repeats`): the part of a `run` command no change to the run itself can remove."""
    code = "import distrecon.cli.experiments, distrecon.launch.run, distrecon.analysis.metrics"
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True)
        times.append(time.perf_counter() - start)
    return min(times)


def _run_warm(world: str, out: Path, overrides: dict) -> dict:
    """One run as a sweep's worker process does it (`studies.pool`): in a process that has
    imported everything and run once already, timed from the call to its metrics."""
    from distrecon import load_world
    from distrecon.launch.run import run

    path = WORLDS_DIR / f"{world}.toml"
    overrides = {"engine": "kinematic", **overrides}
    loaded = load_world(path, overrides=overrides)
    run(loaded, out / "first", world_text=path.read_text(), overrides=overrides)  # imports, caches
    start = time.perf_counter()
    metrics = run(loaded, out / "timed", world_text=path.read_text(), overrides=overrides)
    wall = time.perf_counter() - start
    log.info("bench loop: run %s in a sweep worker: %.2f s", world, wall)
    return {"sim_seconds": metrics["duration_s"], "wall_seconds": wall, "sim_per_wall": metrics["duration_s"] / wall,
            "assemble_solve_s": metrics["qp"]["assemble_solve_s"]}


def sim(seconds: float = 10.0, sizes=(5, 20, 50)) -> dict:
    """Real-time factor of the PyBullet world engine alone (no processes, no QP): N robots
    driving gentle arcs, physics at 240 Hz, stepped at the 20 Hz control rate."""
    import tomllib

    from distrecon.engines.pybullet_ import PyBulletWorld
    from distrecon.world.load import parse_world

    out = {"machine": {"cpus": os.cpu_count()}, "physics_rate_hz": 240.0, "control_rate_hz": 20.0, "sizes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            d = patrol_world(n, seed=1)
            d["engine"] = "pybullet"
            d["pybullet"] = {"robot": str(WORLDS_DIR / "assets" / "diffbot" / "diffbot.urdf")}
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


def _scene_problems(n: int, ticks: int, cull: bool = True):
    """QP problems of a generated patrol scene of n unicycles: the controller's own, tick by
    tick, with its assembly times (ms)."""
    import tomllib

    from distrecon.control.controller import Controller
    from distrecon.control.patrol import team_routes, team_step
    from distrecon.control.unicycle import control_points
    from distrecon.engines.kinematic import KinematicWorld
    from distrecon.world.load import parse_world

    world = parse_world(tomllib.loads(to_toml(patrol_world(n, seed=1))))
    ctrl = Controller(world)
    if not cull:
        ctrl.cull_pairs = 1e9
    sim = KinematicWorld(world)
    routes = team_routes(world.robots, world.patrol)
    problems, assemble, tick = [], [], []
    for k in range(ticks):
        u_nom, _ = team_step(routes, control_points(sim.poses, ctrl.l_robot))
        start = time.perf_counter()
        step = ctrl.step(k * world.control.dt, sim.poses, u_nom)
        tick.append((time.perf_counter() - start) * 1e3)
        problems.append(ctrl.last_problem)
        assemble.append(step.assemble_ms)
        sim.step(step.commands, world.control.dt)
    return problems, assemble, tick, ctrl


def _stats(ms) -> dict:
    return {**p50_p99_ms(ms, scale=1.0), "samples": len(ms)}


def _time(fn, problems) -> tuple[dict, list]:
    times, answers = [], []
    for prob in problems:
        start = time.perf_counter()
        answers.append(fn(prob))
        times.append((time.perf_counter() - start) * 1e3)
    return _stats(times), answers


def _osqp(prob):
    import osqp
    import scipy.sparse as sp

    n = prob.n_vars
    A = sp.vstack([prob.g_csc(), sp.identity(n, format="csc")], format="csc")
    l = np.concatenate([prob.h_l, prob.x_l])
    u = np.concatenate([prob.h_u, prob.x_u])
    from distrecon.engines.quiet import quiet_fds

    solver = osqp.OSQP()
    with quiet_fds():  # OSQP prints polishing notes from C
        solver.setup(P=sp.diags(prob.p_diag, format="csc"), q=prob.q, A=A, l=np.maximum(l, -1e30),
                     u=np.minimum(u, 1e30), eps_abs=1e-6, eps_rel=1e-6, polishing=True, verbose=False)
        res = solver.solve()
    return res.x[: 2 * prob.n_robots]


def _cvxopt(prob):
    """A Robotarium-style barrier certificate: cvxopt.solvers.qp on dense matrices, every
    two-sided row as two one-sided ones (Gx <= h)."""
    import cvxopt

    cvxopt.solvers.options["show_progress"] = False
    G = prob.g_dense()
    rows, rhs = [], []
    for sign, bound in ((-1.0, prob.h_l), (1.0, prob.h_u)):
        finite = np.isfinite(bound)
        rows.append(sign * G[finite])
        rhs.append(sign * bound[finite])
    n = prob.n_vars
    for sign, bound in ((-1.0, prob.x_l), (1.0, prob.x_u)):
        finite = np.isfinite(bound)
        rows.append(sign * np.eye(n)[finite])
        rhs.append(sign * bound[finite])
    Gi, hi = np.vstack(rows), np.concatenate(rhs)
    out = cvxopt.solvers.qp(cvxopt.matrix(np.diag(prob.p_diag + 1e-9)), cvxopt.matrix(prob.q),
                            cvxopt.matrix(Gi), cvxopt.matrix(hi))
    return np.array(out["x"]).reshape(-1)[: 2 * prob.n_robots]


def qp(sizes=(5, 20, 100, 500, 1000), ticks: int = 40, dense_max: int = 100, cvxopt_max: int = 500,
       nocull_max: int = 200) -> dict:
    """Assembly and solve times of the coordinator's QP, against OSQP and a CVXOPT certificate."""
    from distrecon.control.qp import Solver, solve

    out = {"machine": {"cpus": os.cpu_count()}, "ticks_per_size": ticks, "sizes": {}}
    for n in sizes:
        k = ticks if n <= 100 else max(8, ticks // 4)
        problems, assemble, tick, ctrl = _scene_problems(n, k)
        row = {"rows_p50": int(np.median([p.n_rows for p in problems])), "assembly": _stats(assemble),
               "coordinator_tick": _stats(tick), "pattern_reuse": {"setups": ctrl.solver.setups,
                                                                    "updates": ctrl.solver.updates}}
        ref = None
        sparse_stats, sparse = _time(lambda p: solve(p, dense=False).u, problems)
        row["piqp_sparse"] = sparse_stats
        reuse = Solver(dense=False)
        row["piqp_sparse_reused"] = _time(lambda p: solve(p, dense=False, solver=reuse).u, problems)[0]
        ref = sparse
        if n <= dense_max:
            row["piqp_dense"] = _time(lambda p: solve(p, dense=True).u, problems)[0]
        try:
            row["osqp"], osqp_u = _time(_osqp, problems)
            row["osqp"]["max_diff_to_piqp"] = float(max(np.abs(a - b.reshape(-1)).max() for a, b in zip(osqp_u, ref)))
        except ImportError:
            row["osqp"] = "not installed (pip install '.[bench]')"
        if n <= cvxopt_max:
            try:
                row["cvxopt_certificate"], cvx_u = _time(_cvxopt, problems[: max(4, k // 4)])
            except ImportError:
                row["cvxopt_certificate"] = "not installed (pip install '.[bench]')"
        if n <= nocull_max:
            nocull, _, nocull_tick, _ = _scene_problems(n, max(4, k // 4), cull=False)
            row["no_culling"] = {"rows_p50": int(np.median([p.n_rows for p in nocull])),
                                 "piqp_sparse": _time(lambda p: solve(p, dense=False).u, nocull)[0],
                                 "coordinator_tick": _stats(nocull_tick)}
        for other in ("osqp", "cvxopt_certificate", "piqp_dense"):
            if isinstance(row.get(other), dict):
                row[f"ratio_{other}_to_piqp_sparse"] = row[other]["p50_ms"] / row["piqp_sparse"]["p50_ms"]
        out["sizes"][f"N={n}"] = row
        log.info("bench qp: N = %d done", n)
    return out


def messages(sizes=(5, 20, 100, 500), rounds: int = 200) -> dict:
    """What a tick of N robots' states costs on the auxiliary layer: N RobotState messages, or
    one batched message carrying all N, from this process to a subscriber process and back
    (the echo answers once a tick is complete); encode + publish + deliver + decode, per tick."""
    port = free_port()
    run = f"benchmsg-{os.getpid()}"
    out = {"machine": {"cpus": os.cpu_count()}, "rounds": rounds, "sizes": {}}
    with ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)), run) as bus:
        done = threading.Event()
        ready = threading.Event()
        bus.subscribe("echo/done", lambda key, data: done.set())
        bus.watch("alive/echo", lambda key, alive: alive and ready.set())
        child = subprocess.Popen([sys.executable, "-m", "distrecon.studies.peers", "echo", f"tcp/127.0.0.1:{port}", run],
                                 start_new_session=True)
        try:
            if not ready.wait(30):
                raise RuntimeError("the echo process did not come up")
            for n in sizes:
                ids = [f"r{i + 1}" for i in range(n)]
                row = {}
                for mode in ("per_robot", "batched"):
                    times = []
                    for k in range(rounds + 10):
                        done.clear()
                        start = time.perf_counter()
                        states = [schemas.robot_state(rid, k, 0.05 * k, [1.0, 2.0, 0.3], [0.1, 0.0, 0.0]) for rid in ids]
                        if mode == "per_robot":
                            for rid, msg in zip(ids, states):
                                bus.publish(f"bench/{n}/{rid}", schemas.encode(msg))
                        else:
                            bus.publish(f"bench/{n}/team", msgpack.packb({"states": states}, use_bin_type=True))
                        if not done.wait(10):
                            raise RuntimeError("no echo")
                        if k >= 10:
                            times.append(time.perf_counter() - start)
                    row[mode] = _stats(np.array(times) * 1e3)
                row["ratio_per_robot_to_batched"] = row["per_robot"]["p50_ms"] / row["batched"]["p50_ms"]
                out["sizes"][f"N={n}"] = row
        finally:
            child.terminate()
            child.wait(10)
    return out


def plot_qp(result: dict, path: Path) -> Path:
    """The cost of the coordinator's QP against the team size, log-log, one line per solver."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = result["sizes"]
    ns = [int(k.split("=")[1]) for k in sizes]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (("coordinator_tick", "coordinator tick (assembly + PIQP sparse, reused setup)"),
                       ("piqp_sparse", "PIQP sparse (fresh setup)"), ("piqp_dense", "PIQP dense"),
                       ("osqp", "OSQP"), ("cvxopt_certificate", "CVXOPT certificate")):
        xs = [n for n, r in zip(ns, sizes.values()) if isinstance(r.get(key), dict)]
        ys = [r[key]["p50_ms"] for r in sizes.values() if isinstance(r.get(key), dict)]
        if xs:
            ax.loglog(xs, ys, "o-", label=label)
    nc = [(n, r["no_culling"]["piqp_sparse"]["p50_ms"]) for n, r in zip(ns, sizes.values()) if "no_culling" in r]
    if nc:
        ax.loglog(*zip(*nc), "x--", label="PIQP sparse, no pair culling")
    ax.axhline(50, color="k", lw=0.6, ls=":")
    ax.text(ns[0], 55, "one tick at 20 Hz", fontsize=7)
    ax.set(xlabel="robots", ylabel="p50 time (ms)", title="The joint QP against team size")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
