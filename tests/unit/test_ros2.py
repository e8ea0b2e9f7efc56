"""ROS 2 over Zenoh, pinned: rmw_zenoh key expressions (Jazzy and Humble, any ROS_DOMAIN_ID) and
attachments, CDR bytes (Twist, TwistStamped), the mapping of odometry onto the world contract,
frame_id checks, and the fake robot's rmw_zenoh behaviour."""

from __future__ import annotations

import math
import struct

import pytest
from runtime_helpers import WORLDS

from distrecon.bridges.ros2 import codec as ros2
from distrecon.bridges.ros2.fake import FakeRos2Robot
from distrecon.world.load import load_world

# RIHS01 type hashes as rmw_zenoh robots use them on Jazzy (published values: `ros2 topic info
# --verbose` output, and rmw_zenoh clients that hard-code them, e.g. a TwistStamped cmd_vel key
# taken from a live robot); rosbags computes the same
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
TWIST_STAMPED_HASH = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
# rmw_zenoh_cpp for Humble (0.1.x) writes this constant where Jazzy writes the type hash
HUMBLE_HASH = "TypeHashNotSupported"


@pytest.fixture(scope="module")
def store():
    return ros2.typestore()


def test_rmw_zenoh_key_of_a_namespaced_cmd_vel(store):
    topic = ros2.Topic(ros2.topic_name("robot1", "cmd_vel"), ros2.TWIST)
    assert topic.key(store) == f"0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
    assert ros2.Topic("/robot1/cmd_vel", ros2.TWIST, domain=7).key(store).startswith("7/robot1/cmd_vel/")


def test_ros2dds_key_is_the_topic_name(store):
    assert ros2.Topic(ros2.topic_name("robot1", "odom"), ros2.ODOMETRY, style="ros2dds").key(store) == "robot1/odom"
    assert ros2.topic_name("robot1", "/tf") == "/tf" and ros2.topic_name("", "cmd_vel") == "/cmd_vel"


def test_attachment_bytes_are_rmw_zenohs():
    gid = bytes(range(16))
    att = ros2.attachment(7, gid, stamp_ns=123)
    assert att == struct.pack("<qq", 7, 123) + b"\x10" + gid  # int64, int64, LEB128 length, gid
    assert ros2.parse_attachment(att) == (7, 123, gid)


def test_attachments_are_zenohs_own_serialisation():
    """Our hand-written bytes (the codec imports no zenoh) are what zenoh-ext's serialiser writes."""
    from zenoh.ext import Int64, z_serialize

    gid = bytes(range(3, 19))
    assert ros2.attachment(-5, gid, stamp_ns=2**40) == z_serialize((Int64(-5), Int64(2**40), gid)).to_bytes()
    legacy = ("sequence_number", Int64(9), "source_timestamp", Int64(11), "source_gid", gid)
    assert ros2.attachment(9, gid, stamp_ns=11, legacy=True) == z_serialize(legacy).to_bytes()


def test_legacy_attachment_round_trips_and_garbage_is_no_attachment():
    gid = bytes(range(16, 32))
    legacy = ros2.attachment(3, gid, stamp_ns=99, legacy=True)
    assert legacy.startswith(b"\x0fsequence_number")
    assert ros2.parse_attachment(legacy) == (3, 99, gid)
    for bad in (None, b"", b"\x00" * 32, b"\x01" * 33 + b"x", b"\x0fsequence_number"):
        assert ros2.parse_attachment(bad) is None
    with pytest.raises(ValueError):
        ros2.attachment(1, b"short")


def test_twist_cdr_bytes(store):
    data = ros2.encode_twist(store, 0.5, -0.25)
    assert data == b"\x00\x01\x00\x00" + struct.pack("<6d", 0.5, 0, 0, 0, 0, -0.25)  # CDR LE header, 6 doubles
    assert ros2.decode_twist(store, data) == (0.5, -0.25)


def test_odometry_twist_is_turned_into_the_world_frame(store):
    data = ros2.encode_odometry(store, (1.0, 2.0, math.pi / 2), (0.4, 0.3), stamp=12.25)
    m = ros2.decode_odometry(store, data)
    assert m.pose == pytest.approx((1.0, 2.0, math.pi / 2))
    assert m.twist == pytest.approx((0.0, 0.4, 0.3), abs=1e-12)  # forward is +y at yaw 90 deg
    assert m.stamp == pytest.approx(12.25)


def test_yaw_of_quaternions():
    from types import SimpleNamespace as Q

    for yaw in (-3.0, -1.0, 0.0, 0.5, 2.9):
        q = Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        assert ros2.yaw_of(q) == pytest.approx(yaw)


def test_graph_tokens_name_the_node_and_its_topics(store):
    cmd = ros2.Topic("/r1/cmd_vel", ros2.TWIST)
    odom = ros2.Topic("/r1/odom", ros2.ODOMETRY)
    tokens = ros2.liveliness_tokens(store, "abc", "r1", "bridge", [cmd], [odom])
    assert tokens[0] == "@ros2_lv/0/abc/0/0/NN/%/%r1/bridge"
    assert tokens[1].startswith("@ros2_lv/0/abc/0/1/MP/%/%r1/bridge/%r1%cmd_vel/geometry_msgs::msg::dds_::Twist_/")
    assert "/MS/" in tokens[2] and "nav_msgs::msg::dds_::Odometry_" in tokens[2]


class NoBus:
    def subscribe_absolute(self, key, handler):
        self.key = key


def test_the_fake_robot_drops_twists_without_an_attachment_as_rmw_zenoh_does(store):
    robot = FakeRos2Robot(load_world(WORLDS / "lab3.toml"), NoBus(), "r1", "r1", cmd_type="twist")
    twist = ros2.encode_twist(store, 0.3, 0.1)
    robot._on_cmd("k", twist, None)
    assert robot.cmd == (0.0, 0.0) and robot.dropped_without_attachment == 1
    robot._on_cmd("k", twist, ros2.attachment(1, ros2.gid_for("x")))
    assert robot.cmd == (0.3, 0.1)
    robot._on_cmd("k", b"garbage", ros2.attachment(2, ros2.gid_for("x")))
    assert robot.cmd == (0.3, 0.1)  # garbage changes nothing


def test_odometry_frames_compose_and_invert():
    origin = (1.0, -2.0, 2.5)
    for pose in ((0.0, 0.0, 0.0), (0.5, 0.2, -1.0), (-3.0, 1.0, 3.1)):
        assert ros2.relative(origin, ros2.compose(origin, pose)) == pytest.approx(pose)
    assert ros2.compose((1.0, 1.0, math.pi / 2), (1.0, 0.0, 0.0)) == pytest.approx((1.0, 2.0, math.pi / 2))


def test_a_measurement_in_the_odometry_frame_is_moved_to_the_world_frame():
    m = ros2.Measured((1.0, 0.0, 0.0), (0.4, 0.0, 0.1), 3.0)  # 1 m ahead of where it started
    w = ros2.in_world(m, (2.0, 3.0, math.pi / 2))  # it started at (2, 3) facing +y
    assert w.pose == pytest.approx((2.0, 4.0, math.pi / 2))
    assert w.twist == pytest.approx((0.0, 0.4, 0.1), abs=1e-12) and w.stamp == 3.0


class RecordingRosBus:
    """The robot's ROS side, recording what the bridge sends (node-logic fake): (v, omega) of
    each command in `twists`, (key, payload) in `sent`. ros_type: the commands' type."""

    def __init__(self, store, ros_type=ros2.TWIST_STAMPED):
        self.store, self.ros_type, self.twists, self.sent = store, ros_type, [], []

    def publish_absolute(self, key, payload, attachment=None):
        self.sent.append((key, payload))
        self.twists.append(ros2.decode_cmd(self.store, self.ros_type, payload))

    def subscribe_absolute(self, key, handler):
        pass

    def token_absolute(self, key):
        pass

    def zid(self):
        return "0" * 32


def bridge_on(store, world_file="lab3.toml", duration=None, hub=None, **bridge_options):
    from distrecon.bridges.ros2.bridge import CmdVel, Ros2Bridge
    from distrecon.transport.bus import MemoryBus, MemoryHub

    world = load_world(WORLDS / world_file, overrides={"duration": duration} if duration else None)
    ros = RecordingRosBus(store)
    bridge = Ros2Bridge(world, MemoryBus(hub or MemoryHub()), CmdVel(ros, "r1", "r1"), "r1", "r1", **bridge_options)
    return bridge, ros, world


def test_a_bridge_leaves_its_robot_stopped_however_it_ends(store):
    import time

    from distrecon.bridges.ros2.bridge import STOP_REPEATS

    bridge, ros, _ = bridge_on(store)
    assert bridge.run(epoch=time.time() - 1e6) == 1  # that run is long over: refused
    assert ros.twists == [(0.0, 0.0)] * (2 * STOP_REPEATS)  # a stop before anything, a stop at the end


def test_a_bridge_scales_commands_to_the_robots_limits(store):
    """Wheel rims within the wheel speed limit, the control point within the speed limit, the
    curvature kept."""
    import math

    from distrecon.protocol import keys, schemas

    bridge, ros, world = bridge_on(store)
    bridge._on_cmd(keys.cmd("r1"), schemas.encode(schemas.command("r1", 1, 0.0, "unicycle", [5.0, 10.0], 1)))
    v, w = ros.twists[-1]
    u = world.unicycle
    assert max(abs(v + w * u.track_width / 2), abs(v - w * u.track_width / 2)) <= u.wheel_speed_limit + 1e-9
    assert math.hypot(v, u.projection * w) <= world.robots[0].speed_limit + 1e-9
    assert w / v == pytest.approx(2.0)  # the curvature kept
    assert bridge.gate.counters["commands_limited"] == 1


def test_the_recorder_ends_a_realtime_run_that_no_bridge_ends(tmp_path, monkeypatch):
    """The recorder owns a run of robot bridges: it ends it at its duration (a bridge never
    does); a run whose world announced itself but never ended it, END_DEADLINE s after."""
    import msgpack

    from distrecon.nodes import recorder as recorder_node
    from distrecon.nodes.base import Clock
    from distrecon.protocol import keys, schemas
    from distrecon.protocol.trace import open_trace
    from distrecon.transport.bus import MemoryBus, MemoryHub

    monkeypatch.setattr(recorder_node, "END_DEADLINE", 0.3)
    monkeypatch.setattr(recorder_node, "END_GRACE", 0.05)
    world = load_world(WORLDS / "lab3.toml", overrides={"duration": 0.1})
    for with_world, reason in ((False, "duration"), (True, "no_world_end")):
        hub = MemoryHub()
        out = tmp_path / reason
        node = recorder_node.RecorderNode(world, MemoryBus(hub), out, (WORLDS / "lab3.toml").read_text(),
                                          Clock("realtime"), owns_run=True)
        if with_world:
            start = schemas.run_start(1, node.epoch, world.ticks, world.control.dt)
            MemoryBus(hub).publish(keys.run_start(), msgpack.packb(start))
        assert node.run() == 0
        ends = [schemas.Decoder(world.ids).decode(p, schemas.RUN_END) for k, p in hub.published if k == keys.run_end()]
        assert [(e["reason"], e["header"]["robot"]) for e in ends] == [(reason, "recorder")]
        assert any(topic == keys.run_end() for topic, _ in open_trace(out).records())


def test_a_serving_bridge_skips_runs_that_are_over_and_serves_each_run_once(store):
    """--serve (the systemd unit): a run that is over is waited out, a run is served once, the
    robot is stopped between runs; without --serve a run that is over is refused."""
    import time

    from distrecon.nodes.base import RunClock
    from distrecon.protocol import keys, schemas
    from distrecon.transport.bus import MemoryHub

    hub = MemoryHub()
    bridge, ros, world = bridge_on(store, duration=5.0, hub=hub)  # the recorder's 0.2 s is what counts
    served = []
    answers = ["over", "next", "again"]  # a run that is over, the next run, that run again

    def epoch():
        if not answers:
            bridge.stop.set()
            return None
        answer = answers.pop(0)
        if answer == "next":
            served.append(RunClock(time.time() + 0.05, 0.2))
        return RunClock(time.time() - 1e6, 0.2) if answer == "over" else served[0]

    bridge.run_clock = epoch
    assert bridge.run(serve=True) == 0
    assert not any(k == keys.run_end() for k, _ in hub.published)  # a bridge never ends a run: its owner does
    finals = [schemas.Decoder(world.ids).decode(p) for k, p in hub.published if k == keys.node_status("bridge/r1")]
    assert sum(1 for m in finals if m["final"]) == 1  # the fresh run, served once
    assert ros.twists[-3:] == [(0.0, 0.0)] * 3 and not answers


def test_a_repeated_measurement_does_not_look_fresh(store):
    bridge, _, _ = bridge_on(store)
    odom = ros2.encode_odometry(store, (1.0, 2.0, 0.0), (0.0, 0.0), 100.0)
    bridge._on_ros(odom)
    first = bridge.latest_rx
    bridge._on_ros(odom)  # a driver republishing a frozen measurement
    assert bridge.latest_rx == first and bridge.counters["ros_not_newer"] == 1
    bridge._on_ros(ros2.encode_odometry(store, (1.1, 2.0, 0.0), (0.0, 0.0), 100.05))
    assert bridge.latest_rx > first and bridge.counters["ros_measurements"] == 2
    bridge._on_ros(ros2.encode_odometry(store, (1.2, 2.0, 0.0), (0.0, 0.0), 3.0))  # the driver restarted
    assert bridge.counters["ros_measurements"] == 3 and bridge.counters["ros_stamp_resets"] == 1


@pytest.mark.parametrize("verb,flags,env,message", [
    ("bridge", ["--namespace", "team//r1"], {}, "is not a ROS 2 topic name"),
    ("bridge", ["--odom-topic", "odom*"], {}, "is not a ROS 2 topic name"),
    ("bridge", ["--epoch", "nan"], {}, "expected a UNIX time in seconds"),
    ("bridge", ["--zenoh-config", "/nonexistent/bridge.json5"], {}, "not a usable Zenoh config"),
    ("bridge", ["--zenoh-config", "deploy/local/peer.json5", "--mode", "client"], {}, "--zenoh-config is used as is"),
    ("bridge", ["--connect", "garbage"], {}, "bad --connect endpoint"),
    ("bridge", ["--domain-id", "233"], {}, "--domain-id '233': expected a ROS domain id, an integer 0..232"),
    ("bridge", ["--domain-id", "-1"], {}, "expected a ROS domain id, an integer 0..232"),
    ("bridge", [], {"ROS_DOMAIN_ID": "seven"}, "ROS_DOMAIN_ID (environment) 'seven': expected a ROS domain id"),
    ("bridge", ["--cmd-type", "twiststamped"], {}, "argument --cmd-type: invalid choice"),
    ("bridge", ["--ros-distro", "iron"], {}, "argument --ros-distro: invalid choice"),
    ("bridge", ["--odom-frame-id", "/odom"], {}, "--odom-frame-id '/odom' is not a tf2 frame id"),
    ("bridge", ["--pose-frame-id", "my world"], {}, "--pose-frame-id 'my world' is not a tf2 frame id"),
    ("fake-ros2-robot", ["--domain-id", "300"], {}, "--domain-id '300': expected a ROS domain id"),
    ("fake-ros2-robot", ["--base-frame", ""], {}, "--base-frame '' is not a tf2 frame id"),
    ("bridge", ["--style", "dds", "--ros-connect", "tcp/127.0.0.1:7447"], {}, "--ros-connect is a Zenoh network"),
    ("bridge", ["--style", "dds", "--dds-config", "/nonexistent/c.xml"], {}, "--dds-config /nonexistent/c.xml: No such"),
    ("bridge", ["--style", "dds", "--dds-config", "deploy/local/peer.json5"], {}, "Cyclone DDS refused its configuration"),
    ("bridge", ["--style", "dds", "--robot-wait", "0"], {}, "argument --robot-wait: expected a number > 0"),
    ("bridge", ["--style", "dds"], {"CYCLONEDDS_URI": "file:///nonexistent/c.xml"}, "Cyclone DDS could not join domain 0"),
    ("fake-ros2-robot", ["--style", "dds", "--odom-reliability", "sometimes"], {}, "--odom-reliability: invalid choice"),
    ("fake-ros2-robot", ["--style", "dds", "--domain-id", "233"], {}, "--domain-id '233': expected a ROS domain id"),
    ("bridge", ["--namespace", ""], {}, "--namespace '': use / for the root namespace"),
    ("fake-ros2-robot", ["--namespace", ""], {}, "--namespace '': use / for the root namespace"),
    ("bridge", ["--namespace", "/a/b/"], {}, "--namespace '/a/b/': a ROS 2 namespace does not end with / (use '/a/b')"),
    ("fake-ros2-robot", ["--style", "dds", "--namespace", "a/"], {}, "does not end with / (use 'a')"),
    ("bridge", ["--style", "dds", "--robot-wait", "1e9"], {}, "--robot-wait 1000000000.0: expected seconds > 0, at most 3600"),
    # Cyclone SIGABRTs on a peer it cannot resolve, and ignores a <Domain> of another id (its
    # defaults then: any interface, multicast): both refused before Cyclone reads the config
    ("bridge", ["--style", "dds", "--domain-id", "117", "--dds-config", "{tmp}/bad-peer.xml"], {},
     "--dds-config: DDS peer 'not-an-ip': expected an IP address literal"),
    ("fake-ros2-robot", ["--style", "dds", "--domain-id", "117", "--dds-config", "{tmp}/v6-peer.xml"], {},
     "DDS peer '::1' is IPv6, the DDS interfaces IPv4"),
    ("bridge", ["--style", "dds", "--domain-id", "117", "--dds-config", "{tmp}/domain-0.xml"], {},
     "--dds-config has no <Domain> for DDS domain 117 (ids: '0')"),
    ("fake-ros2-robot", ["--style", "dds", "--dds-config", "{tmp}/domain-0.xml"], {"ROS_DOMAIN_ID": "117"},
     "has no <Domain> for DDS domain 117"),
    ("bridge", ["--style", "dds", "--domain-id", "117"], {"CYCLONEDDS_URI": "file://{tmp}/domain-0.xml"},
     "CYCLONEDDS_URI's {tmp}/domain-0.xml has no <Domain> for DDS domain 117"),
    ("fake-ros2-robot", ["--style", "dds", "--domain-id", "117"], {"CYCLONEDDS_URI": "{tmp}/bad-peer.xml"},
     "DDS peer 'not-an-ip'"),
    ("bridge", ["--style", "dds", "--domain-id", "117"], {"CYCLONEDDS_URI": "<CycloneDDS><Domain id='0'/></CycloneDDS>"},
     "CYCLONEDDS_URI's inline XML has no <Domain> for DDS domain 117"),
])
def test_bad_bridge_flags_are_one_line_and_exit_2(verb, flags, env, message, monkeypatch, capsys, tmp_path):
    """In process (the same main() as the command; no session opens for a bad flag). {tmp}: a
    directory of Cyclone configs: bad-peer.xml, v6-peer.xml (for any domain), domain-0.xml."""
    from distrecon.cli import main
    from runtime_helpers import ROOT

    peer = '<Domain id="any"><Discovery><Peers><Peer address="{}"/></Peers></Discovery></Domain>'
    for name, body in (("bad-peer", peer.format("not-an-ip")), ("v6-peer", peer.format("::1")),
                       ("domain-0", '<Domain id="0"><General><AllowMulticast>false</AllowMulticast></General></Domain>')):
        (tmp_path / f"{name}.xml").write_text(f'<CycloneDDS xmlns="https://cdds.io/config">{body}</CycloneDDS>')
    flags, message = [f.replace("{tmp}", str(tmp_path)) for f in flags], message.replace("{tmp}", str(tmp_path))
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    monkeypatch.delenv("CYCLONEDDS_URI", raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value.replace("{tmp}", str(tmp_path)))
    kind = ["ros2"] if verb == "bridge" else []
    try:
        code = main([verb, *kind, str(WORLDS / "lab3.toml"), "--robot", "r1", "--run", "flags-test", *flags])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err, err
    assert message in err.strip().splitlines()[-1], err  # argparse prints its usage first


# --- ROS 2 conventions: command types, distributions, domains, frames --------------------------------


def test_twist_stamped_cdr_bytes(store):
    """Header (int32 sec, uint32 nanosec, a CDR string: uint32 length with its NUL, the bytes),
    padding to the doubles' 8-byte alignment, then the Twist's 6 doubles."""
    data = ros2.encode_twist_stamped(store, 0.5, -0.25, stamp=12.5, frame_id="base_link")
    assert data == (b"\x00\x01\x00\x00" + struct.pack("<iII", 12, 500_000_000, 10) + b"base_link\x00"
                    + b"\x00\x00" + struct.pack("<6d", 0.5, 0, 0, 0, 0, -0.25))
    assert ros2.decode_twist_stamped(store, data) == (0.5, -0.25, 12.5, "base_link")
    assert ros2.decode_cmd(store, ros2.TWIST_STAMPED, data) == (0.5, -0.25)
    humble = ros2.typestore("humble")  # the same definitions, the same bytes
    assert ros2.encode_twist_stamped(humble, 0.5, -0.25, stamp=12.5) == data
    assert ros2.encode_cmd(humble, ros2.TWIST, 0.5, -0.25) == ros2.encode_twist(store, 0.5, -0.25)


def test_the_type_hashes_are_the_published_ones(store):
    assert store.hash_rihs01(ros2.TWIST) == TWIST_HASH
    assert store.hash_rihs01(ros2.TWIST_STAMPED) == TWIST_STAMPED_HASH
    assert store.hash_rihs01(ros2.ODOMETRY) == ODOMETRY_HASH


@pytest.mark.parametrize("options,key", [
    ({}, f"0/r1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{TWIST_STAMPED_HASH}"),  # Jazzy's default
    ({"cmd_type": "twist"}, f"0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"),
    ({"distro": "humble"}, f"0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{HUMBLE_HASH}"),  # Humble's default
    ({"distro": "humble", "cmd_type": "twist_stamped", "domain": 42},
     f"42/r1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{HUMBLE_HASH}"),
    ({"domain": 232}, f"232/r1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{TWIST_STAMPED_HASH}"),
    ({"distro": "humble", "style": "ros2dds"}, "r1/cmd_vel"),  # zenoh-bridge-ros2dds: no type in the key
])
def test_cmd_vel_keys_by_distribution_type_and_domain(store, options, key):
    from distrecon.bridges.ros2.bridge import CmdVel

    cmd = CmdVel(RecordingRosBus(store), "r1", "r1", **options)
    assert cmd.key == key


def test_odometry_keys_and_graph_tokens_by_distribution(store):
    jazzy = ros2.Topic("/r1/odom", ros2.ODOMETRY, domain=3)
    humble = ros2.Topic("/r1/odom", ros2.ODOMETRY, domain=3, distro="humble")
    assert jazzy.key(store) == f"3/r1/odom/nav_msgs::msg::dds_::Odometry_/{ODOMETRY_HASH}"
    assert humble.key(store) == f"3/r1/odom/nav_msgs::msg::dds_::Odometry_/{HUMBLE_HASH}"
    cmd = ros2.Topic("/r1/cmd_vel", ros2.TWIST, domain=3, distro="humble")
    tokens = ros2.liveliness_tokens(store, "abc", "r1", "bridge", [cmd], [humble], domain=3)
    assert tokens == ["@ros2_lv/3/abc/0/0/NN/%/%r1/bridge",
                      f"@ros2_lv/3/abc/0/1/MP/%/%r1/bridge/%r1%cmd_vel/geometry_msgs::msg::dds_::Twist_/{HUMBLE_HASH}"
                      "/::,10:,:,:,,",
                      f"@ros2_lv/3/abc/0/2/MS/%/%r1/bridge/%r1%odom/nav_msgs::msg::dds_::Odometry_/{HUMBLE_HASH}"
                      "/::,10:,:,:,,"]
    jazzy_tokens = ros2.liveliness_tokens(store, "abc", "r1", "bridge", [], [jazzy], domain=3)
    assert jazzy_tokens[1].endswith(f"/nav_msgs::msg::dds_::Odometry_/{ODOMETRY_HASH}/::,10:,:,:,,")


def test_a_twist_stamped_command_carries_the_hosts_time_and_the_base_frame(store):
    import time

    from distrecon.bridges.ros2.bridge import CmdVel

    ros = RecordingRosBus(store)
    before = time.time()
    CmdVel(ros, "r1", "r1", base_frame="r1/base_footprint").send(0.2, 0.1)
    v, w, stamp, frame = ros2.decode_twist_stamped(store, ros.sent[-1][1])
    assert (v, w, frame) == (0.2, 0.1, "r1/base_footprint")
    assert before - 1e-6 <= stamp <= time.time() + 1e-6


@pytest.mark.parametrize("options,message", [
    ({"domain": 233}, "expected an integer 0..232"),
    ({"domain": -1}, "expected an integer 0..232"),
    ({"distro": "iron"}, "must be one of jazzy, humble"),
    ({"cmd_type": "twist_stampd"}, "must be one of twist, twist_stamped"),
    ({"base_frame": "/base_link"}, "is not a tf2 frame id"),
])
def test_bad_ros_options_are_value_errors(store, options, message):
    from distrecon.bridges.ros2.bridge import CmdVel

    with pytest.raises(ValueError, match=message):
        CmdVel(RecordingRosBus(store), "r1", "r1", **options)


def test_ros_domain_id_is_read_from_the_environment(monkeypatch):
    from types import SimpleNamespace

    from distrecon.cli.processes import _domain_id
    from distrecon.errors import UsageError

    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert _domain_id(SimpleNamespace(domain_id=None)) == 0
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    assert _domain_id(SimpleNamespace(domain_id=None)) == 17
    assert _domain_id(SimpleNamespace(domain_id="5")) == 5  # the flag wins
    monkeypatch.setenv("ROS_DOMAIN_ID", "233")
    with pytest.raises(UsageError, match="ROS_DOMAIN_ID"):
        _domain_id(SimpleNamespace(domain_id=None))


def test_measurements_in_the_wrong_frame_are_refused_counted_and_logged_at_a_limited_rate(store, caplog):
    bridge, _, _ = bridge_on(store)
    with caplog.at_level("WARNING", logger="distrecon.bridges.ros2.bridge"):
        for k in range(3):  # a driver publishing in the map frame
            bridge._on_ros(ros2.encode_odometry(store, (1.0, 2.0, 0.0), (0.0, 0.0), 100.0 + k, frame_id="map"))
    assert bridge.latest is None and bridge.counters["rejected.ros_frame_id"] == 3
    assert len([r for r in caplog.records if "header.frame_id 'map'" in r.getMessage()]) == 1
    bridge._on_ros(ros2.encode_odometry(store, (1.0, 2.0, 0.0), (0.0, 0.0), 104.0, child="base_footprint"))
    assert bridge.latest is None and bridge.counters["rejected.ros_child_frame_id"] == 1
    bridge._on_ros(ros2.encode_odometry(store, (1.0, 2.0, 0.0), (0.0, 0.0), 105.0))  # odom -> base_link
    assert bridge.latest is not None and bridge.counters["ros_measurements"] == 1


def test_motion_capture_poses_must_be_in_the_world_frame(store):
    bridge, _, _ = bridge_on(store, pose_topic="pose", frames=ros2.Frames(world="mocap"))
    bridge._on_ros(ros2.encode_pose_stamped(store, (1.0, 2.0, 0.5), 10.0, frame_id="world"))
    assert bridge.latest is None and bridge.counters["rejected.ros_frame_id"] == 1
    bridge._on_ros(ros2.encode_pose_stamped(store, (1.0, 2.0, 0.5), 11.0, frame_id="mocap"))
    assert bridge.latest.pose == pytest.approx((1.0, 2.0, 0.5)) and bridge.latest.frame_id == "mocap"


@pytest.mark.parametrize("bridge_options,robot_options,received", [
    ({}, {}, True),  # Jazzy, TwistStamped on both sides
    ({"cmd_type": "twist"}, {}, False),  # Twist to a TwistStamped driver: another key, nothing arrives
    ({}, {"cmd_type": "twist"}, False),
    ({"distro": "humble", "cmd_type": "twist_stamped"}, {}, False),  # no type hash: another key
    ({"domain": 3}, {}, False),  # another ROS_DOMAIN_ID
    ({"distro": "humble", "domain": 3}, {"distro": "humble", "domain": 3}, True),
])
def test_a_command_of_another_type_distribution_or_domain_reaches_nothing(store, bridge_options, robot_options,
                                                                         received):
    """The documented failure mode: on rmw_zenoh the type (and its hash) and the domain are in
    the key, so a mismatch is silence, not an error: the robot never hears a command."""
    from distrecon.bridges.ros2.bridge import CmdVel
    from distrecon.transport.bus import MemoryBus, MemoryHub

    hub = MemoryHub()
    robot = FakeRos2Robot(load_world(WORLDS / "lab3.toml"), MemoryBus(hub), "r1", "r1", **robot_options)
    CmdVel(MemoryBus(hub), "r1", "r1", **bridge_options).send(0.3, 0.1)  # the memory bus delivers at once
    assert (robot.cmds_received, robot.cmd) == ((1, (0.3, 0.1)) if received else (0, (0.0, 0.0)))


def test_a_bridge_and_a_fake_robot_agree_in_humble_mode_with_a_domain_and_own_frames(store):
    """Round trip over the memory bus: the bridge's Twist reaches the fake robot, whose odometry
    (its frames) reaches the bridge and is taken."""
    import threading

    from distrecon.bridges.ros2.bridge import CmdVel, Ros2Bridge
    from distrecon.transport.bus import MemoryBus, MemoryHub

    world = load_world(WORLDS / "lab3.toml")
    hub, frames = MemoryHub(), ros2.Frames(odom="r1/odom", base="r1/base_footprint")
    robot = FakeRos2Robot(world, MemoryBus(hub), "r1", "r1", domain=9, distro="humble", frames=frames)
    cmd_vel = CmdVel(MemoryBus(hub), "r1", "r1", domain=9, distro="humble", base_frame=frames.base)
    bridge = Ros2Bridge(world, MemoryBus(MemoryHub()), cmd_vel, "r1", "r1", frames=frames)
    assert cmd_vel.key == f"9/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{HUMBLE_HASH}"
    assert bridge.measured.key(store) == f"9/r1/odom/nav_msgs::msg::dds_::Odometry_/{HUMBLE_HASH}"
    cmd_vel.send(0.2, 0.0)
    assert robot.cmd == (0.2, 0.0)
    runner = threading.Thread(target=robot.run)
    runner.start()
    try:
        while bridge.latest is None:  # waiting on the robot's odometry, not on a clock
            ev = bridge.next_event(5.0)
            assert ev is not None, "no odometry from the fake robot"
            if ev[0] == "msg" and ev[1] == "\0ros":
                bridge._on_ros(ev[2])
    finally:
        robot.stop.set()
        runner.join(5)
    assert bridge.counters["ros_measurements"] == 1 and not any(k.startswith("rejected.") for k in bridge.counters)
    assert (bridge.latest.frame_id, bridge.latest.child_frame_id) == ("r1/odom", "r1/base_footprint")


def test_a_dds_bridge_logs_each_qos_mismatch_of_its_run_once_and_counts_it(store, caplog):
    """Over DDS a mismatch that appears during the run (someone's transient-local echo of
    cmd_vel) is one ERROR line each, never repeated, and counted; the run goes on."""
    import logging

    from distrecon.bridges.ros2.bridge import CmdVel, Ros2Bridge
    from distrecon.transport.bus import MemoryBus, MemoryHub

    class DdsRecordingBus(RecordingRosBus):
        def __init__(self, store):
            super().__init__(store)
            self.told = []

        def problems(self):
            return list(self.told)

        def matched(self, key):
            return 1

    world = load_world(WORLDS / "lab3.toml")
    ros = DdsRecordingBus(store)
    bridge = Ros2Bridge(world, MemoryBus(MemoryHub()), CmdVel(ros, "r1", "r1", style="dds"), "r1", "r1")
    assert ros.sent == [] and bridge.measured.key(store) == "rt/r1/odom#nav_msgs::msg::dds_::Odometry_"
    ros.told.append("a subscription on rt/r1/cmd_vel (...) requests a DURABILITY this side cannot match (...)")
    with caplog.at_level(logging.ERROR, logger="distrecon.bridges.ros2.bridge"):
        for k in range(3):
            bridge._tick(k, k * world.control.dt)
    assert [r.getMessage() for r in caplog.records] == [f"bridge r1: {ros.told[0]}"]
    assert bridge.counters["ros_qos_mismatches"] == 1
    assert ros.sent[-1][0] == "rt/r1/cmd_vel#geometry_msgs::msg::dds_::TwistStamped_"  # the stop stream went on


def test_a_bridge_sends_the_watchdogs_stop_at_once_and_once(store):
    """The bridge asks its gate (next_deadline, watchdog) and never reads its arrays: the zero
    goes on cmd_vel the moment the command's cmd_timeout has passed, not again until it changes."""
    from distrecon.protocol import keys, schemas

    bridge, ros, world = bridge_on(store)
    bridge._on_cmd(keys.cmd("r1"), schemas.encode(schemas.command("r1", 1, 0.0, "unicycle", [0.1, 0.2], 1)))
    assert ros.twists[-1] == pytest.approx((0.1, 0.2)) and not bridge.gate.held(bridge.index)
    due = bridge.gate.next_deadline(bridge.index)
    sent = len(ros.twists)
    bridge._watchdog(due - 1e-3)
    assert len(ros.twists) == sent
    bridge._watchdog(due + 1e-3)
    assert ros.twists[sent:] == [(0.0, 0.0)] and bridge.counters["watchdog_stops"] == 1
    bridge._watchdog(due + 1.0)
    assert len(ros.twists) == sent + 1


def test_a_dds_robot_whose_endpoints_go_away_is_told_once_counted_and_its_return_told(store, caplog):
    """The bridge's watch of its robot's endpoints (the match counts of its cmd_vel writer and its
    odometry reader, polled each tick): one WARNING per loss naming the topics and the time,
    counted as robot_lost; INFO when they are back."""
    import logging

    bridge, _, _ = bridge_on(store)
    counts = {}
    bridge.ros_bus.matched = lambda key: counts.get(key, 0)
    bridge.epoch = 1.7e9
    cmd, odom = bridge.cmd_vel.key, bridge.measured.key(bridge.store)
    with caplog.at_level(logging.INFO, logger="distrecon.bridges.ros2.bridge"):
        for t, (c, o) in enumerate([(1, 1), (1, 1), (0, 0), (0, 0), (1, 1), (1, 0), (1, 0)]):
            counts[cmd], counts[odom] = c, o
            bridge._watch_robot(float(t))
    told = [(r.levelname, r.getMessage()) for r in caplog.records if "went away" in r.getMessage()
            or "is back" in r.getMessage()]
    assert told == [
        ("WARNING", "bridge r1: the robot's cmd_vel subscription of /r1/cmd_vel and publisher of /r1/odom went away "
                    "at run time 2.00 s (22:13:22 UTC): is the robot up?"),
        ("INFO", "bridge r1: the robot's cmd_vel subscription of /r1/cmd_vel and publisher of /r1/odom is back at "
                 "run time 4.00 s"),
        ("WARNING", "bridge r1: the robot's publisher of /r1/odom went away at run time 5.00 s (22:13:25 UTC): is "
                    "the robot up?")], told
    assert bridge.counters["robot_lost"] == 2


def test_the_root_namespace_is_slash_and_a_namespace_is_checked_once():
    assert ros2.check_namespace("/") == "/" and ros2.topic_name("/", "cmd_vel") == "/cmd_vel"
    assert ros2.check_namespace("/a/b") == "/a/b" and ros2.check_namespace("r1") == "r1"
    for bad in ("", "/a/b/", "r1/"):
        with pytest.raises(ValueError, match="--namespace"):
            ros2.check_namespace(bad)


def test_the_ros2_bench_pools_every_rounds_samples_per_style(monkeypatch):
    """by_style.p50_ms is the median of all of a style's round trips, not one round's."""
    from distrecon.bridges.ros2 import roundtrip
    from distrecon.stats import p50_p99_ms

    rounds = iter([[0.001] * 5, [0.010] * 20, [0.002] * 5, [0.020] * 5, [0.003] * 20, [0.030] * 5])

    def one(world_path, style, count, period):
        rtt = next(rounds)
        return {"style": style, "commands": count, "answered": len(rtt), "lost": 0, **p50_p99_ms(rtt)}, rtt

    monkeypatch.setattr(roundtrip, "_one", one)
    result = roundtrip.measure("lab3.toml", seconds=1.0, rounds=3)
    by_style = result["by_style"]
    assert by_style["rmw_zenoh"]["p50_ms"] == pytest.approx(3.0)  # 20 of its 30 samples: not the rounds' middle 2
    assert by_style["dds"]["p50_ms"] == pytest.approx(10.0)
    assert [c["round"] for c in result["rounds"]] == [0, 0, 1, 1, 2, 2]
