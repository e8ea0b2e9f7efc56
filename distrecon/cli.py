"""The `distrecon` command line. Each verb is a small function; errors in the user's input
(a bad world file, a bad flag value) print one line and exit with code 2."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from distrecon import keys
from distrecon.config import ENGINES, World, WorldError, load_world
from distrecon.errors import RunFailure, UsageError
from distrecon.policies import Policy, PolicyError

log = logging.getLogger("distrecon")

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _policy(text: str) -> Policy:
    try:
        return Policy.parse(text)
    except PolicyError as exc:
        raise argparse.ArgumentTypeError(f"expected {exc}, got {text!r}") from None


def _load(args) -> tuple[World, str]:
    """The world of a command's arguments (with a faults file and overrides) and its file's text."""
    faults = getattr(args, "faults", None)
    world = load_world(args.world, faults=faults)
    world = world.with_overrides(policy=getattr(args, "policy", None), duration=getattr(args, "duration", None),
                                 seed=getattr(args, "seed", None), engine=getattr(args, "engine", None),
                                 aux=getattr(args, "aux", None))
    return world, Path(args.world).read_text(encoding="utf-8")


def _robot(args, world: World, robot_id: str) -> str:
    """robot_id, if it is one of the world file's robots (else a usage error naming them)."""
    if robot_id not in world.ids:
        raise UsageError(f"{args.world}: no robot {robot_id!r} (robots: {', '.join(world.ids)})")
    return robot_id


def _require_ros2() -> None:
    """The ROS 2 message library (the `ros2` extra), or a usage error saying how to get it."""
    from distrecon import ros2

    try:
        ros2.typestore()
    except ros2.Ros2Unavailable as exc:
        raise UsageError(str(exc)) from None


def _epoch(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value == value and 0 < value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a UNIX time in seconds such as 1765500000.0, got {text!r}")
    return value


def _default_out(world: World, suffix: str) -> Path:
    """runs/<world>-<policy><suffix>, or the first of -2, -3, ... that is free: a run directory
    not asked for by name never overwrites an earlier run."""
    base = Path("runs") / f"{world.name}-{str(world.reconnection.policy).replace(':', '_')}{suffix}"
    path, n = base, 1
    while path.exists() and any(path.iterdir()):
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def _faults_text(args) -> str | None:
    faults = getattr(args, "faults", None)
    return Path(faults).read_text(encoding="utf-8") if faults else None


def _times(text: str) -> list[float]:
    try:
        times = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected times in seconds like 0,15,30, got {text!r}") from None
    if not times or any(t < 0 or t != t for t in times):
        raise argparse.ArgumentTypeError(f"expected non-negative times in seconds like 0,15,30, got {text!r}")
    return times


def snapshots(run: Path, times: list[float]) -> list[Path]:
    """Render snapshots of a run (its directory, or a trace file) into figures/ beside the trace."""
    from distrecon.snapshots import render
    from distrecon.trace import open_trace

    trace = open_trace(run)  # TraceError if it is neither a run directory nor a trace
    paths = render(trace, times, trace.path.parent / "figures")
    for p in paths:
        log.info("snapshot %s", p)
    return paths


def cmd_snapshot(args) -> int:
    from distrecon.trace import TraceError

    try:
        snapshots(Path(args.run), args.at)
    except (TraceError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    return EXIT_OK


def cmd_validate(args) -> int:
    from distrecon.feasibility import analyse, report

    world, _ = _load(args)
    feas = analyse(world)
    print(report(world, feas))
    if feas.ok or world.reconnection.accept_infeasible:
        return EXIT_OK
    return EXIT_FAIL


def cmd_run(args) -> int:
    from distrecon.feasibility import analyse
    from distrecon.runner import run, summary

    world, text = _load(args)
    feas = analyse(world)
    if not feas.ok:
        log.warning("%s: the prescribed-time guarantee does not hold (%s); running anyway",
                    world.source, "; ".join(feas.problems))
    out = Path(args.out) if args.out else _default_out(world, "")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: a file, not a directory")
    metrics = run(world, out, world_text=text, faults_text=_faults_text(args),
                  progress=not args.quiet and sys.stderr.isatty())
    if args.snapshots:
        snapshots(out, args.snapshots)
    print(summary(metrics))
    print(f"trace: {out / 'trace.mcap'}\nmetrics: {out / 'metrics.json'}")
    if args.json:
        print(json.dumps(metrics, indent=2))
    return EXIT_OK


def _bus(args, block: bool = True):
    from distrecon.session import ZenohBus, options_from_args

    return ZenohBus(options_from_args(args), args.run, block=block)


def _clock(args):
    from distrecon.world_node import Clock

    return Clock(args.clock)


def cmd_world(args) -> int:
    from distrecon import world_node

    world, _ = _load(args)
    require = [] if args.no_wait else world_node.default_peers(world) + list(args.require or [])
    with _bus(args) as bus:
        return world_node.main(world, bus, _clock(args), require, gui=args.gui, resume=args.resume)


def cmd_agent(args) -> int:
    from distrecon import agent_node

    world, _ = _load(args)
    for rid in args.robot:
        _robot(args, world, rid)
    with _bus(args) as bus:
        return agent_node.main(world, bus, args.robot, args.clock, announce_after=args.announce_after or ())


def cmd_coordinator(args) -> int:
    from distrecon import coordinator_node

    world, _ = _load(args)
    with _bus(args) as bus:
        return coordinator_node.main(world, bus, _clock(args), world.reconnection.policy, resume=args.resume,
                                     announce_after=args.announce_after or ())


def cmd_recorder(args) -> int:
    from distrecon import recorder_node

    world, text = _load(args)
    with _bus(args) as bus:
        return recorder_node.main(world, bus, args.out, text, args.clock, _faults_text(args))


def cmd_channel(args) -> int:
    from distrecon import channel_node

    world, _ = _load(args)
    with _bus(args) as bus:
        return channel_node.main(world, bus, _clock(args), announce_after=args.announce_after or ())


def cmd_bridge(args) -> int:
    """The robot's side opens first when it is its own network (--ros-connect): a (re)started
    bridge stops its robot before it waits for the run's network (up to the client's connect
    timeout) and the run's epoch. On the run's network, the first stop follows its opening."""
    from contextlib import ExitStack

    from distrecon import ros2_bridge
    from distrecon.session import SessionOptions, ZenohBus

    world, _ = _load(args)
    _robot(args, world, args.robot)
    _require_ros2()
    namespace = args.namespace or args.robot
    with ExitStack() as stack:
        def cmd_vel_on(ros_bus):
            try:
                return ros2_bridge.CmdVel(ros_bus, args.robot, namespace, args.cmd_topic, args.style, args.domain,
                                          args.legacy_attachment)
            except ValueError as exc:
                raise UsageError(str(exc)) from None

        cmd_vel = None
        if args.ros_connect:  # the robot's own ROS 2 network
            cmd_vel = cmd_vel_on(stack.enter_context(ZenohBus(
                SessionOptions(mode=args.ros_mode, listen=(), connect=tuple(args.ros_connect)), "ros", block=False)))
            cmd_vel.stop()
        bus = stack.enter_context(_bus(args, block=False))  # a dead link must never stall the watchdog
        cmd_vel = cmd_vel or cmd_vel_on(bus)
        try:
            node = ros2_bridge.Ros2Bridge(world, bus, cmd_vel, args.robot, namespace, odom_topic=args.odom_topic,
                                          pose_topic=args.pose_topic, odom_frame=args.odom_frame)
        except ValueError as exc:
            cmd_vel.stop()
            raise UsageError(str(exc)) from None
        node.install_signal_handlers()
        return node.run(args.epoch, serve=args.serve)


def cmd_fake_robot(args) -> int:
    from distrecon import ros2_fake

    world, _ = _load(args)
    _robot(args, world, args.robot)
    _require_ros2()
    with _bus(args) as bus:
        return ros2_fake.main(world, bus, args.robot, namespace=args.namespace or args.robot, style=args.style,
                              domain=args.domain, log_path=args.log)


def cmd_deploy(args) -> int:
    from distrecon.deploy import Deployment, TlsFiles

    world, text = _load(args)
    tls_args = (args.tls_ca, args.tls_cert, args.tls_key)
    if any(tls_args) and not all(tls_args):
        raise UsageError("TLS needs all of --tls-ca, --tls-cert and --tls-key (deploy/make-certs.sh makes them)")
    if args.install_dir and not Path(args.install_dir).is_absolute():
        raise UsageError(f"--install-dir must be an absolute path (it goes into the units and configs), "
                         f"not {args.install_dir!r}")
    out = Path(args.out)
    try:
        tls = TlsFiles(*(Path(a) for a in tls_args)) if all(tls_args) else None
        install_dir = Path(args.install_dir or (out / "base").resolve())
        dep = Deployment(world, str(install_dir / Path(args.world).name), args.router, listen=args.listen, tls=tls,
                         run=args.run, install_dir=install_dir, command=args.command, ros_connect=args.ros_connect,
                         world_text=text)
        written = dep.write(out)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:  # an unwritable --out, an unreadable key
        raise UsageError(f"{exc.filename or out}: {exc.strerror or exc}") from None
    log.info("wrote %d files to %s: base/ for the base station, robot-<id>/ for each robot; copy each to %s "
             "on its host", len(written), out, dep.install_dir)
    if not tls:
        log.warning("no TLS: credentials are checked but traffic is not encrypted (deploy/README.md, TLS)")
    if world.runtime.aux == "channel":
        log.warning("%s has aux = \"channel\": the channel process relays robot commands and is trusted as the "
                    "coordinator is; with real radios set aux = \"direct\" (deploy/README.md, access control)",
                    args.world)
    return EXIT_OK


def cmd_router(args) -> int:
    import json
    import signal
    import threading

    from distrecon.session import SessionOptions, ZenohBus

    options = SessionOptions(mode="router", listen=tuple(args.listen or ["tcp/127.0.0.1:7447"]),
                             config_file=args.zenoh_config)
    conf = options.config()
    if json.loads(conf.get_json("mode")) != "router":
        raise UsageError(f"{args.zenoh_config}: mode is {conf.get_json('mode')}, not router")
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    with ZenohBus(options, "router"):
        log.info("zenoh router listening on %s%s; Ctrl-C to stop", ", ".join(json.loads(conf.get_json("listen/endpoints"))),
                 ", access control on" if "true" in conf.get_json("access_control/enabled") else "")
        stop.wait()
    return EXIT_OK


def cmd_up(args) -> int:
    from distrecon.up import Topology, Up

    world, _ = _load(args)
    out = Path(args.out) if args.out else _default_out(world, f"-{args.clock}")
    overrides = []
    if args.policy is not None:
        overrides += ["--policy", str(args.policy)]
    if args.duration is not None:
        overrides += ["--duration", repr(args.duration)]
    if args.seed is not None:
        overrides += ["--seed", str(args.seed)]
    if args.engine is not None:
        overrides += ["--engine", args.engine]
    if args.faults is not None:
        overrides += ["--faults", str(Path(args.faults).resolve())]
    if args.aux is not None:
        overrides += ["--aux", args.aux]
    if args.restart is not None:
        from dataclasses import replace

        world = replace(world, runtime=replace(world.runtime, restart=args.restart))
    try:
        topology = Topology(router=args.router, listen=args.listen,
                            config_dir=Path(args.zenoh_config_dir) if args.zenoh_config_dir else None,
                            without=frozenset(args.without or ()))
        up = Up(world, args.world, out, args.clock, overrides, progress=not args.quiet and sys.stderr.isatty(),
                topology=topology, run_id=args.run)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.listen and not args.router:
        raise UsageError("--listen is the router's endpoint: it needs --router")
    code = up.run()
    times = args.snapshots if args.snapshots is not None else [0.0, world.duration / 2, world.duration]
    if (out / "metrics.json").exists():
        try:
            if times:
                snapshots(out, times)
            from distrecon.report import run_report

            log.info("report %s", run_report(out))
        except ValueError as exc:
            log.warning("no figures: %s", exc)
    return code


def _csv(kind):
    def parse(text: str):
        try:
            values = [kind(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}") from None
        if not values:
            raise argparse.ArgumentTypeError("expected at least one value")
        if len(set(values)) < len(values):
            raise argparse.ArgumentTypeError(f"a value is given twice in {text!r}")
        return values
    return parse


def _policies(text: str) -> list[str]:
    out = []
    for name in text.split(","):
        try:
            policy = str(Policy.parse(name))
        except PolicyError as exc:
            raise argparse.ArgumentTypeError(f"{name!r}: expected {exc}") from None
        if policy in out:
            raise argparse.ArgumentTypeError(f"{name!r}: the policy {policy} is given twice")
        out.append(policy)
    return out


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def cmd_compare(args) -> int:
    from distrecon import report

    from distrecon.trace import TraceError

    _load(args)  # validate the world (and faults) before starting workers
    out = Path(args.out)
    try:
        result = report.compare(args.world, args.policies, out, faults=args.faults, duration=args.duration,
                                seed=args.seed, engine=args.engine, workers=args.jobs,
                                progress=not args.quiet and sys.stderr.isatty())
    except TraceError as exc:  # a run's trace unusable after it ran
        raise RunFailure(str(exc)) from None
    print((out / "report.md").read_text())
    held = [c for c in result["claims"] if c["held"] is not None]
    print(f"report: {out / 'report.md'}   figures: {out / 'figures'}   claims held: "
          f"{sum(1 for c in held if c['held'])}/{len(held)}")
    return EXIT_OK


def cmd_sweep(args) -> int:
    from distrecon import report

    _load(args)
    if any(n < 2 for n in args.robots) or any(t <= 0 for t in args.windows) or args.configs < 1:
        raise UsageError("--robots must be >= 2, --windows > 0 s, --configs >= 1")
    out = Path(args.out)
    report.sweep(args.world, args.robots, args.windows, args.configs, out, engine=args.engine or "kinematic",
                 workers=args.jobs, progress=not args.quiet and sys.stderr.isatty())
    print((out / "report.md").read_text())
    return EXIT_OK


def cmd_report(args) -> int:
    from distrecon import report
    from distrecon.trace import TraceError

    try:
        paths = report.report(Path(args.dir))
    except TraceError as exc:
        raise UsageError(str(exc)) from None
    for path in paths:
        print(f"report: {path}")
    return EXIT_OK


def cmd_bench(args) -> int:
    from distrecon import bench

    if args.what == "loop":
        result = bench.loop(seconds=args.seconds)
    elif args.what == "sim":
        result = bench.sim(seconds=args.seconds)
    elif args.what == "qp":
        result = bench.qp(sizes=args.sizes)
        if args.plot:
            bench.plot_qp(result, Path(args.plot))
    elif args.what == "messages":
        result = bench.messages(sizes=[n for n in args.sizes if n <= 500])
    else:
        raise UsageError(f"unknown benchmark {args.what!r}")
    print(json.dumps(result, indent=2))
    return EXIT_OK


def _announce_after(p) -> None:
    p.add_argument("--announce-after", action="append", metavar="NAME",
                   help="declare this process alive only once process NAME is (up: recorder, so the trace "
                        "misses nothing)")


def _overrides(p, policy: bool = True, aux: bool = True) -> None:
    """The flags that override a world file's values. aux: offered only where processes run
    (the in-process runner always models the channel)."""
    if policy:
        p.add_argument("--policy", type=_policy, help="adaptive_ptcbf, ptcbf:<Tp>, ftcbf, mccst or nominal")
    p.add_argument("--duration", type=float, help="seconds of simulation time")
    p.add_argument("--seed", type=int, help="seed (default from the world file)")
    p.add_argument("--engine", choices=ENGINES, help="world engine (default from the world file)")
    p.add_argument("--faults", metavar="FILE", help="a faults file laid over the world's [channel] (worlds/faults/)")
    if aux:
        p.add_argument("--aux", choices=("channel", "direct"),
                       help="through the channel process (its link model), or direct: real radios "
                            "(default: runtime.aux)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="distrecon", description="Spatio-temporal reconnection of multi-robot "
                                     "networks with adaptive prescribed-time CBFs: simulate, run, deploy, report.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = sub.add_parser("validate", help="check a world file and print what it promises")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--policy", type=_policy, help="check this policy instead of the world's")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run", help="simulate a world in one process")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--out", help="run directory (default runs/<world>-<policy>, numbered -2, -3, ... if taken)")
    _overrides(p, aux=False)
    p.add_argument("--json", action="store_true", help="also print metrics.json")
    p.add_argument("--snapshots", type=_times, metavar="T1,T2,...", help="render top-down snapshots at these times")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    from distrecon.session import add_arguments as session_flags

    clock = dict(choices=("lockstep", "realtime"), default="lockstep",
                 help="lockstep: simulation time, reproducible; realtime: wall clock (default lockstep)")

    p = sub.add_parser("up", help="start every process of a run over Zenoh, watch it, report")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--out", help="run directory (default runs/<world>-<policy>-<clock>, numbered -2, -3, ... if taken)")
    p.add_argument("--clock", **clock)
    _overrides(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--snapshots", type=_times, metavar="T1,T2,...",
                   help="times of the top-down snapshots in DIR/figures (default: start, middle, end)")
    p.add_argument("--restart", choices=("never", "on-failure"),
                   help="restart a world, coordinator, channel or agent that dies (default: runtime.restart)")
    g = p.add_argument_group("topology (deploy/README.md)")
    g.add_argument("--router", action="store_true",
                   help="start a Zenoh router; every process is its client (default: a mesh of loopback peers)")
    g.add_argument("--listen", metavar="ENDPOINT", help="the router's endpoint (default tcp/127.0.0.1:<free port>)")
    g.add_argument("--zenoh-config-dir", metavar="DIR",
                   help="per-process Zenoh configs DIR/<process>.json5 or DIR/default.json5 (distrecon deploy)")
    g.add_argument("--without", action="append", choices=("world", "channel"),
                   help="do not start this process: world when robot bridges take its place (realtime)")
    g.add_argument("--run", type=keys.run_id, help="run id, the key prefix distrecon/<run>/ (default <world>-<random>); "
                                 "robot bridges must be given the same")
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("snapshot", help="render top-down snapshots of a recorded run (headless)")
    p.add_argument("run", help="run directory (or trace file)")
    p.add_argument("--at", type=_times, required=True, metavar="T1,T2,...", help="times in seconds")
    p.set_defaults(func=cmd_snapshot)

    p = sub.add_parser("world", help="the world process: simulate the robots, publish states, obey commands")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--clock", **clock)
    p.add_argument("--require", action="append", metavar="NAME",
                   help="also wait for this process before starting (e.g. recorder)")
    p.add_argument("--no-wait", action="store_true", help="start without waiting for the other processes")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (needs a display)")
    p.add_argument("--resume", action="store_true", help="take up a run under way from the recorder's last states")
    _overrides(p)
    session_flags(p)
    p.set_defaults(func=cmd_world)

    p = sub.add_parser("agent", help="one robot's agent: its nominal patrol control and its data")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--robot", required=True, action="append", help="robot id (repeat to host several agents)")
    p.add_argument("--clock", **clock)
    _overrides(p)
    _announce_after(p)
    session_flags(p)
    p.set_defaults(func=cmd_agent)

    p = sub.add_parser("coordinator", help="the scheduler and the joint QP; publishes commands")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--clock", **clock)
    p.add_argument("--resume", action="store_true", help="take up the schedule from the recorder's last status")
    _overrides(p)
    _announce_after(p)
    session_flags(p)
    p.set_defaults(func=cmd_coordinator)

    p = sub.add_parser("channel", help="the auxiliary layer and the short-range mesh, with faults")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--clock", **clock)
    _overrides(p)
    _announce_after(p)
    session_flags(p)
    p.set_defaults(func=cmd_channel)

    p = sub.add_parser("recorder", help="record every message of a run into DIR/trace.mcap")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help="noted in the trace")
    _overrides(p)
    session_flags(p)
    p.set_defaults(func=cmd_recorder)

    p = sub.add_parser("compare", help="run several policies on the same world: figures, table, the paper's claims")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--policies", type=_policies, required=True,
                   help="comma-separated, e.g. adaptive_ptcbf,ptcbf:0.5,ptcbf:15,ftcbf,mccst,nominal")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--jobs", type=_positive_int, help="runs at a time (default: the number of cores)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    _overrides(p, policy=False, aux=False)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sweep", help="control deviation against team size and window length (generated worlds)")
    p.add_argument("world", help="template world file: the method's parameters")
    p.add_argument("--robots", type=_csv(int), default=[5, 10, 15, 20], help="team sizes (default 5,10,15,20)")
    p.add_argument("--windows", type=_csv(float), default=[20.0, 30.0, 40.0], help="window lengths, s (default 20,30,40)")
    p.add_argument("--configs", type=int, default=3, help="initial configurations per setting (default 3)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--engine", choices=ENGINES, help="world engine of the generated worlds (default kinematic)")
    p.add_argument("--jobs", type=_positive_int, help="runs at a time (default: the number of cores)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("report", help="re-draw every figure and report.md from saved traces")
    p.add_argument("dir", help="a run, compare or sweep directory")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("bench", help="benchmarks that print JSON")
    p.add_argument("what", choices=("loop", "sim", "qp", "messages"),
                   help="loop: control-loop latency and lockstep speed; sim: PyBullet real-time factor; "
                        "qp: the coordinator's QP against OSQP and CVXOPT (pip install '.[bench]'); "
                        "messages: per-robot against batched messages")
    p.add_argument("--sizes", type=_csv(int), default=[5, 20, 100, 500, 1000], help="team sizes for qp")
    p.add_argument("--plot", metavar="PNG", help="qp: also draw the times against team size")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run (default 20)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("bridge", help="a bridge that takes the world's place for one real robot")
    p.add_argument("kind", choices=("ros2",), help="ros2: a ROS 2 robot over Zenoh (rmw_zenoh or zenoh-bridge-ros2dds)")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--robot", required=True, help="the robot's id in the world file")
    p.add_argument("--namespace", help="the robot's ROS namespace (default: the robot id)")
    p.add_argument("--style", choices=("rmw_zenoh", "ros2dds"), default="rmw_zenoh",
                   help="rmw_zenoh keys and attachments (default), or zenoh-bridge-ros2dds keys")
    p.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID (rmw_zenoh keys)")
    p.add_argument("--cmd-topic", default="cmd_vel", help="geometry_msgs/Twist topic (default cmd_vel)")
    p.add_argument("--odom-topic", default="odom", help="nav_msgs/Odometry topic (default odom)")
    p.add_argument("--pose-topic", help="use a geometry_msgs/PoseStamped topic (motion capture) instead of odometry")
    p.add_argument("--odom-frame", choices=("start", "world"), default="start",
                   help="start: the odometry frame starts at the robot's start pose of the world file (default); "
                        "world: the robot's odometry is already in the world frame")
    p.add_argument("--legacy-attachment", action="store_true", help="rmw_zenoh <= 0.2.3 (Jazzy) attachments")
    p.add_argument("--epoch", type=_epoch, metavar="UNIX_S",
                   help="the run's t = 0 on this host's wall clock (default: ask the run's recorder)")
    p.add_argument("--serve", action="store_true",
                   help="run after run (a service): when a run ends, wait for the recorder's next one")
    p.add_argument("--ros-connect", action="append", metavar="ENDPOINT",
                   help="the robot's Zenoh network, if not the run's (repeatable)")
    p.add_argument("--ros-mode", choices=("peer", "client"), default="client", help="mode of that second session")
    _overrides(p)
    session_flags(p)
    p.set_defaults(func=cmd_bridge)

    p = sub.add_parser("fake-ros2-robot", help="a stand-in ROS 2 robot on Zenoh (for tests and dry runs)")
    p.add_argument("world", help="world file (TOML): the robot's start pose")
    p.add_argument("--robot", required=True, help="robot id")
    p.add_argument("--namespace", help="ROS namespace (default: the robot id)")
    p.add_argument("--style", choices=("rmw_zenoh", "ros2dds"), default="rmw_zenoh")
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--log", metavar="FILE", help="append its ground truth to this JSON-lines file")
    _overrides(p)
    session_flags(p)
    p.set_defaults(func=cmd_fake_robot)

    p = sub.add_parser("deploy", help="write the Zenoh configs, credentials and systemd units of a multi-host run")
    p.add_argument("world", help="world file (TOML)")
    p.add_argument("--out", required=True, help="directory to write (credentials inside: mode 0600)")
    p.add_argument("--router", required=True, metavar="ENDPOINT",
                   help="the base station's router as the robots reach it: tls/192.168.1.10:7447 (or tcp/...)")
    p.add_argument("--listen", metavar="ENDPOINT", help="what the router listens on (default: --router)")
    p.add_argument("--tls-ca", metavar="PEM", help="the CA that signed the router's certificate")
    p.add_argument("--tls-cert", metavar="PEM", help="the router's certificate")
    p.add_argument("--tls-key", metavar="PEM", help="the router's private key")
    p.add_argument("--run", default="lab", type=keys.run_id, help="the run id every host uses (default lab)")
    p.add_argument("--install-dir", metavar="DIR",
                   help="where each host's directory will live on it, e.g. /etc/distrecon (default: DIR/base, "
                        "absolute: for runs on this machine)")
    p.add_argument("--command", default=f"{sys.executable} -m distrecon",
                   help="how the hosts start distrecon, in the units (default: this interpreter)")
    p.add_argument("--ros-connect", metavar="ENDPOINT", default="tcp/127.0.0.1:7447",
                   help="the robot's own ROS 2 Zenoh router, in the bridge unit (default tcp/127.0.0.1:7447, "
                        "rmw_zenoh's): the run's router admits distrecon's users only")
    p.set_defaults(func=cmd_deploy)

    p = sub.add_parser("router", help="a Zenoh router for multi-host setups (zenohd is not needed)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (default tcp/127.0.0.1:7447; repeatable)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="a Zenoh config file, used as is")
    p.set_defaults(func=cmd_router)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (WorldError, UsageError) as exc:
        print(f"distrecon: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except RunFailure as exc:
        print(f"distrecon: {exc}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        print("distrecon: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
