"""ROS 2 over DDS, pinned against code we did not write: every message the DDS bridge writes
(Twist, TwistStamped) or reads (Odometry, PoseStamped) is the same CDR (XCDR1, CDR_LE) whether
Cyclone DDS serialises it from our DDS types or rosbags from ROS 2's message definitions, for any
value; ROS 2's names and default QoS; the loopback-only Cyclone config; the DDS bus's handling
of bytes no type of ours can read."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from distrecon.bridges.ros2 import codec as ros2

dds_types = pytest.importorskip("distrecon.bridges.ros2.dds_types")  # the `dds` extra (in `test`)

FLOATS = st.floats(allow_nan=False, width=64)  # NaN has no one byte pattern: finite, +-inf, -0.0, subnormals
SEC = st.integers(-2**31, 2**31 - 1)
NANOSEC = st.integers(0, 2**32 - 1)
FRAME = st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=40)


@pytest.fixture(scope="module")
def store():
    return ros2.typestore()


def rosbags_header(store, sec, nanosec, frame_id):
    T = store.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                    frame_id=frame_id)


def dds_header(sec, nanosec, frame_id):
    return dds_types.Header(stamp=dds_types.Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def test_topic_and_type_names_are_ros_2s_on_dds(store):
    assert ros2.Topic(ros2.topic_name("ns", "cmd_vel"), ros2.TWIST, "dds").key(store) == \
        "rt/ns/cmd_vel#geometry_msgs::msg::dds_::Twist_"
    assert ros2.Topic(ros2.topic_name("a/b", "/odom"), ros2.ODOMETRY, "dds").key(store) == \
        "rt/odom#nav_msgs::msg::dds_::Odometry_"
    assert ros2.split_dds_key("rt/r1/odom#nav_msgs::msg::dds_::Odometry_") == \
        ("rt/r1/odom", "nav_msgs::msg::dds_::Odometry_")
    with pytest.raises(ValueError):
        ros2.split_dds_key("rt/r1/odom")
    # every type the bridge puts on a topic has rosidl's DDS name and is final (XCDR1)
    for ros_type in (ros2.TWIST, ros2.TWIST_STAMPED, ros2.ODOMETRY, ros2.POSE_STAMPED):
        cls = dds_types.BY_ROS_TYPE[ros_type]
        assert cls.__idl_typename__ == ros2.dds_type_name(ros_type)
        assert cls.__idl_annotations__["extensibility"] == "final"


IDL_OF = {"float64": "'float64'", "int32": "'int32'", "uint32": "'uint32'", "string": "<class 'str'>"}


def test_every_dds_type_is_the_ros_2_message_definition_field_for_field(store):
    """What DDS discovery announces of our types (XTypes type information: member names, order
    and types, a peer checks them): rosbags' ROS 2 message definitions, member for member,
    nested types by their own DDS types, arrays of their length."""
    import dataclasses
    import typing

    from rosbags.typesys.base import Nodetype

    for ros_type, cls in dds_types.BY_ROS_TYPE.items():
        _, fields = store.fielddefs[ros_type]
        hints = typing.get_type_hints(cls, include_extras=True)
        assert [f.name for f in dataclasses.fields(cls)] == [name for name, _ in fields], ros_type
        for name, (kind, detail) in fields:
            hint = hints[name]
            if kind == Nodetype.NAME:  # a nested message
                assert hint is dds_types.BY_ROS_TYPE[detail], (ros_type, name)
            elif kind == Nodetype.BASE:
                assert IDL_OF[detail[0]] in repr(hint), (ros_type, name, hint)
            else:  # a fixed-size array (covariance)
                assert kind == Nodetype.ARRAY and detail == ((Nodetype.BASE, ("float64", 0)), 36), (ros_type, name)
                assert repr(hint).endswith("array[float64, 36]]"), (ros_type, name, hint)


def test_the_default_qos_is_ros_2s_and_the_measurements_are_read_best_effort():
    assert (ros2.COMMAND_QOS.reliability, ros2.COMMAND_QOS.durability, ros2.COMMAND_QOS.depth) == \
        ("reliable", "volatile", 10)  # rmw_qos_profile_default
    assert ros2.MEASURED_QOS.reliability == "best_effort" and ros2.MEASURED_QOS.durability == "volatile"
    assert str(ros2.COMMAND_QOS) == "reliable, volatile, keep last 10"
    for bad in (dict(reliability="sometimes"), dict(durability="persistent"), dict(depth=0), dict(depth=True)):
        with pytest.raises(ValueError):
            ros2.DdsQos(**bad)


@settings(max_examples=200, deadline=None)
@given(v=FLOATS, w=FLOATS, sec=SEC, nanosec=NANOSEC, frame=FRAME)
def test_commands_are_the_same_cdr_from_cyclone_and_from_rosbags(store, v, w, sec, nanosec, frame):
    """What the bridge writes: Cyclone's bytes of our DDS types built from the values, rosbags'
    bytes of the ROS 2 message built from the same values, and the bytes that leave the bridge
    (rosbags' CDR through our DDS type, as DdsBus.publish_absolute does) are one byte string."""
    V3, T = dds_types.Vector3, store.types
    twist = dds_types.Twist(linear=V3(x=v), angular=V3(z=w))
    reference = bytes(store.serialize_cdr(ros2._twist(store, v, w), ros2.TWIST))
    assert twist.serialize() == reference == dds_types.Twist.deserialize(reference).serialize()
    assert reference[:4] == b"\x00\x01\x00\x00"  # CDR_LE: XCDR1, as rmw_cyclonedds and rmw_fastrtps write
    stamped = dds_types.TwistStamped(header=dds_header(sec, nanosec, frame), twist=twist)
    ref = T[ros2.TWIST_STAMPED](header=rosbags_header(store, sec, nanosec, frame), twist=ros2._twist(store, v, w))
    reference = bytes(store.serialize_cdr(ref, ros2.TWIST_STAMPED))
    assert stamped.serialize() == reference == dds_types.TwistStamped.deserialize(reference).serialize()


@settings(max_examples=200, deadline=None)
@given(pose=st.tuples(FLOATS, FLOATS, FLOATS, FLOATS, FLOATS, FLOATS, FLOATS),
       twist=st.tuples(FLOATS, FLOATS, FLOATS, FLOATS, FLOATS, FLOATS),
       covariance=st.lists(FLOATS, min_size=36, max_size=36), sec=SEC, nanosec=NANOSEC, frame=FRAME, child=FRAME)
def test_measurements_are_the_same_cdr_from_cyclone_and_from_rosbags(store, pose, twist, covariance, sec, nanosec,
                                                                    frame, child):
    """What the bridge reads: a robot's Odometry and PoseStamped, any value, are the same bytes
    from Cyclone and rosbags, and read back through our DDS types unchanged (DdsBus hands the
    bridge's codec Cyclone's bytes of the sample it received)."""
    import numpy as np

    T = store.types
    px, py, pz, qx, qy, qz, qw = pose
    rb_pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=px, y=py, z=pz),
                                          orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    V3 = T["geometry_msgs/msg/Vector3"]
    rb_twist = T[ros2.TWIST](linear=V3(x=twist[0], y=twist[1], z=twist[2]), angular=V3(x=twist[3], y=twist[4],
                                                                                          z=twist[5]))
    cov = np.array(covariance, dtype=np.float64)
    rb = T[ros2.ODOMETRY](header=rosbags_header(store, sec, nanosec, frame), child_frame_id=child,
                          pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=rb_pose, covariance=cov),
                          twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=rb_twist, covariance=cov[::-1].copy()))
    reference = bytes(store.serialize_cdr(rb, ros2.ODOMETRY))
    d = dds_types
    dd_pose = d.Pose(position=d.Point(x=px, y=py, z=pz), orientation=d.Quaternion(x=qx, y=qy, z=qz, w=qw))
    dd_twist = d.Twist(linear=d.Vector3(*twist[:3]), angular=d.Vector3(*twist[3:]))
    odom = d.Odometry(header=dds_header(sec, nanosec, frame), child_frame_id=child,
                      pose=d.PoseWithCovariance(pose=dd_pose, covariance=list(covariance)),
                      twist=d.TwistWithCovariance(twist=dd_twist, covariance=list(covariance[::-1])))
    assert odom.serialize() == reference == d.Odometry.deserialize(reference).serialize()
    rb_ps = T[ros2.POSE_STAMPED](header=rosbags_header(store, sec, nanosec, frame), pose=rb_pose)
    reference = bytes(store.serialize_cdr(rb_ps, ros2.POSE_STAMPED))
    ps = d.PoseStamped(header=dds_header(sec, nanosec, frame), pose=dd_pose)
    assert ps.serialize() == reference == d.PoseStamped.deserialize(reference).serialize()


def test_the_codecs_messages_cross_the_dds_types_unchanged(store):
    """The bridge's own messages (codec.py), as the DDS bus carries them, byte for byte."""
    cases = [(ros2.TWIST, ros2.encode_twist(store, 0.3, -0.2)),
             (ros2.TWIST_STAMPED, ros2.encode_twist_stamped(store, 0.3, -0.2, 1.7e9 + 0.25, "base_footprint")),
             (ros2.ODOMETRY, ros2.encode_odometry(store, (1.0, -2.0, 0.5), (0.2, 0.1), 1.7e9, "odom", "base")),
             (ros2.POSE_STAMPED, ros2.encode_pose_stamped(store, (1.0, -2.0, 0.5), 1.7e9, "world"))]
    for ros_type, data in cases:
        assert dds_types.BY_ROS_TYPE[ros_type].deserialize(data).serialize() == data, ros_type


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=800))
def test_any_bytes_on_a_measurement_topic_are_refused_or_decoded_never_a_crash(store, data):
    """Whatever a robot's stack sends: our DDS type refuses it (an exception DdsBus counts) or
    reads a sample that the codec decodes or refuses in turn."""
    for cls, decode in ((dds_types.Odometry, ros2.decode_odometry), (dds_types.PoseStamped, ros2.decode_pose_stamped)):
        try:
            sample = cls.deserialize(b"\x00\x01\x00\x00" + data)
        except Exception:  # noqa: BLE001 - refused: DdsBus counts it (undecodable) and the bridge rejected.ros_cdr
            continue
        m = decode(store, sample.serialize())
        assert len(m.pose) == 3 and isinstance(m.stamp, float)


def test_the_loopback_config_keeps_every_packet_on_127_0_0_1():
    """The config every test and local run uses (DdsBus's default): the loopback interface
    only, multicast off, discovery by unicast to 127.0.0.1 only."""
    ns = {"c": "https://cdds.io/config"}
    root = ET.fromstring(ros2.LOOPBACK_CYCLONE_CONFIG)
    general = root.find("c:Domain/c:General", ns)
    assert [(e.tag.split("}")[1], e.attrib) for e in general.find("c:Interfaces", ns)] == \
        [("NetworkInterface", {"address": "127.0.0.1"})]
    assert general.find("c:AllowMulticast", ns).text == "false"
    assert [p.attrib for p in root.findall("c:Domain/c:Discovery/c:Peers/c:Peer", ns)] == [{"address": "127.0.0.1"}]
    assert int(root.find("c:Domain/c:Discovery/c:MaxAutoParticipantIndex", ns).text) + 1 == ros2.DDS_MAX_PARTICIPANTS


def test_a_robot_hosts_config_names_its_interface_and_peers_and_refuses_odd_names():
    xml = ros2.cyclone_config(("eth0",), ("10.0.0.1", "10.0.0.2:7410"))
    assert '<NetworkInterface name="eth0"/>' in xml and '<Peer address="10.0.0.2:7410"/>' in xml
    assert '<NetworkInterface address="fe80::1"/>' in ros2.cyclone_config(("fe80::1",), ("::1", "[fe80::2]:7410"))
    for interfaces, peers in ((("eth0\"/><x",), ("10.0.0.1",)), ((), ("10.0.0.1",)), (("lo",), ())):
        with pytest.raises(ValueError):
            ros2.cyclone_config(interfaces, peers)


@pytest.mark.parametrize("interfaces,peer,message", [
    (("127.0.0.1",), "not-an-ip", "expected an IP address literal"),
    (("127.0.0.1",), "no-such-host-qa", "host names are not resolved"),
    (("eth0",), "base.lan", "expected an IP address literal"),
    (("127.0.0.1",), "::1", "is IPv6, the DDS interfaces IPv4"),
    (("::1",), "127.0.0.1", "is IPv4, the DDS interfaces IPv6"),
    (("127.0.0.1",), "127.0.0.1:0", "is not 1..65535"),
    (("127.0.0.1",), "127.0.0.1:99999", "is not 1..65535"),
    (("127.0.0.1",), "[127.0.0.1]:7410", "expected an IP address literal"),
])
def test_a_peer_cyclone_would_abort_on_is_refused_in_one_line(interfaces, peer, message):
    """Cyclone SIGABRTs (add_peer_address: unknown address) on a peer it cannot resolve or of
    another family than its interfaces: an IP literal of the interfaces' family only."""
    with pytest.raises(ValueError, match=re.escape(message)) as info:
        ros2.cyclone_config(interfaces, (peer,))
    assert "\n" not in str(info.value)


def _config(body: str) -> str:
    return f'<CycloneDDS xmlns="https://cdds.io/config">{body}</CycloneDDS>'


@pytest.mark.parametrize("text,message", [
    ("{ not: xml }", "is not XML"),
    (_config('<Domain id="0"><General/></Domain>'), "has no <Domain> for DDS domain 117 (ids: '0')"),
    ("<CycloneDDS/>", "has no <Domain> for DDS domain 117 (ids: none)"),
    (_config('<Domain id="117"><Discovery><Peers><Peer address="not-an-ip"/></Peers></Discovery></Domain>'),
     "DDS peer 'not-an-ip': expected an IP address literal"),
    (_config('<Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
             '</General><Discovery><Peers><Peer address="::1"/></Peers></Discovery></Domain>'), "is IPv6"),
])
def test_a_config_cyclone_would_ignore_or_abort_on_is_refused(text, message):
    """A <Domain> of another id is silently ignored by Cyclone (its defaults: any interface,
    multicast on); a bad peer aborts it. Both refused before Cyclone reads the config."""
    with pytest.raises(ValueError, match=re.escape(message)) as info:
        ros2.check_cyclone_xml(text, 117)
    assert "\n" not in str(info.value)


def test_a_config_for_the_domain_or_any_passes_and_cyclonedds_uri_is_checked_alike(tmp_path):
    ros2.check_cyclone_xml(ros2.LOOPBACK_CYCLONE_CONFIG, 117)  # id="any"
    ros2.check_cyclone_xml(ros2.cyclone_config(domain=117), 117)
    ros2.check_cyclone_xml("<CycloneDDS><Domain><General/></Domain></CycloneDDS>", 117)  # no id: any
    ros2.check_cyclone_xml("<General><AllowMulticast>false</AllowMulticast></General><Tracing/>", 117)  # shorthand
    with pytest.raises(ValueError, match="DDS peer 'nohost'"):
        ros2.check_cyclone_xml('<Discovery><Peers><Peer address="nohost"/></Peers></Discovery>', 117)
    with pytest.raises(ValueError, match="has no <Domain> for DDS domain 117"):
        ros2.check_cyclone_xml('<Domain id="3"><General/></Domain>', 117)
    other, mine = tmp_path / "other.xml", tmp_path / "mine.xml"
    other.write_text(ros2.cyclone_config(domain=3))
    mine.write_text(ros2.cyclone_config(domain=117))
    ros2.check_cyclone_uri(f"file://{other},{mine}", 117)  # one of the files names the domain
    with pytest.raises(ValueError, match="has no <Domain> for DDS domain 117"):
        ros2.check_cyclone_uri(str(other), 117)
    with pytest.raises(ValueError, match="has no <Domain> for DDS domain 117"):
        ros2.check_cyclone_uri(ros2.cyclone_config(domain=3), 117)  # inline XML
    with pytest.raises(ValueError, match="could not join domain 117"):
        ros2.check_cyclone_uri(f"file://{tmp_path}/missing.xml", 117)


def test_bytes_no_type_can_read_are_counted_and_handed_on_as_refused(monkeypatch):
    """DdsBus's listener: a sample Cyclone cannot deserialise into our type is counted and handed
    to the bridge as b"" (which it counts as rejected.ros_cdr), and the samples after it still come."""
    dds = pytest.importorskip("distrecon.bridges.ros2.dds")
    from dds_helpers import free_domain

    store = ros2.typestore()
    key = ros2.Topic("/r1/odom", ros2.ODOMETRY, "dds").key(store)
    got = []
    with dds.DdsBus(free_domain()) as bus:
        made = {}

        class Reader:  # stands in for Cyclone's reader: one sample it cannot read, then a good one
            def __init__(self, participant, topic, qos, listener):
                made["listener"], self.queue = listener, ["bad", "good"]

            def take(self, N):
                if not self.queue:
                    return []
                if self.queue.pop(0) == "bad":
                    raise UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte")
                return [dds_types.Odometry.deserialize(ros2.encode_odometry(store, (0, 0, 0), (0, 0), 1.0))]

        monkeypatch.setattr(dds, "DataReader", Reader)
        bus.subscribe_absolute(key, lambda k, payload, att: got.append(payload))
        made["listener"].on_data_available(bus.readers[key])
        assert bus.undecodable == 1 and got[0] == b"" and ros2.decode_odometry(store, got[1]).stamp == 1.0
        assert not math.isnan(ros2.decode_odometry(store, got[1]).pose[0])


def test_threads_publishing_on_a_new_key_at_once_make_one_writer(monkeypatch):
    """The first write on a key makes its writer once, whichever threads write at once (a robot's
    echo writes from Cyclone's listener thread beside its own loop): a second writer would drop
    the first, and a writer deleted from a listener thread hung Cyclone's receive thread (found:
    `bench ros2` lost every DDS command after the first, 3 runs in 12, under load)."""
    import threading

    dds = pytest.importorskip("distrecon.bridges.ros2.dds")
    from dds_helpers import free_domain

    store = ros2.typestore()
    key = ros2.Topic("/r1/odom", ros2.ODOMETRY, "dds").key(store)
    payload = ros2.encode_odometry(store, (0, 0, 0), (0, 0), 1.0)
    made = []
    real = dds.DataWriter

    def slow_writer(*args, **kwargs):  # widens the window in which a second thread could make its own
        made.append(threading.get_ident())
        threading.Event().wait(0.05)
        return real(*args, **kwargs)

    monkeypatch.setattr(dds, "DataWriter", slow_writer)
    with dds.DdsBus(free_domain()) as bus:
        start = threading.Barrier(4)

        def write():
            start.wait()
            bus.publish_absolute(key, payload)

        threads = [threading.Thread(target=write) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(10)
        assert len(made) == 1 and list(bus.writers) == [key]
        bus.subscribe_absolute(key, lambda k, p, a: None)
        with pytest.raises(ValueError, match="subscribed already"):  # a second reader would replace (delete) the first
            bus.subscribe_absolute(key, lambda k, p, a: None)
