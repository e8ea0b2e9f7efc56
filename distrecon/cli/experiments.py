"""The verbs that simulate and report in one process: validate, run, compare, sweep, tune,
report, snapshot, animate."""

from __future__ import annotations

import logging
from pathlib import Path

from distrecon.cli import args as a
from distrecon.errors import RunFailure, UsageError
from distrecon.world.load import MAX_TIME
from distrecon.world.model import ENGINES

log = logging.getLogger("distrecon")


def snapshots(run, at: list[float]) -> list[Path]:
    """Render snapshots of a run (its directory, a trace file, or an opened Trace) into figures/
    beside the trace."""
    from distrecon.analysis.snapshots import render
    from distrecon.protocol.trace import Trace, open_trace

    trace = run if isinstance(run, Trace) else open_trace(run)  # TraceError: neither a run directory nor a trace
    paths = render(trace, at, trace.path.parent / "figures")
    for p in paths:
        log.info("snapshot %s", p)
    return paths


def cmd_validate(args) -> int:
    from distrecon.control.feasibility import analyse, report

    import dataclasses

    world, _ = a.load(args)
    feas = analyse(world)
    print(report(world, feas))
    a.json_result(args, {"world": world.name, "source": world.source, "policy": str(world.reconnection.policy),
                         "ok": feas.ok, **dataclasses.asdict(feas)})
    # accept_infeasible excuses a row the speed limits cannot meet, never a window too short for
    # the deadline: that is a schedule no robot can keep
    return 0 if feas.ok or (world.reconnection.accept_infeasible and feas.window_ok) else 1


def cmd_run(args) -> int:
    from distrecon.analysis.metrics import outcome
    from distrecon.analysis.pages import summary
    from distrecon.control.feasibility import analyse
    from distrecon.launch.run import run_trace

    world, text = a.load(args)
    feas = analyse(world)
    if not feas.ok:
        log.warning("%s: the prescribed-time guarantee does not hold (%s); running anyway",
                    world.source, "; ".join(feas.problems))
    out = a.output_dir(Path(args.out) if args.out else a.default_out(world, ""))
    metrics, trace = run_trace(world, out, world_text=text, faults_text=a.faults_text(args),
                               overrides=a.overrides(args), progress=a.progress(args), shards=args.shards)
    if args.snapshots:
        snapshots(trace, args.snapshots)
    print(summary(metrics))
    print(f"trace: {out / 'trace.mcap'}\nmetrics: {out / 'metrics.json'}")
    a.json_result(args, {"out": out, "trace": out / "trace.mcap", "metrics": metrics})
    return outcome(metrics)[0]  # 0: complete, safe, every judged window satisfied; else 3


def cmd_compare(args) -> int:
    from distrecon.protocol.trace import TraceError
    from distrecon.studies.compare import compare

    a.load(args)  # validate the world (and faults) before starting workers
    out = a.output_dir(Path(args.out))
    try:
        result = compare(args.world, args.policies, out, faults=args.faults, overrides=a.overrides(args),
                         workers=args.jobs, progress=a.progress(args))
    except TraceError as exc:  # a run's trace unusable after it ran
        raise RunFailure(str(exc)) from None
    print((out / "report.md").read_text())
    held = [c for c in result["claims"] if c["held"] is not None]
    print(f"report: {out / 'report.md'}   figures: {out / 'figures'}   claims held: "
          f"{sum(1 for c in held if c['held'])}/{len(held)}")
    a.json_result(args, {"out": out, "report": out / "report.md", **result})
    return 0


SWEEP_MAX_ROBOTS = 1000  # a generated team's union graph is a spanning tree over all N^2 / 2 pairs of homes


def cmd_sweep(args) -> int:
    from distrecon.studies.sweep import sweep

    a.load(args)
    if (any(not 2 <= n <= SWEEP_MAX_ROBOTS for n in args.robots) or args.configs < 1
            or any(not 0 < t <= MAX_TIME / 2 for t in args.windows)):  # two windows a world
        raise UsageError(f"--robots must be in [2, {SWEEP_MAX_ROBOTS}], --windows in (0, {MAX_TIME / 2:g}] s, "
                         f"--configs >= 1")
    varied = [key for key, _ in args.vary or ()]
    if len(set(varied)) < len(varied):
        raise UsageError(f"--vary: a key is given twice ({', '.join(varied)})")
    out = a.output_dir(Path(args.out))
    result = sweep(args.world, args.robots, args.windows, args.configs, out, engine=args.engine or "kinematic",
                   vary=dict(args.vary or ()), workers=args.jobs, progress=a.progress(args))
    print((out / "report.md").read_text())
    a.json_result(args, {"out": out, "report": out / "report.md", **result})
    return 0


def cmd_tune(args) -> int:
    import tomllib

    from distrecon.studies.tune import table, tune
    from distrecon.world.overrides import apply as apply_overrides

    world, text = a.load(args)
    if not world.union_edges:
        raise UsageError(f"{args.world}: no union graph, nothing to tune")
    if world.reconnection.policy.kind != "adaptive_ptcbf":
        raise UsageError(f"{args.world}: tune chooses the adaptive law's parameters; the world's policy is "
                         f"{world.reconnection.policy} (--set reconnection.policy=adaptive_ptcbf)")
    if args.simulate < 0:
        raise UsageError(f"--simulate {args.simulate}: the number of candidates to run, >= 0")
    if args.margin is not None and args.margin < 1.0:
        raise UsageError(f"--margin {args.margin:g}: must be >= 1 (c = the largest the speed limits allow / margin)")
    out = a.output_dir(Path(args.out) if args.out else a.default_out(world, "-tune"))
    if args.write:  # written after the runs: a path that cannot take it is refused before them
        a.output_dir(Path(args.write).parent, flag=f"--write {args.write}: its directory")
    data = apply_overrides(tomllib.loads(text), a.overrides(args), args.world)
    result = tune(world, data, str(args.world), out, simulate=args.simulate, margin=args.margin,
                  engine=args.engine or "kinematic", workers=args.jobs, progress=a.progress(args))
    print(table(result))
    if args.write and result["chosen_text"]:
        Path(args.write).write_text(f"# tuned by distrecon tune from {args.world} ({result['chosen']}): "
                                    f"reconnection c, rho, alpha, m; comments of the original are not kept\n"
                                    + result["chosen_text"])
        print(f"wrote {args.write}")
    elif args.write:
        log.warning("tune: nothing written to %s: %s", args.write, "no candidate run kept every window safely"
                    if args.simulate > 0 else "nothing was run (--simulate 0)")
    a.json_result(args, {"out": out, **{k: v for k, v in result.items() if k != "chosen_text"}})
    return 0


def cmd_report(args) -> int:
    from distrecon.analysis.pages import report
    from distrecon.protocol.trace import TraceError

    try:
        paths = report(Path(args.dir))
    except TraceError as exc:
        raise UsageError(str(exc)) from None
    for path in paths:
        print(f"report: {path}")
    a.json_result(args, {"reports": paths})
    return 0


def cmd_snapshot(args) -> int:
    from distrecon.protocol.trace import TraceError

    try:
        paths = snapshots(Path(args.run), args.at)
    except (TraceError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    for p in paths:
        print(f"snapshot: {p}")
    a.json_result(args, {"snapshots": paths})
    return 0


def cmd_animate(args) -> int:
    from distrecon.analysis.animate import AnimationError, animate
    from distrecon.protocol.trace import TraceError, open_trace

    try:
        trace = open_trace(Path(args.run))  # TraceError if it is neither a run directory nor a trace
        out = Path(args.out) if args.out else trace.path.parent / "figures" / "animation.gif"
        a.output_dir(out.parent, flag=f"--out {out}: its directory" if args.out else "the animation's directory")
        result = animate(trace, out, fps=args.fps, speed=args.speed, width_px=args.width, progress=a.progress(args))
    except (TraceError, AnimationError) as exc:
        raise UsageError(str(exc)) from None
    print(f"animation: {result['out']} ({result['frames']} frames at {args.fps:g} fps, {args.speed:g}x)")
    a.json_result(args, result)
    return 0


def cmd_worlds(args) -> int:
    from distrecon.world import shipped

    worlds, faults = shipped.worlds(), shipped.faults()
    width = max(len(s.name) for s in worlds + faults)
    print("worlds (distrecon up NAME, or any command that takes a world file):")
    for s in worlds:
        print(f"  {s.name:<{width}}  {s.summary}")
    print("fault files (--faults NAME):")
    for s in faults:
        print(f"  {s.name:<{width}}  {s.summary}")
    print(f"files in {shipped.WORLDS_DIR}")
    a.json_result(args, {"worlds": [vars(s) for s in worlds], "faults": [vars(s) for s in faults]})
    return 0


def add(sub) -> None:
    p = sub.add_parser("validate", help="check a world file and print what it promises")
    a.world_arg(p)
    p.add_argument("--policy", type=a.policy, help="check this policy instead of the world's")
    p.add_argument("--set", action="append", type=a.assignment, metavar="KEY=VALUE", help="override a world-file value")
    a.json_flag(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("worlds", help="list the shipped worlds and fault files, a line each")
    a.json_flag(p)
    p.set_defaults(func=cmd_worlds)

    from distrecon.cli.launch import exit_codes

    p = sub.add_parser("run", help="simulate a world in one process",
                       **exit_codes("the run could not be carried out (a file refused, a solver error)"))
    a.world_arg(p)
    p.add_argument("--out", help="run directory (default runs/<world>-<policy>, numbered -2, -3, ... if taken)")
    a.override_flags(p, aux=False)
    a.json_flag(p)
    p.add_argument("--snapshots", type=a.times, metavar="T1,T2,...", help="render top-down snapshots at these times")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    a.shards_flag(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("snapshot", help="render top-down snapshots of a recorded run (headless)")
    p.add_argument("run", help="run directory (or trace file)")
    p.add_argument("--at", type=a.times, required=True, metavar="T1,T2,...", help="times in seconds")
    a.json_flag(p)
    p.set_defaults(func=cmd_snapshot)

    p = sub.add_parser("animate", help="a GIF (or MP4, with ffmpeg) of a recorded run, drawn headless from its trace")
    p.add_argument("run", help="run directory (or trace file)")
    p.add_argument("--out", metavar="FILE", help="FILE.gif or FILE.mp4 (default RUN/figures/animation.gif)")
    p.add_argument("--fps", type=a.positive_number, default=10.0, help="frames per second of the animation (default 10)")
    p.add_argument("--speed", type=a.positive_number, default=1.0,
                   help="seconds of run time per second of animation (default 1)")
    p.add_argument("--width", type=a.positive_int, default=640, help="width in pixels (default 640)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    a.json_flag(p)
    p.set_defaults(func=cmd_animate)

    p = sub.add_parser("compare", help="run several policies on the same world: figures, table, the paper's claims")
    a.world_arg(p)
    p.add_argument("--policies", type=a.policies, required=True,
                   help="comma-separated, e.g. adaptive_ptcbf,ptcbf:0.5,ptcbf:15,ftcbf,mccst,nominal")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--jobs", type=a.positive_int, help="runs at a time (default: the number of cores)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    a.override_flags(p, policy_flag=False, aux=False)
    a.json_flag(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sweep", help="control deviation against team size, window length and any numeric world "
                       "key (generated worlds)")
    a.world_arg(p, "template world file: the method's parameters")
    p.add_argument("--robots", type=a.csv(int), default=[5, 10, 15, 20], help="team sizes (default 5,10,15,20)")
    p.add_argument("--windows", type=a.csv(float), default=[20.0, 30.0, 40.0],
                   help="window lengths, s (default 20,30,40)")
    p.add_argument("--vary", action="append", type=a.variation, metavar="KEY=V1,V2,...",
                   help="also sweep a numeric world key over these values, e.g. reconnection.c=0.3,0.5 or "
                        "robots.*.speed_limit=0.8,1.25 (repeatable: every combination; checked like the file)")
    p.add_argument("--configs", type=int, default=3, help="initial configurations per setting (default 3)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--engine", choices=ENGINES,
                   help="world engine of the generated worlds (default kinematic)")
    p.add_argument("--jobs", type=a.positive_int, help="runs at a time (default: the number of cores)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    a.json_flag(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("tune", help="the reconnection parameters (c, rho, alpha, m) with the shortest deadline the "
                       "speed limits guarantee, the best measured by running them")
    a.world_arg(p)
    p.add_argument("--simulate", type=int, default=3, metavar="K",
                   help="run the world's parameters and the K best candidates (default 3; 0: predict only)")
    p.add_argument("--margin", type=float, default=None,
                   help="c = the largest c the speed limits allow / margin (default 1.25)")
    p.add_argument("--out", help="output directory of the runs (default runs/<world>-<policy>-tune)")
    p.add_argument("--write", metavar="FILE", help="write the chosen candidate's world file here")
    p.add_argument("--jobs", type=a.positive_int, help="runs at a time (default: the number of cores)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    a.override_flags(p, policy_flag=False, aux=False)  # --engine among them: the runs' (default kinematic)
    a.json_flag(p)
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("report", help="re-draw every figure and report.md from saved traces")
    p.add_argument("dir", help="a run, compare or sweep directory")
    a.json_flag(p)
    p.set_defaults(func=cmd_report)
