"""The verbs that start or lay out a whole run: up, deploy."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from distrecon.cli import args as a
from distrecon.errors import UsageError

log = logging.getLogger("distrecon")


def cmd_up(args) -> int:
    from distrecon.stopping import take_sigint

    take_sigint()  # first: a background job of a script inherits SIGINT ignored, and up must stop on it
    from distrecon.cli.experiments import snapshots
    from distrecon.launch.up import Topology, Up

    world, _ = a.load(args)
    out = a.output_dir(Path(args.out) if args.out else a.default_out(world, f"-{args.clock}"))
    if args.listen and not args.router:
        raise UsageError("--listen is the router's endpoint: it needs --router")
    try:
        topology = Topology(router=args.router, listen=args.listen,
                            config_dir=Path(args.zenoh_config_dir) if args.zenoh_config_dir else None,
                            without=frozenset(args.without or ()))
        up = Up(world, args.world, out, args.clock, a.overrides(args), progress=a.progress(args),
                topology=topology, run_id=args.run, faults=args.faults, live=args.live, shards=args.shards)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    code = up.run()
    metrics_path = out / "metrics.json"
    if metrics_path.exists() and not args.no_report:
        try:
            ran = json.loads(metrics_path.read_text()).get("duration_s")  # a run that ended early: what ran
            ran = world.duration if ran is None else ran
            times = args.snapshots if args.snapshots is not None else [0.0, ran / 2, ran]
            if times:
                snapshots(out, times)
            from distrecon.analysis.pages import run_report

            log.info("report %s", run_report(out))
        except ValueError as exc:
            log.warning("no figures: %s", exc)
    a.json_result(args, {"exit_code": code, "out": out, "trace": out / "trace.mcap",
                         "metrics": json.loads(metrics_path.read_text()) if metrics_path.exists() else None})
    return code


def cmd_deploy(args) -> int:
    from distrecon.launch.deploy import Deployment, TlsFiles

    world, text = a.load(args)
    tls_args = (args.tls_ca, args.tls_cert, args.tls_key)
    if any(tls_args) and not all(tls_args):
        raise UsageError("TLS needs all of --tls-ca, --tls-cert and --tls-key (deploy/make-certs.sh makes them)")
    if args.install_dir and not Path(args.install_dir).is_absolute():
        raise UsageError(f"--install-dir must be an absolute path (it goes into the units and configs), "
                         f"not {args.install_dir!r}")
    if args.ros_style != "dds" and (args.dds_interface or args.dds_peer):
        raise UsageError(f"--{'dds-interface' if args.dds_interface else 'dds-peer'} configures DDS: it needs "
                         f"--ros-style dds (not {args.ros_style})")
    out = Path(args.out)
    try:
        tls = TlsFiles(*(Path(p) for p in tls_args)) if all(tls_args) else None
        install_dir = Path(args.install_dir or (out / "base").resolve())
        dep = Deployment(world, str(install_dir / Path(args.world).name), args.router, listen=args.listen, tls=tls,
                         run=args.run, install_dir=install_dir, command=args.command, ros_connect=args.ros_connect,
                         world_text=text, mtls=Path(args.mtls) if args.mtls else None, insecure=args.insecure,
                         agents_on_robots=args.agents_on_robots, ros_style=args.ros_style,
                         ros_domain=args.ros_domain_id, shards=args.shards,
                         shard_hosts=tuple(args.shard_hosts.split(",")) if args.shard_hosts is not None else (),
                         **({"dds_interfaces": tuple(args.dds_interface)} if args.dds_interface else {}),
                         **({"dds_peers": tuple(args.dds_peer)} if args.dds_peer else {}))
        written = dep.write(out)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:  # an unwritable --out, an unreadable key
        raise UsageError(f"{exc.filename or out}: {exc.strerror or exc}") from None
    log.info("wrote %d files to %s: base/ for the base station, robot-<id>/ for each robot%s; copy each to %s "
             "on its host", len(written), out, ", shards-<host>/ for each shard host" if dep.shard_hosts else "",
             dep.install_dir)
    if not tls:
        log.warning("--insecure: credentials are checked but traffic is not encrypted (deploy/README.md, TLS)")
    if world.runtime.aux == "channel":
        log.warning("%s has aux = \"channel\": the channel process relays robot commands and is trusted as the "
                    "coordinator is; with real radios set aux = \"direct\" (deploy/README.md, access control)",
                    args.world)
    a.json_result(args, {"out": out, "install_dir": dep.install_dir, "files": sorted(str(p) for p in written)})
    return 0


def exit_codes(failed: str) -> dict:
    """The help epilog of a verb that runs a world (up, run), as add_parser's keywords: its exit
    codes, from errors.py; `failed` says what exit 1 means for it."""
    import argparse

    from distrecon.errors import EXIT_BROKEN_PROMISE, EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE

    return {"formatter_class": argparse.RawDescriptionHelpFormatter, "epilog": "\n".join([
        "exit codes:",
        f"  {EXIT_OK:<4}the run completed, stayed safe and satisfied every judged window (realtime: kept real time)",
        f"  {EXIT_BROKEN_PROMISE:<4}it ended but broke a promise: unsafe, a window missed, ended before its duration,",
        "      fell behind real time (the summary's outcome line says which)",
        f"  {EXIT_FAIL:<4}{failed}",
        f"  {EXIT_USAGE:<4}bad input (a flag, a world file, an override)",
        f"  {EXIT_INTERRUPTED:<4}interrupted (Ctrl-C, SIGINT or SIGTERM)"])}


def add(sub) -> None:
    from distrecon.protocol import keys, processes

    p = sub.add_parser("up", help="start every process of a run over Zenoh, watch it, report",
                       **exit_codes("a process failed, or never became ready"))
    a.world_arg(p)
    p.add_argument("--out", help="run directory (default runs/<world>-<policy>-<clock>, numbered -2, -3, ... if taken)")
    a.clock_flag(p)
    a.override_flags(p, restart=True)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--snapshots", type=a.times, metavar="T1,T2,...",
                   help="times of the top-down snapshots in DIR/figures (default: start, middle, end)")
    p.add_argument("--no-report", action="store_true",
                   help="no figures, snapshots or report.md (metrics.json and the summary still): for sweeps "
                        "and scripts; `distrecon report DIR` draws them later")
    g = p.add_argument_group("topology (deploy/README.md)")
    g.add_argument("--router", action="store_true",
                   help="start a Zenoh router; every process is its client (default: a mesh of loopback peers)")
    g.add_argument("--listen", metavar="ENDPOINT", help="the router's endpoint (default tcp/127.0.0.1:<free port>)")
    g.add_argument("--zenoh-config-dir", metavar="DIR",
                   help="per-process Zenoh configs DIR/<process>.json5 or DIR/default.json5 (distrecon deploy)")
    g.add_argument("--without", action="append", choices=processes.OPTIONAL,
                   help="do not start this process: world when robot bridges take its place (realtime); "
                        "agents when they run on the robots (distrecon deploy --agents-on-robots); coordinators "
                        "when the coordinator or its --shards run on hosts of their own (deploy --shard-hosts; up "
                        "waits for them); channel when it runs elsewhere (up waits for it, and for agents left out "
                        "beside a simulated world)")
    g.add_argument("--run", type=keys.run_id, help="run id, the key prefix distrecon/<run>/ (default <world>-<random>); "
                   "robot bridges must be given the same")
    p.add_argument("--live", nargs="?", type=a.port, const=8765, metavar="PORT",
                   help="serve the run's channels and 3D scene over the Foxglove WebSocket protocol on "
                        "127.0.0.1:PORT while it runs (default 8765; docs/visualisation.md)")
    a.shards_flag(p)
    a.json_flag(p)
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("deploy", help="write the Zenoh configs, credentials and systemd units of a multi-host run")
    a.world_arg(p)
    p.add_argument("--out", required=True, help="directory to write (credentials inside: mode 0600)")
    p.add_argument("--router", required=True, metavar="ENDPOINT",
                   help="the base station's router as the robots reach it: tls/192.168.1.10:7447 (or tcp/...)")
    p.add_argument("--listen", metavar="ENDPOINT", help="what the router listens on (default: --router)")
    p.add_argument("--tls-ca", metavar="PEM", help="the CA that signed the router's certificate")
    p.add_argument("--tls-cert", metavar="PEM", help="the router's certificate")
    p.add_argument("--tls-key", metavar="PEM", help="the router's private key")
    p.add_argument("--mtls", metavar="DIR", help="mutual TLS: DIR/<user>.pem and .key, a client certificate per "
                   "process (deploy/make-certs.sh --clients)")
    p.add_argument("--insecure", action="store_true", help="accept a plain tcp/ router endpoint (everything in the clear)")
    p.add_argument("--run", default="lab", type=keys.run_id, help="the run id every host uses (default lab)")
    p.add_argument("--install-dir", metavar="DIR",
                   help="where each host's directory will live on it, e.g. /etc/distrecon (default: DIR/base, "
                        "absolute: for runs on this machine)")
    p.add_argument("--command", default=f"{sys.executable} -m distrecon",
                   help="how the hosts start distrecon, in the units (default: this interpreter)")
    p.add_argument("--agents-on-robots", action="store_true",
                   help="run each robot's agent on the robot, beside its bridge (the local safety layer's place: "
                        "it keeps the robot safe when the base is lost); the base station starts no agents")
    p.add_argument("--ros-connect", metavar="ENDPOINT", default="tcp/127.0.0.1:7447",
                   help="the robot's own ROS 2 Zenoh router, in the bridge unit (default tcp/127.0.0.1:7447, "
                        "rmw_zenoh's): the run's router admits distrecon's users only")
    from distrecon.bridges.ros2.codec import STYLES

    p.add_argument("--ros-style", choices=STYLES, default=STYLES[0],
                   help="how each bridge reaches its robot: rmw_zenoh (default), ros2dds, or dds (the robot's Fast "
                        "DDS / Cyclone DDS directly; robot-<id>/cyclonedds.xml is written)")
    p.add_argument("--ros-domain-id", type=int, default=0, metavar="N", help="the robots' ROS_DOMAIN_ID (default 0)")
    p.add_argument("--dds-interface", action="append", metavar="NAME_OR_ADDRESS",
                   help="--ros-style dds: an interface DDS may use on the robot (default 127.0.0.1: the robot's "
                        "ROS 2 nodes on the bridge's computer; repeatable)")
    p.add_argument("--dds-peer", action="append", metavar="ADDRESS",
                   help="--ros-style dds: where the robot's ROS 2 participants are, for unicast discovery: an IP "
                        "address of the interfaces' family, optionally with :port, no host names "
                        "(default 127.0.0.1; repeatable)")
    a.shards_flag(p)
    p.add_argument("--shard-hosts", metavar="HOST[,HOST...]",
                   help="with --shards M: run the coordinator shards on these hosts (at most one per shard), not on "
                        "the base station: shards-<host>/ gets its shards' configs and units, in contiguous blocks "
                        "of shard order (shard 0, the scheduling one, on the first); the base unit runs up "
                        "--without coordinators")
    a.json_flag(p)
    p.set_defaults(func=cmd_deploy)
