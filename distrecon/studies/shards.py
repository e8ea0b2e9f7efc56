"""`distrecon bench shards`: the joint QP cut into M sub-team problems (control/shards.py) on
patrol scenes of `world.generate.patrol_world(N)`, against the joint QP on the same ticks.

Each cell (N, M) is a closed loop of `ticks` control ticks on the kinematic engine: the
coordinator's Controller makes the tick's rows (its scheduler, Verlet list and row builders,
unchanged; taken where it hands them to its QPAssembler, `_Recorder`) and solves the joint
QP; the rows are cut into the M shards' problems, each built
by its own QPAssembler and solved by its own PIQP Solver (setups kept between ticks, as a
shard process would keep them), one after another in this process, so a shard's figure holds
on any host; the team then moves with the *sharded* commands. Per cell:

* shard_tick_ms: one shard's measured path, cut + assemble + solve, over every (shard, tick);
  `shard_cut_ms` is the cut of the shard's rows out of the joint rows, which stands in for a
  shard process building its own rows. `shard_build_rows_ms` times that building apart (the
  row builders on the shard's robots and the neighbours within the cull distance of its box:
  safety, obstacle, speed, wheel and wall rows; the rows are built and counted, not solved),
  and `shard_tick_with_own_rows_ms` is build + assemble + solve: the whole per-shard path but
  the schedule. `joint_rows_ms` is what the Controller spends on the whole team's schedule and
  rows (`assemble_ms`); `shard_tick_with_rows_estimate_ms` adds the shard's fraction of it (by
  rows) to the assemble + solve: an estimate, named so.
* rows_cut: pair rows coupling two shards (each kept as two shares), by kind too, and the
  shares met with equality (binding) by kind, summed over shards and ticks: where the cut
  costs deviation.
* deviation: the project's control deviation (mean over robots of ||u - u_nom||, m/s) of the
  sharded and the joint commands on the same ticks and states, and the QP's cost
  sum ||u - u_nom||^2; in percent above the joint; the boundary robots' (those with a shared
  row) apart from the interior's.
* safety: the joint problem's hard rows evaluated at the sharded commands (violations past
  1e-6 relative), and the least distance between robot centres over the loop against R_s.

End to end (`end_to_end`, `bench shards --up WORLD:M,...`): the shipped world run through `up
--shards M` in lockstep (every shard a process of its own, over Zenoh on loopback), for
`seconds` of simulated time: its wall time from ready to the run's end, the CPU seconds of
each process (their node statuses' cpu_s, and without their start-up, cpu_start_s), each
shard's tick compute p50 / p99 (its node status), and safety from the trace (the least pair
distance against R_s, safety_ok), with the run's exit code and outcome.
"""

from __future__ import annotations

import json
import math
import time
import tomllib

import numpy as np
from scipy.spatial import cKDTree

from distrecon.control import rows as R
from distrecon.control import shards as S
from distrecon.control import unicycle
from distrecon.control.qp import KINDS, QPAssembler, Solver, solve
from distrecon.stats import p50_p99_ms
from distrecon.world.generate import patrol_world, to_toml

SIZES = (100, 1000, 5000, 10000)
SHARDS = (1, 2, 4, 8, 16, 64)
MIN_PER_SHARD = 20  # robots: cells with N / M below this are not run
MAX_ROBOTS = 20000  # the generator's spanning tree takes N^2 / 2 distances: 1.6 GB at 20,000
MAX_TICKS = 10000
ROW_TOL = 1e-6  # relative: a hard row met to the solver's tolerance
PAIR_KINDS = ("safety", "reconnect", "hold")  # the kinds of pair rows: a single-robot row of one is a share
PAIR_CODES = np.array([KINDS.index(k) for k in PAIR_KINDS])
TARGETS = ({"cell": "N=1000 M=8", "figure": "shard_tick_ms.p50_ms", "target": "<= 10"},
           {"cell": "N=1000 M=8", "figure": "deviation.mean_control_deviation_vs_joint_percent", "target": "<= 5"},
           {"cell": "N=10000 M=64", "figure": "shard_tick_ms.p50_ms", "target": "<= 15"},
           {"cell": "every cell", "figure": "safety.min_pair_distance_m", "target": ">= R_s (0 violations)"})


def default_ticks(n: int) -> int:
    """Ticks per cell: 20 up to 1,000 robots, fewer above (the joint QP is ~0.4 s a tick at
    5,000 robots on this 2-core host, ~1 s at 10,000)."""
    return max(3, min(20, 20000 // n))


class _Recorder(QPAssembler):
    """The Controller's assembler, keeping the rows of the last tick (what the shards cut)."""

    last: tuple | None = None

    def build(self, u_nom, rows, x_l, x_u, slack_weight):
        self.last = (np.array(u_nom, dtype=float), list(rows), np.array(x_l, dtype=float),
                     np.array(x_u, dtype=float), slack_weight)
        return super().build(u_nom, rows, x_l, x_u, slack_weight)


SPACING = 2.2  # m: the generator's default grid of homes


def _world(n: int, spacing: float = SPACING):
    from distrecon.world.load import parse_world

    data = patrol_world(n, seed=1, spacing=spacing)
    return parse_world(tomllib.loads(to_toml(data)), source=f"patrol_world({n}, seed=1, spacing={spacing})")


def _hard_violations(problem, u: np.ndarray) -> int:
    """Hard rows (and variable bounds) of the joint problem that u (N, 2) breaks."""
    nu = 2 * problem.n_robots
    z = np.concatenate([u.reshape(-1), np.zeros(problem.n_slack)])
    gz = np.bincount(problem.g_row, weights=problem.g_val * z[problem.g_col], minlength=problem.n_rows)
    hard = problem.slack_of_row < 0
    lo, hi = problem.h_l[hard], problem.h_u[hard]
    tol_lo = ROW_TOL * (1.0 + np.abs(np.where(np.isfinite(lo), lo, 0.0)))
    tol_hi = ROW_TOL * (1.0 + np.abs(np.where(np.isfinite(hi), hi, 0.0)))
    bad = int(((gz[hard] < lo - tol_lo) | (gz[hard] > hi + tol_hi)).sum())
    x = z[:nu]
    bad += int(((x < problem.x_l[:nu] - ROW_TOL) | (x > problem.x_u[:nu] + ROW_TOL)).sum())
    return bad


def _own_rows(geo, a_team: np.ndarray, box: np.ndarray, robots: np.ndarray, p: np.ndarray, poses: np.ndarray) -> int:
    """What a shard process would spend building the rows of its robots (the same row builders
    as the Controller, `control/rows.py`): the neighbours within the cull distance of its box,
    a KD-tree over its robots and them, safety rows on the pairs with one of its robots,
    obstacles, the speed polygon, wheels and walls of its robots. The schedule's rows
    (reconnection, hold) are left out: they are few and come from the one scheduler. Returns
    the rows built (they are timed, not solved: the shard solves the rows cut from the joint
    tick, so that its problem is the joint's exactly)."""
    from distrecon.control import barriers

    cull = geo.cull_pairs
    near = ((p >= box[:, 0] - cull) & (p <= box[:, 1] + cull)).all(axis=1)
    mine = np.zeros(len(p), bool)
    mine[robots] = True
    halo = np.flatnonzero(near | mine)
    q = p[halo]
    pairs = cKDTree(q).query_pairs(cull, output_type="ndarray").astype(np.int64).reshape(-1, 2)
    pairs = pairs[mine[halo[pairs[:, 0]]] | mine[halo[pairs[:, 1]]]]
    d = barriers.pair_offsets(q, pairs)
    built = R.safety_rows(geo, pairs, d, barriers.safety_h(q, pairs, geo.r_safe, d))
    a = a_team[robots]
    built += R.obstacle_rows(geo, p[robots]) + R.speed_rows(geo, a) + R.wheel_rows(geo, poses[robots])
    built += R.bounds(geo, p[robots], a)[2]
    return sum(len(r) for r in built)


def _min_pair(xy: np.ndarray) -> float:
    d, _ = cKDTree(xy).query(xy, k=2)
    return float(d[:, 1].min())


def cell(world, m: int, ticks: int, band: float = S.BAND, split: str = "half") -> dict:
    """One (N, M) cell: `ticks` closed-loop ticks of `world` driven by the sharded commands,
    rows across the cut split by `split` (control.shards.cut_share)."""
    from distrecon.control.controller import Controller
    from distrecon.control.patrol import team_routes, team_step
    from distrecon.engines.kinematic import KinematicWorld

    ctrl = Controller(world)
    ctrl.assembler = rec = _Recorder()
    sim = KinematicWorld(world)
    routes = team_routes(world.robots, world.patrol)
    dt, n, uc = world.control.dt, world.n, world.unicycle
    dense_max = world.control.dense_max_robots
    geo = R.Geometry.from_world(world)  # what the rows derive from the world, as the Controller's
    a_team = np.array([r.speed_limit for r in world.robots])  # (N,) m/s
    assemblers = [QPAssembler() for _ in range(m)]
    solvers: list[Solver | None] = [None] * m
    part = None
    cut_ms, asm_ms, solve_ms, tick_ms, est_ms, slowest = [], [], [], [], [], []
    joint_rows_ms, joint_solve_ms = [], []
    slack_j, slack_s, own_rows, own_ms, full_ms = [], [], [], [], []
    binding_shares: dict[str, int] = {}  # kind -> shares met with equality, summed over shards and ticks
    cut_kinds: dict[str, int] = {}  # kind -> rows cut, summed over ticks
    dev_j, dev_s, cost_j, cost_s, boundary_diff, interior_diff = [], [], [], [], [], []
    rows_cut, rows_total, shard_rows, moved, failures, violations, joint_fail = [], [], [], 0, 0, 0, 0
    min_pair = _min_pair(sim.poses[:, :2])
    for k in range(ticks):
        t = k * dt
        p = unicycle.control_points(sim.poses, ctrl.l_robot)
        u_nom, _ = team_step(routes, p)
        step = ctrl.step(t, sim.poses, u_nom)
        joint_rows_ms.append(step.assemble_ms)
        joint_solve_ms.append(step.solve_ms)
        joint_fail += int(step.fallback)
        u_joint = step.u
        nom, rows, x_l, x_u, w = rec.last
        new = S.partition(p, m, band=band, t=t) if part is None else S.update(part, p, t)
        if part is not None:
            moved += int((new.owner != part.owner).sum())
        part = new
        total = sum(len(r) for r in rows)
        rows_total.append(total)
        rows_cut.append(S.cut_rows(rows, part.owner))
        for r in rows:
            if len(r) and r.kind in PAIR_KINDS:
                cut_kinds[r.kind] = cut_kinds.get(r.kind, 0) + S.cut_rows([r], part.owner)
        u = np.zeros((n, 2))
        boundary = np.zeros(n, bool)
        this_tick = []
        slack_here = 0.0
        for s in range(m):
            start = time.perf_counter()
            sp = S.shard_problem(nom, rows, x_l, x_u, part.owner, s, split)
            mid = time.perf_counter()
            prob = assemblers[s].build(sp.u_nom, sp.rows, sp.x_l, sp.x_u, w)
            built = time.perf_counter()
            dense = len(sp.robots) <= dense_max
            if solvers[s] is None or solvers[s].dense != dense:
                solvers[s] = Solver(dense)
            sol = solve(prob, dense=dense, solver=solvers[s])
            end = time.perf_counter()
            own_start = time.perf_counter()
            own_rows.append(_own_rows(geo, a_team, part.boxes[s], sp.robots, p, sim.poses))
            own_ms.append((time.perf_counter() - own_start) * 1e3)
            full_ms.append(own_ms[-1] + (end - mid) * 1e3)
            if sol.ok:
                u[sp.robots] = sol.u
                slack_here += float(sol.slack[~prob.recovery_mask()].sum())
                shares = (prob.row_robots[:, 1] < 0) & np.isin(prob.row_code, PAIR_CODES)
                for code, count in zip(*np.unique(prob.row_code[shares & sol.binding], return_counts=True)):
                    binding_shares[KINDS[code]] = binding_shares.get(KINDS[code], 0) + int(count)
            else:
                failures += 1  # its robots brake (zero velocity), as the controller's fallback does
            for r in sp.rows:
                if r.j.size and r.j.max() < 0 and r.kind in ("safety", "reconnect", "hold"):
                    boundary[sp.robots[r.i]] = True  # a share: its robot is on the cut
            cut_ms.append((mid - start) * 1e3)
            asm_ms.append((built - mid) * 1e3)
            solve_ms.append((end - built) * 1e3)
            tick_ms.append((end - start) * 1e3)
            this_tick.append(tick_ms[-1])
            rows_here = sum(len(r) for r in sp.rows)
            shard_rows.append(rows_here)
            est_ms.append((end - mid) * 1e3 + step.assemble_ms * rows_here / max(total, 1))
        slowest.append(max(this_tick))
        slack_j.append(step.slack_total)
        slack_s.append(slack_here)
        violations += _hard_violations(ctrl.last_problem, u)
        dj, ds = np.linalg.norm(u_joint - nom, axis=1), np.linalg.norm(u - nom, axis=1)
        dev_j.append(float(dj.mean()))
        dev_s.append(float(ds.mean()))
        cost_j.append(float((dj**2).sum()))
        cost_s.append(float((ds**2).sum()))
        diff = np.linalg.norm(u - u_joint, axis=1)
        boundary_diff.extend(diff[boundary].tolist())
        interior_diff.extend(diff[~boundary].tolist())
        commands = unicycle.to_unicycle(u, sim.poses[:, 2], uc.projection, uc.track_width, uc.wheel_speed_limit)
        sim.step(commands, dt)
        min_pair = min(min_pair, _min_pair(sim.poses[:, :2]))

    def pct(a, b):
        return None if b <= 0 else 100.0 * (a - b) / b

    def stats(v):
        return {**p50_p99_ms(v, scale=1.0), "samples": len(v)}

    mean_j, mean_s = float(np.mean(dev_j)), float(np.mean(dev_s))
    counts = part.counts()
    r_s = world.safety.radius
    return {
        "robots_per_shard": {"min": int(counts.min()), "max": int(counts.max())},
        "ticks": ticks,
        "shard_tick_ms": stats(tick_ms),
        "slowest_shard_tick_ms": stats(slowest),
        "shard_cut_ms": stats(cut_ms),
        "shard_assemble_ms": stats(asm_ms),
        "shard_solve_ms": stats(solve_ms),
        "shard_tick_with_rows_estimate_ms": stats(est_ms),
        "shard_build_rows_ms": stats(own_ms),
        "shard_tick_with_own_rows_ms": stats(full_ms),
        "shard_own_rows_p50": int(np.median(own_rows)),
        "joint_rows_ms": stats(joint_rows_ms),
        "joint_solve_ms": stats(joint_solve_ms),
        "rows_joint_p50": int(np.median(rows_total)),
        "rows_per_shard_p50": int(np.median(shard_rows)),
        "rows_cut_p50": int(np.median(rows_cut)),
        "rows_cut_percent": 100.0 * float(np.median(rows_cut)) / max(float(np.median(rows_total)), 1.0),
        "rows_cut_by_kind": cut_kinds,
        "binding_shares_by_kind": binding_shares,
        "robots_changing_shard": moved,
        "shard_solve_failures": failures,
        "joint_fallback_ticks": joint_fail,
        "deviation": {
            "mean_control_deviation_joint": mean_j, "mean_control_deviation_sharded": mean_s,
            "mean_control_deviation_vs_joint_percent": pct(mean_s, mean_j),
            "qp_cost_vs_joint_percent": pct(float(np.sum(cost_s)), float(np.sum(cost_j))),
            "boundary_robots_mean_command_difference": float(np.mean(boundary_diff)) if boundary_diff else 0.0,
            "interior_robots_mean_command_difference": float(np.mean(interior_diff)) if interior_diff else 0.0,
            "boundary_robot_ticks": len(boundary_diff),
            # reconnection and hold slack (row units, summed over the ticks): a deviation bought with
            # slack is a demand not met
            "slack_joint": float(np.sum(slack_j)), "slack_sharded": float(np.sum(slack_s))},
        "safety": {"joint_hard_rows_broken_by_sharded_commands": violations,
                   "min_pair_distance_m": min_pair, "safety_radius_m": r_s,
                   "ok": bool(violations == 0 and min_pair >= r_s - 1e-6 and failures == 0)},
    }


def bench(sizes=SIZES, shards=SHARDS, ticks: int | None = None, band: float = S.BAND, splits=("half",),
          spacing: float = SPACING, progress=None) -> dict:
    """Every cell (N, M) with N / M >= MIN_PER_SHARD, once per split of the rows across the cut
    (`control.shards.SPLITS`; cells keyed "N=... M=..." for "half", "N=... M=... nominal"
    otherwise); `ticks` per cell (None: `default_ticks`); spacing: the grid of homes (m; below
    the default the robots' patrol triangles, 0.6 m in radius, come closer: a crowded scene).
    progress(key, cell) is called after each cell."""
    out = {"machine": {"cpus": __import__("os").cpu_count()},
           "scene": f"world.generate.patrol_world(N, seed=1, spacing={spacing}): unicycles on a jittered {spacing} m "
                    "grid of homes, each patrolling a 0.6 m triangle around its home, kinematic engine",
           "method": __doc__.split("\n\n", 1)[1].strip(), "band_m": band, "splits": list(splits), "cells": {}, "skipped": {},
           "targets": [{**t, "cell": t["cell"] if split == "half" or t["cell"] == "every cell" else f"{t['cell']} {split}"}
                       for split in splits for t in TARGETS if split == splits[0] or t["cell"] != "every cell"]}
    for n in sizes:
        world = None
        for m in shards:
            key = f"N={n} M={m}"
            if n / m < MIN_PER_SHARD:
                out["skipped"][key] = f"N / M = {n / m:.1f} < {MIN_PER_SHARD} robots per shard"
                continue
            world = world or _world(n, spacing)
            k = ticks or default_ticks(n)
            for split in splits if m > 1 else ("half",):  # one shard: nothing to split
                name = key if split == "half" else f"{key} {split}"
                start = time.perf_counter()
                c = out["cells"][name] = cell(world, m, k, band, split)
                c["split"], c["wall_s"] = split, time.perf_counter() - start
                if progress:
                    progress(name, c)
    for t in out["targets"]:
        t.update(_verdict(out["cells"], t))
    return out


def _verdict(cells: dict, target: dict) -> dict:
    if target["cell"] == "every cell":
        if not cells:
            return {"measured": None, "met": None}
        worst = min(c["safety"]["min_pair_distance_m"] - c["safety"]["safety_radius_m"] for c in cells.values())
        return {"measured": {"cells_unsafe": sum(not c["safety"]["ok"] for c in cells.values()),
                             "least_margin_m": worst},
                "met": all(c["safety"]["ok"] for c in cells.values())}
    c = cells.get(target["cell"])
    if c is None:
        return {"measured": None, "met": None}
    value = c
    for part in target["figure"].split("."):
        value = value[part]
    bound = float(target["target"].split()[1])
    return {"measured": value, "met": None if value is None or not math.isfinite(value) else value <= bound}


UP_SECONDS = 2.0  # s simulated by an end-to-end cell (40 ticks of scale1000; as bench loop's lock1000)


def parse_up(text: str) -> tuple[str, list[int]]:
    """'WORLD:M1,M2,...' (WORLD a shipped world's name or a path) -> (WORLD, [M1, ...]);
    ValueError in one line for anything else (the counts are checked against the world by
    `launch.run.check_sharded`)."""
    world, sep, counts = str(text).rpartition(":")
    parts = counts.split(",")
    if not (sep and world and all(c.strip().isdigit() for c in parts)):
        raise ValueError(f"--up must be WORLD:M (or WORLD:M1,M2,...), e.g. scale100:2, got {text!r}")
    return world, [int(c) for c in parts]


def end_to_end(world_path, shards, out_dir, seconds: float = UP_SECONDS, progress=None) -> dict:
    """`up WORLD --shards M` in lockstep for each M of `shards` (a shipped world's path; each
    M checked first, `launch.run.check_sharded`), `seconds` simulated, runs in out_dir/up-M.
    Returns {"world", "seconds", "cells": {"M=...": cell}, "target": safety in every run (and
    each run complete)}; progress(key, cell) after each."""
    from pathlib import Path

    from distrecon.launch.run import check_sharded
    from distrecon.launch.up import Up
    from distrecon.world.load import load_world

    overrides = {"duration": seconds}
    world = load_world(world_path, overrides=overrides)
    for m in shards:
        check_sharded(world, m)  # every cell's M before the first runs
    out = {"world": world.name, "robots": world.n, "seconds": seconds, "clock": "lockstep", "cells": {}}
    for m in shards:
        run_dir = Path(out_dir) / f"up-{m}"
        code = Up(world, str(world_path), run_dir, "lockstep", overrides, progress=False, report=False,
                  shards=m).run()
        metrics = json.loads((run_dir / "metrics.json").read_text())
        key = f"M={m}"
        c = out["cells"][key] = up_cell(metrics, m, code)
        if progress:
            progress(key, c)
    cells = out["cells"].values()
    least = [c["safety"]["min_pair_distance_m"] for c in cells if c["safety"]["min_pair_distance_m"] is not None]
    out["target"] = {"figure": "safety.min_pair_distance_m", "target": ">= R_s (0 violations) in every run",
                     "measured": min(least, default=None),
                     "met": all(c["safety"]["ok"] and c["run_complete"] for c in cells)}
    return out


def up_cell(metrics: dict, m: int, exit_code: int) -> dict:
    """An end-to-end cell's figures from its run's metrics.json (`m` shards, `up`'s exit code)."""
    from distrecon.protocol import processes

    nodes = metrics["nodes"]
    run = metrics.get("run", {})
    cpu = {name: node.get("cpu_s") for name, node in sorted(nodes.items())}
    after = {name: (None if node.get("cpu_s") is None or node.get("cpu_start_s") is None
                    else node["cpu_s"] - node["cpu_start_s"]) for name, node in sorted(nodes.items())}
    shards = {name: {"ticks": nodes.get(name, {}).get("ticks"),
                     "tick_compute_ms_p50": nodes.get(name, {}).get("tick_compute_ms_p50"),
                     "tick_compute_ms_p99": nodes.get(name, {}).get("tick_compute_ms_p99"),
                     "cpu_s": cpu.get(name)} for name in processes.coordinator_names(m)}
    wall = run.get("wall_s")
    return {"shards": m, "exit_code": exit_code, "stopped_by": run.get("stopped_by"),
            "run_complete": metrics.get("run_complete"), "sim_seconds": metrics.get("duration_s"),
            "wall_s": wall, "sim_per_wall": metrics["duration_s"] / wall if wall else None,
            "cpu_s": cpu, "cpu_after_start_s": after,
            "cpu_total_s": sum(c for c in cpu.values() if c is not None),
            "coordinators": shards, "qp": {k: metrics["qp"].get(k) for k in ("p50_ms", "p99_ms", "fallbacks")},
            "safety": {"min_pair_distance_m": metrics.get("min_pair_distance"),
                       "safety_radius_m": metrics.get("safety_radius"), "ok": metrics.get("safety_ok")},
            "mean_control_deviation": metrics.get("mean_control_deviation"),
            "restarts": run.get("restarts", {})}
