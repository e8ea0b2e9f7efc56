"""ROS 2 over Zenoh, pure: key expressions, the rmw_zenoh attachment, CDR, and the mapping of
nav_msgs/Odometry (or geometry_msgs/PoseStamped) and geometry_msgs/Twist onto the world contract.

Two ways robots speak ROS 2 over Zenoh:

* rmw_zenoh (ROS 2's Zenoh middleware): a topic /robot1/cmd_vel of type geometry_msgs/msg/Twist
  is the key `<domain>/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_<type hash>`, and
  every sample carries an attachment (rmw_zenoh drops samples without one): an int64 sequence
  number, an int64 source timestamp in ns and a 16-byte publisher gid, in Zenoh's serialisation
  (33 bytes; `attachment()`). Older rmw_zenoh (Jazzy <= 0.2.3) labelled each field
  (`attachment(legacy=True)`). Nodes and publishers also declare liveliness tokens under
  `@ros2_lv/` so that `ros2 topic list` sees them (`liveliness_tokens`).
* zenoh-bridge-ros2dds: the key is the topic name without its leading slash (`robot1/cmd_vel`),
  no attachment.

The payload is CDR (little endian, with its 4-byte encapsulation header), encoded and decoded with
`rosbags` (pure Python), which also computes the RIHS01 type hashes.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
import time
from dataclasses import dataclass

import numpy as np

TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
STYLES = ("rmw_zenoh", "ros2dds")


class Ros2Unavailable(RuntimeError):
    pass


def typestore():
    """The ROS 2 Jazzy type store of rosbags (types, CDR, hashes)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise Ros2Unavailable("the ROS 2 bridge needs rosbags: pip install 'distrecon[ros2]'") from None
    return get_typestore(Stores.ROS2_JAZZY)


def dds_type_name(ros_type: str) -> str:
    """geometry_msgs/msg/Twist -> geometry_msgs::msg::dds_::Twist_ (rmw_zenoh's key form)."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@dataclass(frozen=True)
class Topic:
    """A ROS 2 topic as seen on Zenoh."""

    name: str  # fully qualified, e.g. /robot1/cmd_vel
    ros_type: str
    style: str = "rmw_zenoh"
    domain: int = 0

    def key(self, store) -> str:
        bare = self.name.strip("/")
        if self.style == "ros2dds":
            return bare
        return f"{self.domain}/{bare}/{dds_type_name(self.ros_type)}/{store.hash_rihs01(self.ros_type)}"


_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def topic_name(namespace: str, topic: str) -> str:
    """/<namespace>/<topic>, normalised (a topic starting with / is absolute). ValueError for
    a name ROS 2 refuses: tokens of letters, digits and underscores, not starting with a digit,
    separated by single slashes (substitutions such as ~ are not supported)."""
    ns = namespace.strip("/")
    name = topic if topic.startswith("/") else (f"/{ns}/{topic}" if ns else f"/{topic}")
    tokens = name[1:].split("/")
    if not all(_NAME_TOKEN.match(t) for t in tokens):
        raise ValueError(f"{name!r} is not a ROS 2 topic name (namespace {namespace!r}, topic {topic!r}): "
                         "use letters, digits and underscores between single slashes")
    return name


def _leb128(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _chunk(data: bytes, pos: int) -> tuple[bytes, int]:
    """A LEB128-length-prefixed byte sequence at pos -> (bytes, next pos); ValueError if short."""
    n = shift = 0
    while True:
        if pos >= len(data) or shift > 28:
            raise ValueError("truncated length")
        byte = data[pos]
        pos += 1
        n |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            break
    if pos + n > len(data):
        raise ValueError("truncated sequence")
    return data[pos:pos + n], pos + n


def attachment(seq: int, gid: bytes, stamp_ns: int | None = None, legacy: bool = False) -> bytes:
    """The attachment rmw_zenoh requires on every sample: sequence number, source timestamp and
    publisher gid, in Zenoh's serialisation (zenoh-ext: int64 little endian; bytes and strings
    a LEB128 length, then the bytes). legacy: rmw_zenoh <= 0.2.3 (Jazzy), each field preceded by
    its name. (A test checks these bytes against zenoh.ext.z_serialize.)"""
    stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
    if len(gid) != 16:
        raise ValueError("a gid is 16 bytes")
    seq_b, ts_b, gid_b = struct.pack("<q", seq), struct.pack("<q", stamp_ns), _leb128(len(gid)) + bytes(gid)
    if not legacy:
        return seq_b + ts_b + gid_b
    names = [_leb128(len(n)) + n for n in (b"sequence_number", b"source_timestamp", b"source_gid")]
    return names[0] + seq_b + names[1] + ts_b + names[2] + gid_b


def parse_attachment(data: bytes | None) -> tuple[int, int, bytes] | None:
    """(seq, source timestamp ns, gid) of an attachment (either form), None if absent or bad."""
    if not data:
        return None
    legacy = data.startswith(b"\x0fsequence_number")  # a LEB128-prefixed field name
    try:
        if not legacy:
            if len(data) != 33 or data[16] != 16:
                return None
            seq, ts = struct.unpack_from("<qq", data)
            return int(seq), int(ts), bytes(data[17:])
        values, pos = [], 0
        for name, kind in ((b"sequence_number", "q"), (b"source_timestamp", "q"), (b"source_gid", "b")):
            got, pos = _chunk(data, pos)
            if got != name:
                return None
            if kind == "q":
                if pos + 8 > len(data):
                    return None
                values.append(struct.unpack_from("<q", data, pos)[0])
                pos += 8
            else:
                gid, pos = _chunk(data, pos)
                values.append(bytes(gid))
        if pos != len(data) or len(values[2]) != 16:
            return None
        return int(values[0]), int(values[1]), values[2]
    except ValueError:
        return None


def gid_for(text: str) -> bytes:
    """A stable 16-byte publisher gid (rmw_zenoh hashes its liveliness key the same way in spirit)."""
    return hashlib.sha256(text.encode()).digest()[:16]


# --- messages -----------------------------------------------------------------------------------


def encode_twist(store, v: float, omega: float) -> bytes:
    """CDR of geometry_msgs/Twist with linear.x = v (m/s) and angular.z = omega (rad/s)."""
    T = store.types
    V3 = T["geometry_msgs/msg/Vector3"]
    msg = T[TWIST](linear=V3(x=float(v), y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=float(omega)))
    return bytes(store.serialize_cdr(msg, TWIST))


def decode_twist(store, data: bytes) -> tuple[float, float]:
    msg = store.deserialize_cdr(data, TWIST)
    return float(msg.linear.x), float(msg.angular.z)


def yaw_of(q) -> float:
    """Yaw of a quaternion (x, y, z, w), rad."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def encode_odometry(store, pose, twist_body, stamp: float, frame_id: str = "odom", child: str = "base_link") -> bytes:
    """CDR of nav_msgs/Odometry: pose (x, y, yaw) in the odom frame, twist (v, omega) in the body
    frame, as a robot publishes it. For the fake robot of the tests."""
    T = store.types
    x, y, yaw = (float(a) for a in pose)
    sec = int(math.floor(stamp))
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((stamp - sec) * 1e9)),
                                      frame_id=frame_id)
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose_msg = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=q),
        covariance=np.zeros(36))
    V3 = T["geometry_msgs/msg/Vector3"]
    tw = T[TWIST](linear=V3(x=float(twist_body[0]), y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=float(twist_body[1])))
    odom = T[ODOMETRY](header=header, child_frame_id=child, pose=pose_msg,
                       twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=np.zeros(36)))
    return bytes(store.serialize_cdr(odom, ODOMETRY))


@dataclass(frozen=True)
class Measured:
    """What a robot reports, in the world contract's terms: pose (x, y, yaw) and world-frame
    twist (vx, vy, yaw rate), and the robot's own stamp (s)."""

    pose: tuple[float, float, float]
    twist: tuple[float, float, float]
    stamp: float


def decode_odometry(store, data: bytes) -> Measured:
    """nav_msgs/Odometry -> pose and world-frame twist (its twist is in the child, body frame)."""
    msg = store.deserialize_cdr(data, ODOMETRY)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = yaw_of(q)
    v, vy_body, w = msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.angular.z
    c, s = math.cos(yaw), math.sin(yaw)
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return Measured((float(p.x), float(p.y), yaw), (c * v - s * vy_body, s * v + c * vy_body, float(w)), stamp)


def decode_pose_stamped(store, data: bytes) -> Measured:
    """geometry_msgs/PoseStamped (motion capture) -> pose; no twist is measured (zeros)."""
    msg = store.deserialize_cdr(data, POSE_STAMPED)
    p, q = msg.pose.position, msg.pose.orientation
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return Measured((float(p.x), float(p.y), yaw_of(q)), (0.0, 0.0, 0.0), stamp)


def compose(origin, pose) -> tuple[float, float, float]:
    """origin (+) pose: a pose given in a frame whose origin is the pose `origin`, in the outer frame."""
    ox, oy, oth = origin
    x, y, th = pose
    c, s = math.cos(oth), math.sin(oth)
    yaw = oth + th
    return (ox + c * x - s * y, oy + s * x + c * y, math.atan2(math.sin(yaw), math.cos(yaw)))


def relative(origin, pose) -> tuple[float, float, float]:
    """origin^-1 (+) pose: the inverse of `compose` (pose in the frame at origin)."""
    ox, oy, oth = origin
    dx, dy = pose[0] - ox, pose[1] - oy
    c, s = math.cos(oth), math.sin(oth)
    yaw = pose[2] - oth
    return (c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(yaw), math.cos(yaw)))


def in_world(m: Measured, origin) -> Measured:
    """A measurement in a robot's odometry frame, in the world frame: the odometry frame's
    origin is the pose `origin` of the world (where the robot stood when its odometry started)."""
    c, s = math.cos(origin[2]), math.sin(origin[2])
    vx, vy, w = m.twist
    return Measured(compose(origin, m.pose), (c * vx - s * vy, s * vx + c * vy, w), m.stamp)


# --- the ROS graph -------------------------------------------------------------------------------


def _mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


def liveliness_tokens(store, zid: str, namespace: str, node: str, publishes: list[Topic],
                      subscribes: list[Topic], domain: int = 0) -> list[str]:
    """rmw_zenoh's graph tokens for a node and its publishers/subscriptions (reliable, volatile,
    keep last 10), so that ROS 2 tools list the bridge. Keys, not relative to any run."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    base = f"@ros2_lv/{domain}/{zid}/0"
    tokens = [f"{base}/0/NN/%/{_mangle(ns)}/{node}"]
    qos = "::,10:,:,:,,"
    for k, (kind, topic) in enumerate([("MP", t) for t in publishes] + [("MS", t) for t in subscribes], start=1):
        tokens.append(f"{base}/{k}/{kind}/%/{_mangle(ns)}/{node}/{_mangle(topic.name)}/"
                      f"{dds_type_name(topic.ros_type)}/{store.hash_rihs01(topic.ros_type)}/{qos}")
    return tokens
