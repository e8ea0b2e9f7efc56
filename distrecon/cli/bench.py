"""`distrecon bench`: benchmarks that print JSON (studies.bench)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from distrecon.cli import args as a
from distrecon.errors import UsageError

QP_SIZES = [5, 20, 100, 500, 1000]  # bench qp's and messages' default team sizes
UP_CELL = "scale1000:4"  # bench shards --up: the end-to-end cell, up scale1000 --shards 4


def cmd_bench(args) -> int:
    from distrecon.studies import bench

    if args.what == "loop":
        cells = bench.DEFAULT_CELLS if args.cells is None else _known("cells", args.cells, bench.CELLS)
        result = bench.loop(seconds=args.seconds or 20.0, cells=cells)
    elif args.what == "sim":
        result = bench.sim(seconds=args.seconds or 10.0)
    elif args.what == "faults":
        from distrecon.studies import fault_matrix

        args.worlds = _known("worlds", args.worlds, fault_matrix.MATRIX_WORLDS)
        args.faults = _known("faults", args.faults, fault_matrix.FAULTS)

        def progress(world, fault, cell):
            if "skipped" in cell:
                print(f"{world} x {fault}: skipped ({cell['skipped']})", file=sys.stderr)
                return
            print(f"{world} x {fault}: exit {cell['exit_code']}, min pair {cell['min_pair_distance_m']:.3f} m, "
                  f"windows {cell['windows_satisfied']}/{cell['windows_judged']}, fallbacks "
                  f"{cell['fallback_percent']:.1f}%", file=sys.stderr)

        result = fault_matrix.matrix(args.worlds, args.faults, seconds=args.seconds, progress=progress)
    elif args.what == "local":
        from distrecon.studies import local_layer

        worlds = _known("worlds", args.worlds, local_layer.WORLDS)
        faults = _known("faults", args.faults, local_layer.FAULTS)
        clocks = _known("clocks", args.clocks, ("lockstep", "realtime"))

        def progress(key, c):
            if "skipped" in c:
                print(f"{key}: skipped ({c['skipped']})", file=sys.stderr)
                return
            print(f"{key}: exit {c['exit_code']}, min pair {c['min_pair_distance_m']:.3f} m, stood still "
                  f"{c['stood_still_s']:.1f} s, local {c['time_local_s']:.1f} s, windows "
                  f"{c['windows_satisfied']}/{c['windows_judged']}", file=sys.stderr)

        result = local_layer.matrix(worlds, faults, clocks, seconds=args.seconds, progress=progress)
    elif args.what == "latency":
        from distrecon.studies import fault_matrix

        result = fault_matrix.latency_sweep(args.latencies, seconds=args.seconds)
    elif args.what == "qp":
        if args.plot:  # drawn after the benchmark: a path that cannot take it is refused before
            a.output_dir(Path(args.plot).parent, flag=f"--plot {args.plot}: its directory")
        result = bench.qp(sizes=args.sizes or QP_SIZES)
    elif args.what == "shards":
        result = _shards(args)
    elif args.what == "ros2":  # the bridge's round trip to its robot, rmw_zenoh against dds
        from distrecon.bridges.ros2 import roundtrip

        result = roundtrip.measure(a.world_file("lab3"), seconds=args.seconds or 10.0)
    else:  # messages
        result = bench.messages(sizes=[n for n in args.sizes or QP_SIZES if n <= 500])
    print(json.dumps(result, indent=2), flush=True)  # the numbers first: a figure that fails cannot lose them
    if args.what == "qp" and args.plot:
        bench.plot_qp(result, Path(args.plot))
    return 0


def _shards(args) -> dict:
    """`bench shards`: the input checked before any work (one line, exit 2), progress on stderr.
    --up: the end-to-end cells too (only they without --sizes or --shards)."""
    from distrecon.studies import shards

    up = _up_cells(args) if args.up is not None else None
    result = _shard_table(args) if up is None or args.sizes or args.shards else {}
    if up is not None:
        import tempfile

        def progress(key, c):
            print(f"up {up[0].name} --shards {c['shards']}: exit {c['exit_code']}, wall {c['wall_s'] or 0:.1f} s for "
                  f"{c['sim_seconds']:.1f} sim s, CPU {c['cpu_total_s']:.1f} s, min pair "
                  f"{c['safety']['min_pair_distance_m']:.3f} m", file=sys.stderr, flush=True)

        with tempfile.TemporaryDirectory(prefix="bench-shards-") as tmp:
            result["up"] = shards.end_to_end(up[1], up[2], tmp, seconds=up[3], progress=progress)
    return result


def _up_cells(args):
    """--up WORLD:M,... and --seconds checked against the world: (world, its path, the Ms, s)."""
    from distrecon.launch.run import check_sharded
    from distrecon.studies import shards
    from distrecon.world import shipped
    from distrecon.world.load import load_world

    try:
        name, counts = shards.parse_up(args.up)
    except ValueError as exc:
        raise UsageError(f"bench shards: {exc}") from None
    seconds = shards.UP_SECONDS if args.seconds is None else args.seconds
    if not 0 < seconds <= 3600:
        raise UsageError(f"bench shards: --seconds (simulated by each --up run) must be above 0 and at most 3600, "
                         f"got {args.seconds}")
    path = a.world_file(name)
    shipped.world_path(path)  # a missing file: one line naming the shipped worlds
    world = load_world(path, overrides={"duration": seconds})
    for m in counts:
        check_sharded(world, m)
    return world, path, counts, seconds


def _shard_table(args) -> dict:
    """The per-shard table (shards.bench) of --sizes x --shards."""
    from distrecon.control import shards as S
    from distrecon.studies import shards

    sizes, counts = args.sizes or list(shards.SIZES), args.shards or list(shards.SHARDS)
    if min(sizes) < 2 or max(sizes) > shards.MAX_ROBOTS:
        raise UsageError(f"bench shards: --sizes must be 2 to {shards.MAX_ROBOTS} robots, got "
                         f"{min(sizes) if min(sizes) < 2 else max(sizes)}")
    if min(counts) < 1:
        raise UsageError(f"bench shards: --shards must be at least 1, got {min(counts)}")
    if max(counts) > max(sizes):
        raise UsageError(f"bench shards: --shards {max(counts)} is more than the robots of every size "
                         f"(largest --sizes {max(sizes)})")
    if args.ticks is not None and not 1 <= args.ticks <= shards.MAX_TICKS:
        raise UsageError(f"bench shards: --ticks must be 1 to {shards.MAX_TICKS}, got {args.ticks}")
    if not any(n / m >= shards.MIN_PER_SHARD for n in sizes for m in counts):
        raise UsageError(f"bench shards: no cell to measure: every --sizes / --shards gives fewer than "
                         f"{shards.MIN_PER_SHARD} robots per shard")

    def progress(key, c):
        print(f"{key}: shard tick p50 {c['shard_tick_ms']['p50_ms']:.2f} ms, p99 {c['shard_tick_ms']['p99_ms']:.2f} "
              f"ms, rows cut {c['rows_cut_p50']}, deviation vs joint "
              f"{c['deviation']['mean_control_deviation_vs_joint_percent'] or 0:+.1f}%, min pair "
              f"{c['safety']['min_pair_distance_m']:.3f} m ({c['ticks']} ticks, {c['wall_s']:.1f} s)",
              file=sys.stderr, flush=True)

    splits = _known("splits", args.split, S.SPLITS) if args.split else ["half"]
    spacing = shards.SPACING if args.spacing is None else args.spacing
    if not 1.0 <= spacing <= 100.0:  # below 1 m the generated starts may be closer than R_s
        raise UsageError(f"bench shards: --spacing must be 1 to 100 m, got {spacing}")
    return shards.bench(sizes=sizes, shards=counts, ticks=args.ticks, splits=splits, spacing=spacing,
                        progress=progress)


def _known(what: str, given, known) -> list[str]:
    """`given` (None: every one of `known`), refused with the known names if any is not one."""
    if given is None:
        return list(known)
    bad = [x for x in given if x not in known]
    if bad:
        raise UsageError(f"bench: unknown {what} {', '.join(bad)} (known: {', '.join(known)})")
    return list(given)


def add(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks that print JSON")
    from distrecon.studies.fault_matrix import FAULTS, MATRIX_WORLDS
    from distrecon.studies.local_layer import FAULTS as LOCAL_FAULTS
    from distrecon.studies.local_layer import WORLDS as LOCAL_WORLDS

    p.add_argument("what", choices=("loop", "sim", "qp", "messages", "faults", "latency", "local", "shards", "ros2"),
                   help="loop: control-loop latency and lockstep speed; sim: PyBullet real-time factor; "
                        "qp: the coordinator's QP against OSQP and CVXOPT (pip install '.[bench]'); "
                        "messages: per-robot against batched messages; faults: the realtime fault matrix "
                        "(worlds x fault files, one run each); latency: the largest aux latency at which patrol5 "
                        "keeps its guarantee; local: the local safety layer against central-only "
                        "(worlds x faults x clocks, the coordinator lost for 10 s among the faults); shards: the "
                        "joint QP cut into M sub-team problems against the joint QP (per-shard tick, rows cut, "
                        "deviation, safety); ros2: a ROS 2 bridge's round trip to its robot (command -> "
                        "odometry), rmw_zenoh against dds, interleaved (the `dds` extra)")
    p.add_argument("--sizes", type=a.csv(int), help="team sizes (default qp: 5,20,100,500,1000; shards: "
                   "100,1000,5000,10000)")
    p.add_argument("--shards", type=a.csv(int), help="shards: sub-team counts M (default 1,2,4,8,16,64; a cell "
                   "runs only where N / M >= 20)")
    p.add_argument("--split", type=a.csv(str), help="shards: how a row across the cut is split, half (each "
                   "side keeps half the bound, default), nominal (around the nominal velocities), or both: half,nominal")
    p.add_argument("--spacing", type=float, help="shards: the patrol scene's grid of homes, m (default 2.2, the "
                   "generator's; 1.2 is a crowded scene where the robots' triangles come close)")
    p.add_argument("--ticks", type=int, help="shards: control ticks per cell (default 20 up to 1,000 robots, "
                   "fewer above: 20000 / N, at least 3)")
    p.add_argument("--up", nargs="?", const=UP_CELL, metavar="WORLD:M,...",
                   help=f"shards: also run WORLD through `up --shards M` in lockstep for each M (default {UP_CELL}), "
                        "--seconds simulated (default 2): wall time, CPU per process, each shard's tick, safety; "
                        "without --sizes or --shards only these runs")
    p.add_argument("--plot", metavar="PNG", help="qp: also draw the times against team size")
    from distrecon.studies.bench import CELLS, DEFAULT_CELLS

    p.add_argument("--cells", type=a.csv(str), help=f"loop: the cells to run, of {','.join(CELLS)} (default all "
                   f"but {','.join(c for c in CELLS if c not in DEFAULT_CELLS)}: lockstep scale1000 through up)")
    p.add_argument("--seconds", type=float, help="seconds per run (default: loop 20, sim 10, faults and latency "
                   "the world's duration, shards --up 2 simulated); ros2: the total, split over its rounds and styles (default 10: "
                   "2 rounds x 2 styles of 2.5 s)")
    p.add_argument("--worlds", type=a.csv(str),
                   help=f"faults, local: the matrix's worlds (default faults: {','.join(MATRIX_WORLDS)}; local: "
                        f"{','.join(LOCAL_WORLDS)})")
    p.add_argument("--faults", type=a.csv(str),
                   help=f"faults, local: the fault files of worlds/faults (default faults: {','.join(FAULTS)}; "
                        f"local: {','.join(LOCAL_FAULTS)})")
    p.add_argument("--clocks", type=a.csv(str), help="local: lockstep, realtime or both (default both)")
    p.add_argument("--latencies", type=a.csv(float), default=[0.2, 0.35, 0.5, 0.75, 1.0],
                   help="latency: seconds each way (default 0.2,0.35,0.5,0.75,1.0)")
    p.set_defaults(func=cmd_bench)
