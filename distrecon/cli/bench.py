"""`distrecon bench`: benchmarks that print JSON (studies.bench)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from distrecon.cli import args as a
from distrecon.errors import UsageError


def cmd_bench(args) -> int:
    from distrecon.studies import bench

    if args.what == "loop":
        result = bench.loop(seconds=args.seconds or 20.0)
    elif args.what == "sim":
        result = bench.sim(seconds=args.seconds or 10.0)
    elif args.what == "faults":
        from distrecon.studies import fault_matrix

        for name, known in ((args.worlds, fault_matrix.MATRIX_WORLDS), (args.faults, fault_matrix.FAULTS)):
            bad = [x for x in name if x not in known]
            if bad:
                raise UsageError(f"bench faults: unknown {', '.join(bad)} (known: {', '.join(known)})")

        def progress(world, fault, cell):
            if "skipped" in cell:
                print(f"{world} x {fault}: skipped ({cell['skipped']})", file=sys.stderr)
                return
            print(f"{world} x {fault}: exit {cell['exit_code']}, min pair {cell['min_pair_distance_m']:.3f} m, "
                  f"windows {cell['windows_satisfied']}/{cell['windows_judged']}, fallbacks "
                  f"{cell['fallback_percent']:.1f}%", file=sys.stderr)

        result = fault_matrix.matrix(args.worlds, args.faults, seconds=args.seconds, progress=progress)
    elif args.what == "latency":
        from distrecon.studies import fault_matrix

        result = fault_matrix.latency_sweep(args.latencies, seconds=args.seconds)
    elif args.what == "qp":
        result = bench.qp(sizes=args.sizes)
        if args.plot:
            bench.plot_qp(result, Path(args.plot))
    else:  # messages
        result = bench.messages(sizes=[n for n in args.sizes if n <= 500])
    print(json.dumps(result, indent=2))
    return 0


def add(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks that print JSON")
    from distrecon.studies.fault_matrix import FAULTS, MATRIX_WORLDS

    p.add_argument("what", choices=("loop", "sim", "qp", "messages", "faults", "latency"),
                   help="loop: control-loop latency and lockstep speed; sim: PyBullet real-time factor; "
                        "qp: the coordinator's QP against OSQP and CVXOPT (pip install '.[bench]'); "
                        "messages: per-robot against batched messages; faults: the realtime fault matrix "
                        "(worlds x fault files, one run each); latency: the largest aux latency at which patrol5 "
                        "keeps its guarantee")
    p.add_argument("--sizes", type=a.csv(int), default=[5, 20, 100, 500, 1000], help="team sizes for qp")
    p.add_argument("--plot", metavar="PNG", help="qp: also draw the times against team size")
    p.add_argument("--seconds", type=float, help="seconds per run (default: loop 20, sim 10, faults and latency "
                   "the world's duration)")
    p.add_argument("--worlds", type=a.csv(str), default=list(MATRIX_WORLDS),
                   help=f"faults: the matrix's worlds (default {','.join(MATRIX_WORLDS)})")
    p.add_argument("--faults", type=a.csv(str), default=list(FAULTS),
                   help=f"faults: the fault files of worlds/faults (default {','.join(FAULTS)})")
    p.add_argument("--latencies", type=a.csv(float), default=[0.2, 0.35, 0.5, 0.75, 1.0],
                   help="latency: seconds each way (default 0.2,0.35,0.5,0.75,1.0)")
    p.set_defaults(func=cmd_bench)
