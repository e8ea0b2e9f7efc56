"""`distrecon bench`: benchmarks that print JSON (studies.bench)."""

from __future__ import annotations

import json
from pathlib import Path

from distrecon.cli import args as a


def cmd_bench(args) -> int:
    from distrecon.studies import bench

    if args.what == "loop":
        result = bench.loop(seconds=args.seconds)
    elif args.what == "sim":
        result = bench.sim(seconds=args.seconds)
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
    p.add_argument("what", choices=("loop", "sim", "qp", "messages"),
                   help="loop: control-loop latency and lockstep speed; sim: PyBullet real-time factor; "
                        "qp: the coordinator's QP against OSQP and CVXOPT (pip install '.[bench]'); "
                        "messages: per-robot against batched messages")
    p.add_argument("--sizes", type=a.csv(int), default=[5, 20, 100, 500, 1000], help="team sizes for qp")
    p.add_argument("--plot", metavar="PNG", help="qp: also draw the times against team size")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run (default 20)")
    p.set_defaults(func=cmd_bench)
