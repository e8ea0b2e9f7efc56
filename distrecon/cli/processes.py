"""The verbs that are one process of a run: world, agent, coordinator, channel, recorder,
router, bridge, fake-ros2-robot. Each opens its Zenoh session and calls its node's `main`."""

from __future__ import annotations

import os
from pathlib import Path

from distrecon.cli import args as a

# the verbs that run one process of a run (their logs, DIR/logs/<name>.log under up, carry times)
VERBS = ("world", "agent", "coordinator", "channel", "recorder", "router", "bridge", "fake-ros2-robot")
from distrecon.errors import UsageError


def _bus(args, block: bool = True):
    from distrecon.transport.zenoh_bus import ZenohBus

    return ZenohBus(a.session(args), args.run, block=block)


def _clock(args):
    from distrecon.nodes.base import Clock

    return Clock(args.clock)


def _require_ros2() -> None:
    """The ROS 2 message library (the `ros2` extra), or a usage error saying how to get it."""
    from distrecon.bridges.ros2 import codec

    try:
        codec.typestore()
    except codec.Ros2Unavailable as exc:
        raise UsageError(str(exc)) from None


def _domain_id(args) -> int:
    """--domain-id, else ROS_DOMAIN_ID from the environment, else 0; UsageError unless 0..232."""
    from distrecon.bridges.ros2 import codec

    if args.domain_id is not None:
        raw, where = args.domain_id, "--domain-id"
    else:
        raw, where = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0", "ROS_DOMAIN_ID (environment)"
    try:
        return codec.check_domain_id(int(raw))
    except ValueError:
        raise UsageError(f"{where} {raw!r}: expected a ROS domain id, an integer 0..{codec.DOMAIN_ID_MAX}") from None


def _require_dds(args) -> str | None:
    """For --style dds: Cyclone DDS (the `dds` extra) and the text of --dds-config (None: none
    given), or a usage error saying what is missing."""
    if args.style != "dds":
        return None
    try:
        from distrecon.bridges.ros2 import dds  # noqa: F401 - its import is the check
    except ImportError as exc:
        raise UsageError(str(exc)) from None
    if args.dds_config is None:
        return None
    try:
        return Path(args.dds_config).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"--dds-config {args.dds_config}: {exc.strerror or exc}") from None


def _namespace(args) -> str:
    """--namespace as given (checked: '' and a trailing / refused), else the robot id."""
    from distrecon.bridges.ros2 import codec

    try:
        return args.robot if args.namespace is None else codec.check_namespace(args.namespace)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _frames(args):
    """The frame ids the robot's messages must name (--odom-frame-id, --base-frame, --pose-frame-id)."""
    from distrecon.bridges.ros2 import codec

    try:
        return codec.Frames(odom=args.odom_frame_id, base=args.base_frame,
                            world=getattr(args, "pose_frame_id", codec.Frames.world))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_world(args) -> int:
    from distrecon.nodes import world as node
    from distrecon.protocol import processes

    world, _ = a.load(args)
    shards = _check_sharded(world, args.shards)
    require = [] if args.no_wait else processes.world_waits_for(world, shards) + list(args.require or [])
    with _bus(args) as bus:
        return node.main(world, bus, _clock(args), require, gui=args.gui, resume=args.resume, team=args.team)


def cmd_agent(args) -> int:
    from distrecon.nodes import agent as node

    world, _ = a.load(args)
    for rid in args.robot:
        a.robot(args, world, rid)
    with _bus(args) as bus:
        return node.main(world, bus, args.robot, _clock(args), announce_after=args.announce_after or (),
                         gulp=args.gulp, team=args.team)


def _check_sharded(world, shards: int) -> int:
    """shards, if `world` runs with that many coordinator shards (launch.run.check_sharded:
    UsageError in one line else)."""
    from distrecon.launch.run import check_sharded

    return check_sharded(world, shards)


def _shard(world, text: str | None):
    """--shard I/M as a ShardRole (None without it, or for 1/1: the one coordinator); a bad
    value, an index out of range or more shards than robots is a UsageError in one line."""
    from distrecon.cores.sharding import ShardRole

    if text is None:
        return None
    try:
        role = ShardRole.parse(text, world.n)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    _check_sharded(world, role.m)
    return role if role.m > 1 else None


def cmd_coordinator(args) -> int:
    from distrecon.nodes import coordinator as node

    world, _ = a.load(args)
    shard = _shard(world, args.shard)
    with _bus(args) as bus:
        return node.main(world, bus, _clock(args), resume=args.resume, announce_after=args.announce_after or (),
                         batch_commands=args.batch_commands, shard=shard, team=args.team)


def cmd_recorder(args) -> int:
    from distrecon.nodes import recorder as node

    world, text = a.load(args)
    out = a.output_dir(Path(args.out))
    with _bus(args) as bus:
        return node.main(world, bus, out, text, _clock(args), a.faults_text(args), a.overrides(args),
                         owns_run=args.owns_run, gulp=args.gulp)


def cmd_channel(args) -> int:
    from distrecon.nodes import channel as node

    world, _ = a.load(args)
    with _bus(args) as bus:
        return node.main(world, bus, _clock(args), announce_after=args.announce_after or ())


def cmd_router(args) -> int:
    from distrecon.transport.router import serve

    return serve(args.listen, args.zenoh_config)


def cmd_bridge(args) -> int:
    from distrecon.bridges.ros2.bridge import RosSide, main

    world, _ = a.load(args)
    a.robot(args, world, args.robot)
    _require_ros2()
    try:
        ros = RosSide(namespace=_namespace(args), style=args.style, domain=_domain_id(args),
                      distro=args.ros_distro, cmd_type=args.cmd_type, cmd_topic=args.cmd_topic,
                      odom_topic=args.odom_topic, pose_topic=args.pose_topic, odom_frame=args.odom_frame,
                      frames=_frames(args), legacy_attachment=args.legacy_attachment,
                      connect=tuple(args.ros_connect or ()), mode=args.ros_mode, dds_config=_require_dds(args),
                      robot_wait=args.robot_wait)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return main(world, args.robot, a.session(args), args.run, ros, epoch=args.epoch, serve=args.serve)


def cmd_fake_robot(args) -> int:
    from distrecon.bridges.ros2 import fake

    world, _ = a.load(args)
    a.robot(args, world, args.robot)
    _require_ros2()
    domain, frames, dds_config = _domain_id(args), _frames(args), _require_dds(args)  # before the session opens
    options = dict(namespace=_namespace(args), style=args.style, domain=domain, distro=args.ros_distro,
                   cmd_type=args.cmd_type, frames=frames, log_path=args.log, echo=args.echo)
    if args.style == "dds":  # a plain DDS participant: no Zenoh
        from distrecon.bridges.ros2.codec import DdsQos
        from distrecon.bridges.ros2.dds import DdsBus

        try:
            bus = DdsBus(domain, dds_config, writer_qos=DdsQos(reliability=args.odom_reliability),
                         reader_qos=DdsQos(durability=args.cmd_durability))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        with bus:
            return fake.main(world, bus, args.robot, **options)
    with _bus(args) as bus:
        return fake.main(world, bus, args.robot, **options)


def _process_flags(p, announce: bool = True) -> None:
    """What every process verb takes after its own flags: overrides, --announce-after, session."""
    a.override_flags(p)
    if announce:
        a.announce_after_flag(p)
    a.session_flags(p)


def _ros_flags(p, commands: str) -> None:
    """The ROS 2 conventions a bridge and a fake robot share: domain, distribution, command
    type, frame ids of odometry. commands: how the verb uses cmd_vel (for the help)."""
    from distrecon.bridges.ros2.codec import CMD_TYPES, DEFAULT_CMD_TYPE, DISTROS, DOMAIN_ID_MAX

    p.add_argument("--domain-id", "--domain", dest="domain_id", metavar="N",
                   help=f"ROS_DOMAIN_ID, 0..{DOMAIN_ID_MAX}: the first part of rmw_zenoh keys "
                        "(default: the ROS_DOMAIN_ID environment variable, else 0)")
    p.add_argument("--ros-distro", choices=DISTROS, default=DISTROS[0],
                   help="jazzy: rmw_zenoh keys with RIHS01 type hashes (default); humble: rmw_zenoh_cpp for "
                        "Humble, TypeHashNotSupported in place of the hash")
    defaults = ", ".join(f"{t} on {d}" for d, t in DEFAULT_CMD_TYPE.items())
    p.add_argument("--cmd-type", choices=list(CMD_TYPES), default=None,
                   help=f"{commands} geometry_msgs/TwistStamped or Twist (default: the distribution's, {defaults}); "
                        "on rmw_zenoh the type is in the key: the wrong one reaches nothing")
    p.add_argument("--base-frame", default="base_link",
                   help="the robot's body frame: odometry's child_frame_id and TwistStamped's header.frame_id "
                        "(default base_link)")
    p.add_argument("--odom-frame-id", default="odom",
                   help="header.frame_id of the robot's nav_msgs/Odometry (default odom)")


def _dds_flags(p) -> None:
    """What the dds style adds: the Cyclone config."""
    p.add_argument("--dds-config", metavar="FILE",
                   help="--style dds: a Cyclone DDS config (XML) (default: CYCLONEDDS_URI, else loopback only)")


def add(sub) -> None:
    from distrecon.bridges.ros2.codec import DURABILITIES, RELIABILITIES, STYLES
    from distrecon.transport.router import DEFAULT_LISTEN

    p = sub.add_parser("world", help="the world process: simulate the robots, publish states, obey commands")
    a.world_arg(p)
    a.clock_flag(p)
    p.add_argument("--require", action="append", metavar="NAME",
                   help="also wait for this process before starting (e.g. recorder)")
    p.add_argument("--no-wait", action="store_true", help="start without waiting for the other processes")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (needs a display)")
    p.add_argument("--shards", type=a.positive_int, default=1, metavar="M",
                   help="wait for M coordinator shards, coordinator/0 ... (up --shards M sets it; default 1: "
                        "the one coordinator)")
    p.add_argument("--resume", action="store_true", help="take up a run under way from the recorder's last states")
    a.team_flag(p)
    a.override_flags(p)
    a.session_flags(p)
    p.set_defaults(func=cmd_world)

    p = sub.add_parser("agent", help="one robot's agent: its nominal patrol control and its data")
    a.world_arg(p)
    p.add_argument("--robot", required=True, action="append", help="robot id (repeat to host several agents)")
    a.clock_flag(p)
    a.gulp_flag(p)
    a.team_flag(p)
    _process_flags(p)
    p.set_defaults(func=cmd_agent)

    p = sub.add_parser("coordinator", help="the scheduler and the joint QP; publishes commands")
    a.world_arg(p)
    a.clock_flag(p)
    p.add_argument("--resume", action="store_true", help="take up the schedule from the recorder's last status")
    p.add_argument("--batch-commands", action="store_true",
                   help="with --batch: send a tick's commands as one batch, for a world process of this run "
                        "(up sets it when it runs the world; robot bridges get one command each)")
    a.team_flag(p)
    p.add_argument("--shard", metavar="I/M",
                   help="be shard I of M coordinator shards (0 <= I < M <= the robots; M > 1 needs runtime.aux = "
                        "direct): the sub-team's QP, shard 0 also the schedule (docs/design.md, section 8; up "
                        "--shards M starts them)")
    _process_flags(p)
    p.set_defaults(func=cmd_coordinator)

    p = sub.add_parser("channel", help="the auxiliary layer and the short-range mesh, with faults")
    a.world_arg(p)
    a.clock_flag(p)
    _process_flags(p)
    p.set_defaults(func=cmd_channel)

    p = sub.add_parser("recorder", help="record every message of a run into DIR/trace.mcap")
    a.world_arg(p)
    p.add_argument("--out", required=True, help="run directory")
    a.clock_flag(p, "noted in the trace; realtime: serve the run's epoch and end a run nobody ended")
    p.add_argument("--owns-run", action="store_true",
                   help="a run of robot bridges (no world): end it at its duration (up --without world sets it)")
    a.gulp_flag(p)
    a.override_flags(p)
    a.session_flags(p)
    p.set_defaults(func=cmd_recorder)

    p = sub.add_parser("router", help="a Zenoh router for multi-host setups (zenohd is not needed)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (default {DEFAULT_LISTEN}; repeatable)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="a Zenoh config file, used as is")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("bridge", help="a bridge that takes the world's place for one real robot")
    p.add_argument("kind", choices=("ros2",),
                   help="ros2: a ROS 2 robot over Zenoh (rmw_zenoh or zenoh-bridge-ros2dds) or DDS")
    a.world_arg(p)
    p.add_argument("--robot", required=True, help="the robot's id in the world file")
    p.add_argument("--namespace", help="the robot's ROS namespace (default: the robot id)")
    p.add_argument("--style", choices=STYLES, default=STYLES[0],
                   help="rmw_zenoh keys and attachments (default), zenoh-bridge-ros2dds keys, or dds: a DDS "
                        "participant in the robot's domain (Fast DDS, Cyclone DDS; the `dds` extra)")
    _dds_flags(p)
    p.add_argument("--robot-wait", type=a.positive_number, default=10.0, metavar="S",
                   help="--style dds: how long to wait for the robot's topics before failing (default 10 s)")
    _ros_flags(p, "publish commands as")
    p.add_argument("--cmd-topic", default="cmd_vel", help="the commands' topic (default cmd_vel)")
    p.add_argument("--odom-topic", default="odom", help="nav_msgs/Odometry topic (default odom)")
    p.add_argument("--pose-topic", help="use a geometry_msgs/PoseStamped topic (motion capture) instead of odometry")
    p.add_argument("--pose-frame-id", default="world",
                   help="header.frame_id of the --pose-topic poses: the world (motion-capture) frame (default world)")
    p.add_argument("--odom-frame", choices=("start", "world"), default="start",
                   help="start: the odometry frame starts at the robot's start pose of the world file (default); "
                        "world: the robot's odometry is already in the world frame")
    p.add_argument("--legacy-attachment", action="store_true", help="rmw_zenoh <= 0.2.3 (Jazzy) attachments")
    p.add_argument("--epoch", type=a.epoch, metavar="UNIX_S",
                   help="the run's t = 0 on this host's wall clock (default: ask the run's recorder)")
    p.add_argument("--serve", action="store_true",
                   help="run after run (a service): when a run ends, wait for the recorder's next one")
    p.add_argument("--ros-connect", action="append", metavar="ENDPOINT",
                   help="the robot's Zenoh network, if not the run's (repeatable)")
    p.add_argument("--ros-mode", choices=("peer", "client"), default="client", help="mode of that second session")
    a.override_flags(p)
    a.session_flags(p)
    p.set_defaults(func=cmd_bridge)

    p = sub.add_parser("fake-ros2-robot", help="a stand-in ROS 2 robot on Zenoh (for tests and dry runs)")
    a.world_arg(p, "world file (TOML): the robot's start pose")
    p.add_argument("--robot", required=True, help="robot id")
    p.add_argument("--namespace", help="ROS namespace (default: the robot id)")
    p.add_argument("--style", choices=STYLES, default=STYLES[0])
    _dds_flags(p)
    p.add_argument("--odom-reliability", choices=RELIABILITIES, default=RELIABILITIES[0],
                   help="--style dds: its odometry publisher's reliability (default reliable, ROS 2's default)")
    p.add_argument("--cmd-durability", choices=DURABILITIES, default=DURABILITIES[0],
                   help="--style dds: its cmd_vel subscription's durability (transient_local: a QoS no bridge "
                        "can match, for tests)")
    _ros_flags(p, "listen for commands as")
    p.add_argument("--log", metavar="FILE", help="append its ground truth to this JSON-lines file")
    p.add_argument("--echo", action="store_true",
                   help="also answer every command at once with an odometry carrying it (bench ros2)")
    a.override_flags(p)
    a.session_flags(p)
    p.set_defaults(func=cmd_fake_robot)
