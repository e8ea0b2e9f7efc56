"""ROS 2 over Zenoh, pure: key expressions, the rmw_zenoh attachment, CDR, and the mapping of
nav_msgs/Odometry (or geometry_msgs/PoseStamped) and geometry_msgs/TwistStamped (or Twist) onto
the world contract.

Two ways robots speak ROS 2 over Zenoh:

* rmw_zenoh (ROS 2's Zenoh middleware): a topic /robot1/cmd_vel of type
  geometry_msgs/msg/TwistStamped is the key
  `<domain>/robot1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/<type hash>`, where the type
  hash is `RIHS01_<sha256 of the type description>` on Jazzy and the constant
  `TypeHashNotSupported` on Humble (rmw_zenoh_cpp for Humble, 0.1.x, has no type hashes), and
  `<domain>` is the ROS_DOMAIN_ID. The type name and hash are part of the key, so a publisher of
  another type (Twist for TwistStamped) or of another distribution reaches no one, silently.
  Every sample carries an attachment (rmw_zenoh drops samples without one): an int64 sequence
  number, an int64 source timestamp in ns and a 16-byte publisher gid, in Zenoh's serialisation
  (33 bytes; `attachment()`; the same on Humble and Jazzy). Older rmw_zenoh (Jazzy <= 0.2.3)
  labelled each field (`attachment(legacy=True)`). Nodes and publishers also declare liveliness
  tokens under `@ros2_lv/` so that `ros2 topic list` sees them (`liveliness_tokens`).
* zenoh-bridge-ros2dds: the key is the topic name without its leading slash (`robot1/cmd_vel`),
  no attachment, no type in the key (a wrong type is a CDR the robot cannot decode).

And one way without Zenoh on the robot's side:

* dds (ROS 2 over DDS, Fast DDS or Cyclone DDS, the RMWs of Humble and Jazzy): the bridge is a
  DDS participant of the robot's ROS_DOMAIN_ID (dds.py). A DDS endpoint is matched on its topic
  name and its type name, so its key here names both, `<DDS topic>#<DDS type>`:
  `rt/robot1/cmd_vel#geometry_msgs::msg::dds_::TwistStamped_` (ROS 2 prefixes topics with `rt`;
  the type names are rosidl's). A publisher of another type reaches no one; dds.py names it. QoS:
  commands as ROS 2's default (reliable, volatile, keep last 10: COMMAND_QOS); the measurements
  read best effort (MEASURED_QOS), which matches a reliable and a best-effort publisher alike.

The payload is CDR (little endian, with its 4-byte encapsulation header), encoded and decoded with
`rosbags` (pure Python), which also computes the RIHS01 type hashes.
"""

from __future__ import annotations

import functools
import hashlib
import ipaddress
import math
import os
import re
import struct
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from distrecon.errors import UsageError

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
STYLES = ("rmw_zenoh", "ros2dds", "dds")
DISTROS = ("jazzy", "humble")
CMD_TYPES = {"twist": TWIST, "twist_stamped": TWIST_STAMPED}  # --cmd-type -> ROS type
# what a distribution's drivers expect on cmd_vel: Jazzy's diff_drive_controller takes only
# TwistStamped; on Humble Twist is the common default (teleop, Nav2, cmd_vel_unstamped)
DEFAULT_CMD_TYPE = {"jazzy": "twist_stamped", "humble": "twist"}
TYPE_HASH_NOT_SUPPORTED = "TypeHashNotSupported"  # rmw_zenoh_cpp for Humble, in place of a hash
DOMAIN_ID_MAX = 232  # ROS_DOMAIN_ID is 0..232 (ROS 2's documented range)
# the QoS of the bridge's graph tokens, in rmw_zenoh's form: every policy its default (reliable,
# volatile, keep last, infinite deadline/lifespan, automatic liveliness) except a depth of 10
TOKEN_QOS = "::,10:,:,:,,"


class Ros2Unavailable(UsageError, RuntimeError):
    pass


def check_distro(distro: str) -> str:
    """distro if it is one of DISTROS, else ValueError."""
    if distro not in DISTROS:
        raise ValueError(f"ROS 2 distribution must be one of {', '.join(DISTROS)}, not {distro!r}")
    return distro


@functools.lru_cache(maxsize=None)
def typestore(distro: str = "jazzy"):
    """The type store of rosbags for a ROS 2 distribution (types, CDR, hashes)."""
    check_distro(distro)
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise Ros2Unavailable("the ROS 2 bridge needs rosbags: pip install 'distrecon[ros2]'") from None
    return get_typestore(Stores.ROS2_HUMBLE if distro == "humble" else Stores.ROS2_JAZZY)


def check_domain_id(domain: int) -> int:
    """domain if it is a ROS_DOMAIN_ID (an integer 0..232), else ValueError."""
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= DOMAIN_ID_MAX:
        raise ValueError(f"ROS domain id {domain!r}: expected an integer 0..{DOMAIN_ID_MAX}")
    return domain


def cmd_ros_type(cmd_type: str | None, distro: str) -> str:
    """The ROS type of the commands: cmd_type (twist or twist_stamped), or the distribution's
    default for None. ValueError for anything else."""
    name = DEFAULT_CMD_TYPE[check_distro(distro)] if cmd_type is None else cmd_type
    if name not in CMD_TYPES:
        raise ValueError(f"command type must be one of {', '.join(CMD_TYPES)}, not {cmd_type!r}")
    return CMD_TYPES[name]


def check_frame_id(frame_id: str, what: str) -> str:
    """frame_id if tf2 takes it (not empty, no leading slash, no whitespace), else ValueError
    naming `what` (the flag)."""
    if not isinstance(frame_id, str) or not frame_id or frame_id.startswith("/") \
            or any(c.isspace() or not c.isprintable() for c in frame_id):
        raise ValueError(f"{what} {frame_id!r} is not a tf2 frame id: not empty, no leading slash, no spaces")
    return frame_id


@dataclass(frozen=True)
class Frames:
    """The tf2 frame ids the bridge and its robot agree on (checked on every measurement).

    odom: header.frame_id of nav_msgs/Odometry (the odometry frame).
    base: the robot's body frame: Odometry's child_frame_id, and header.frame_id of the
          TwistStamped commands.
    world: header.frame_id of geometry_msgs/PoseStamped (the motion-capture, world frame)."""

    odom: str = "odom"
    base: str = "base_link"
    world: str = "world"

    def __post_init__(self):
        check_frame_id(self.odom, "--odom-frame-id")
        check_frame_id(self.base, "--base-frame")
        check_frame_id(self.world, "--pose-frame-id")


def dds_type_name(ros_type: str) -> str:
    """geometry_msgs/msg/Twist -> geometry_msgs::msg::dds_::Twist_ (rmw_zenoh's key form)."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


DDS_TOPIC_PREFIX = "rt"  # ROS 2's prefix of a topic's DDS name (services are rq/rr; none here)


def dds_topic_name(name: str) -> str:
    """/robot1/cmd_vel -> rt/robot1/cmd_vel: a ROS 2 topic's name on DDS."""
    return f"{DDS_TOPIC_PREFIX}/{name.strip('/')}"


def dds_key(topic: str, type_name: str) -> str:
    """The dds style's key: a DDS topic name and type name (what DDS matches endpoints on)."""
    return f"{topic}#{type_name}"


def split_dds_key(key: str) -> tuple[str, str]:
    """(DDS topic name, DDS type name) of a dds key; ValueError if it is not one."""
    topic, sep, type_name = key.partition("#")
    if not sep or not topic or not type_name:
        raise ValueError(f"{key!r} is not a DDS key (<topic>#<type>)")
    return topic, type_name


@dataclass(frozen=True)
class DdsQos:
    """The QoS of a DDS endpoint, in the policies ROS 2's profiles set.

    reliability: reliable or best_effort; durability: volatile or transient_local; depth: keep
    last this many samples."""

    reliability: str = "reliable"
    durability: str = "volatile"
    depth: int = 10

    def __post_init__(self):
        if self.reliability not in RELIABILITIES:
            raise ValueError(f"reliability must be one of {', '.join(RELIABILITIES)}, not {self.reliability!r}")
        if self.durability not in DURABILITIES:
            raise ValueError(f"durability must be one of {', '.join(DURABILITIES)}, not {self.durability!r}")
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or not 1 <= self.depth <= 10_000:
            raise ValueError(f"history depth must be an integer 1..10000, not {self.depth!r}")

    def __str__(self) -> str:
        return f"{self.reliability.replace('_', ' ')}, {self.durability.replace('_', ' ')}, keep last {self.depth}"


RELIABILITIES = ("reliable", "best_effort")
DURABILITIES = ("volatile", "transient_local")
COMMAND_QOS = DdsQos()  # ROS 2's default profile (rmw_qos_profile_default): what drivers subscribe with
MEASURED_QOS = DdsQos(reliability="best_effort")  # a best-effort reader matches reliable and best-effort writers
DDS_MAX_PARTICIPANTS = 32  # per host and domain: the participant indices unicast discovery probes


def _ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(text)
    except ValueError:
        return None


def check_peer(peer: str, version: int = 4) -> str:
    """peer if it is a Cyclone unicast peer this side can reach: an IP address literal of
    `version` (4 or 6, the interfaces' family), optionally with a port (a.b.c.d:port,
    [v6]:port), else ValueError naming why. Cyclone aborts the process (SIGABRT) on a peer it
    cannot resolve or of another family than its interfaces: refused here, before it sees one."""
    host, port = peer, None
    if m := re.fullmatch(r"\[([^\]]*)\](?::(\d+))?", peer):
        host, port = m.group(1), m.group(2)
    elif peer.count(":") == 1:
        host, port = peer.split(":")
    address = _ip(host)
    if address is None or (peer.startswith("[") and address.version != 6):
        raise ValueError(f"DDS peer {peer!r}: expected an IP address literal, optionally with :port "
                         "(a.b.c.d, a.b.c.d:7410, ::1, [::1]:7410; host names are not resolved)")
    if port is not None and not (port.isdigit() and 1 <= int(port) <= 65535):
        raise ValueError(f"DDS peer {peer!r}: port {port!r} is not 1..65535")
    if address.version != version:
        raise ValueError(f"DDS peer {peer!r} is IPv{address.version}, the DDS interfaces IPv{version} "
                         "(Cyclone reaches peers of its interfaces' family only)")
    return peer


def interfaces_version(interfaces) -> int:
    """6 if any interface is an IPv6 address literal, else 4 (Cyclone's default: udp on IPv4)."""
    return 6 if any((a := _ip(v)) is not None and a.version == 6 for v in interfaces) else 4


def _local(tag) -> str:
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""


def check_cyclone_xml(text: str, domain: int, where: str = "the Cyclone DDS config") -> None:
    """Refuse (ValueError, one line) a Cyclone DDS configuration Cyclone would ignore or abort
    on (the text of <CycloneDDS>, or Cyclone's shorthand: <Domain> elements, or parts of one such
    as <General>, which are for any domain): not XML, no <Domain> for `domain` (id="any" or absent counts: Cyclone silently falls back
    to its defaults, any interface and multicast on, for a domain no element names), or a peer
    check_peer refuses (in the family of that <Domain>'s interfaces or Transport)."""
    body = re.sub(r"\A\s*<\?xml[^>]*\?>", "", text)
    try:
        root = ET.fromstring(f"<CycloneDDS>{body}</CycloneDDS>")  # Cyclone's shorthand: bare <Domain> or its parts
    except ET.ParseError as exc:
        raise ValueError(f"Cyclone DDS refused its configuration for domain {domain}: {where} is not XML ({exc})") from None
    if not len(root) or (root.text or "").strip() or any((e.tail or "").strip() for e in root):
        raise ValueError(f"Cyclone DDS refused its configuration for domain {domain}: {where} is not XML "
                         "(text outside its elements)")
    if len(root) == 1 and _local(root[0].tag) == "CycloneDDS":
        root = root[0]
    elif not any(_local(e.tag) == "Domain" for e in root):
        root = ET.fromstring(f"<CycloneDDS><Domain>{body}</Domain></CycloneDDS>")  # parts of a domain: any
    domains = [e for e in root.iter() if _local(e.tag) == "Domain"]
    mine = [e for e in domains if e.get("id", "any").strip() in ("any", str(domain))]
    if not mine:
        ids = ", ".join(repr(e.get("id", "any")) for e in domains) or "none"
        raise ValueError(f"{where} has no <Domain> for DDS domain {domain} (ids: {ids}): Cyclone would ignore it "
                         f"and use its defaults (any interface, multicast); add <Domain id=\"{domain}\"> or id=\"any\"")
    for element in mine:
        nics = [e.get("address") or (e.text or "").strip() for e in element.iter()
                if _local(e.tag) in ("NetworkInterface", "NetworkInterfaceAddress")]
        transport = "".join((e.text or "").strip() for e in element.iter() if _local(e.tag) == "Transport")
        version = 6 if transport in ("udp6", "tcp6") else interfaces_version(nics)
        for peer in (e for e in element.iter() if _local(e.tag) == "Peer"):
            try:
                check_peer((peer.get("address") or "").strip(), version)
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None


def check_cyclone_uri(uri: str, domain: int) -> None:
    """check_cyclone_xml for CYCLONEDDS_URI's value: inline XML, or a comma-separated list of
    files (paths or file:// URIs), each read here (ValueError for one that cannot be read);
    a <Domain> for `domain` must be in one of them."""
    if uri.lstrip().startswith("<"):
        return check_cyclone_xml(uri, domain, "CYCLONEDDS_URI's inline XML")
    found = None
    for item in (i.strip() for i in uri.split(",") if i.strip()):
        path = item[len("file://"):] if item.startswith("file://") else item
        try:
            text = open(os.path.expandvars(path), encoding="utf-8").read()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"Cyclone DDS could not join domain {domain} (CYCLONEDDS_URI {uri!r}): "
                             f"{path}: {getattr(exc, 'strerror', None) or exc}") from None
        try:
            check_cyclone_xml(text, domain, f"CYCLONEDDS_URI's {path}")
            found = True
        except ValueError as exc:
            if "has no <Domain>" not in str(exc):
                raise
            found = found or exc
    if isinstance(found, ValueError):
        raise found


def cyclone_config(interfaces: tuple[str, ...] = ("127.0.0.1",), peers: tuple[str, ...] = ("127.0.0.1",),
                   multicast: bool = False, max_participants: int = DDS_MAX_PARTICIPANTS,
                   domain: int | None = None) -> str:
    """A Cyclone DDS configuration (the XML of CYCLONEDDS_URI): the network interfaces to use
    (names such as lo or eth0, or their addresses), multicast off and discovery by unicast to
    `peers` (addresses or host names), probing participant indices 0..max_participants-1 on
    each; for one ROS_DOMAIN_ID (`domain`) or any. The default is loopback only, for tests and
    local runs: no traffic leaves 127.0.0.1. ValueError for an empty or odd name, or a peer
    check_peer refuses (in the interfaces' family)."""
    def checked(values, what):
        if not values or not all(isinstance(v, str) and re.fullmatch(r"[A-Za-z0-9_.:%\[\]-]+", v) for v in values):
            raise ValueError(f"{what} {list(values)!r}: expected names or addresses (letters, digits, . : - _ [ ])")
        return values

    def interface(v):
        kind = "address" if re.fullmatch(r"[0-9.]+|[0-9a-fA-F:]*:[0-9a-fA-F:]*", v) else "name"
        return f'        <NetworkInterface {kind}="{v}"/>\n'

    if isinstance(max_participants, bool) or not isinstance(max_participants, int) or not 1 <= max_participants <= 120:
        raise ValueError(f"max_participants must be an integer 1..120, not {max_participants!r}")
    nics = "".join(interface(v) for v in checked(interfaces, "network interfaces"))
    version = interfaces_version(checked(interfaces, "network interfaces"))
    peer = "".join(f'        <Peer address="{check_peer(v, version)}"/>\n' for v in checked(peers, "DDS peers"))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<CycloneDDS xmlns="https://cdds.io/config">\n'
            f'  <Domain id="{"any" if domain is None else check_domain_id(domain)}">\n'
            f'    <General>\n      <Interfaces>\n{nics}      </Interfaces>\n'
            f'      <AllowMulticast>{"true" if multicast else "false"}</AllowMulticast>\n    </General>\n'
            '    <Discovery>\n      <ParticipantIndex>auto</ParticipantIndex>\n'
            f'      <MaxAutoParticipantIndex>{max_participants - 1}</MaxAutoParticipantIndex>\n'
            f'      <Peers>\n{peer}      </Peers>\n    </Discovery>\n'
            '  </Domain>\n</CycloneDDS>\n')


LOOPBACK_CYCLONE_CONFIG = cyclone_config()  # the default of a bridge or a fake robot without CYCLONEDDS_URI


@dataclass(frozen=True)
class Topic:
    """A ROS 2 topic as seen on Zenoh."""

    name: str  # fully qualified, e.g. /robot1/cmd_vel
    ros_type: str
    style: str = "rmw_zenoh"
    domain: int = 0  # ROS_DOMAIN_ID
    distro: str = "jazzy"

    def type_hash(self, store) -> str:
        """The type hash in rmw_zenoh's keys: RIHS01_<sha256 of the type description> on Jazzy,
        TypeHashNotSupported on Humble."""
        if self.distro == "humble":
            return TYPE_HASH_NOT_SUPPORTED
        return store.hash_rihs01(self.ros_type)

    def key(self, store) -> str:
        bare = self.name.strip("/")
        if self.style == "ros2dds":
            return bare
        if self.style == "dds":
            return dds_key(dds_topic_name(self.name), dds_type_name(self.ros_type))
        return f"{self.domain}/{bare}/{dds_type_name(self.ros_type)}/{self.type_hash(store)}"


_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def check_namespace(namespace: str) -> str:
    """namespace if ROS 2 takes it as a namespace (`/` the root), else ValueError: '' (which ROS
    reads as the root, not the robot id) and a trailing slash (which ROS 2 forbids) refused."""
    if namespace == "":
        raise ValueError("--namespace '': use / for the root namespace (without --namespace: the robot id)")
    if len(namespace) > 1 and namespace.endswith("/"):
        raise ValueError(f"--namespace {namespace!r}: a ROS 2 namespace does not end with / "
                         f"(use {namespace.rstrip('/') or '/'!r})")
    return namespace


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


def _twist(store, v: float, omega: float):
    """geometry_msgs/Twist with linear.x = v (m/s) and angular.z = omega (rad/s), the rest 0."""
    V3 = store.types["geometry_msgs/msg/Vector3"]
    return store.types[TWIST](linear=V3(x=float(v), y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=float(omega)))


def _header(store, stamp: float, frame_id: str):
    """std_msgs/Header at stamp (UNIX s) in frame_id."""
    T = store.types
    sec = math.floor(stamp)
    nanosec = min(int((stamp - sec) * 1e9), 999_999_999)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=nanosec),
                                    frame_id=frame_id)


def _seconds(stamp) -> float:
    """A builtin_interfaces/Time in s."""
    return stamp.sec + stamp.nanosec * 1e-9


def encode_twist(store, v: float, omega: float) -> bytes:
    """CDR of geometry_msgs/Twist with linear.x = v (m/s) and angular.z = omega (rad/s)."""
    return bytes(store.serialize_cdr(_twist(store, v, omega), TWIST))


def decode_twist(store, data: bytes) -> tuple[float, float]:
    """(linear.x m/s, angular.z rad/s) of a geometry_msgs/Twist."""
    msg = store.deserialize_cdr(data, TWIST)
    return float(msg.linear.x), float(msg.angular.z)


def encode_twist_stamped(store, v: float, omega: float, stamp: float, frame_id: str = "base_link") -> bytes:
    """CDR of geometry_msgs/TwistStamped: header (stamp in UNIX s, the sender's ROS time;
    frame_id the robot's body frame) and the twist v (m/s), omega (rad/s)."""
    msg = store.types[TWIST_STAMPED](header=_header(store, stamp, frame_id), twist=_twist(store, v, omega))
    return bytes(store.serialize_cdr(msg, TWIST_STAMPED))


def decode_twist_stamped(store, data: bytes) -> tuple[float, float, float, str]:
    """(v m/s, omega rad/s, header stamp UNIX s, header frame_id) of a geometry_msgs/TwistStamped."""
    msg = store.deserialize_cdr(data, TWIST_STAMPED)
    return float(msg.twist.linear.x), float(msg.twist.angular.z), _seconds(msg.header.stamp), msg.header.frame_id


def encode_cmd(store, ros_type: str, v: float, omega: float, stamp: float | None = None,
               frame_id: str = "base_link") -> bytes:
    """A command (v m/s, omega rad/s) as ros_type (TWIST or TWIST_STAMPED); a TwistStamped is
    stamped `stamp` (UNIX s; None: now) in frame_id."""
    if ros_type == TWIST_STAMPED:
        return encode_twist_stamped(store, v, omega, time.time() if stamp is None else stamp, frame_id)
    if ros_type == TWIST:
        return encode_twist(store, v, omega)
    raise ValueError(f"not a command type: {ros_type!r}")


def decode_cmd(store, ros_type: str, data: bytes) -> tuple[float, float]:
    """(v m/s, omega rad/s) of a command of ros_type (TWIST or TWIST_STAMPED)."""
    if ros_type == TWIST_STAMPED:
        return decode_twist_stamped(store, data)[:2]
    if ros_type == TWIST:
        return decode_twist(store, data)
    raise ValueError(f"not a command type: {ros_type!r}")


def yaw_of(q) -> float:
    """Yaw of a quaternion (x, y, z, w), rad."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def encode_odometry(store, pose, twist_body, stamp: float, frame_id: str = "odom", child: str = "base_link") -> bytes:
    """CDR of nav_msgs/Odometry: pose (x, y, yaw) in the odom frame, twist (v, omega) in the body
    frame, as a robot publishes it. For the fake robot of the tests."""
    T = store.types
    pose_msg = T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(store, pose), covariance=np.zeros(36))
    tw = _twist(store, twist_body[0], twist_body[1])
    odom = T[ODOMETRY](header=_header(store, stamp, frame_id), child_frame_id=child, pose=pose_msg,
                       twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=np.zeros(36)))
    return bytes(store.serialize_cdr(odom, ODOMETRY))


def _pose(store, pose):
    """geometry_msgs/Pose of (x m, y m, yaw rad), on the ground."""
    T = store.types
    x, y, yaw = (float(a) for a in pose)
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=q)


def encode_pose_stamped(store, pose, stamp: float, frame_id: str = "world") -> bytes:
    """CDR of geometry_msgs/PoseStamped: pose (x, y, yaw) in frame_id, as motion capture
    publishes it. For tests."""
    msg = store.types[POSE_STAMPED](header=_header(store, stamp, frame_id), pose=_pose(store, pose))
    return bytes(store.serialize_cdr(msg, POSE_STAMPED))


@dataclass(frozen=True)
class Measured:
    """What a robot reports, in the world contract's terms: pose (x, y, yaw) and world-frame
    twist (vx, vy, yaw rate), the robot's own stamp (s), and the frames the message named
    (header.frame_id; child_frame_id for odometry, empty otherwise)."""

    pose: tuple[float, float, float]
    twist: tuple[float, float, float]
    stamp: float
    frame_id: str = ""
    child_frame_id: str = ""


def decode_odometry(store, data: bytes) -> Measured:
    """nav_msgs/Odometry -> pose and world-frame twist (its twist is in the child, body frame)."""
    msg = store.deserialize_cdr(data, ODOMETRY)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = yaw_of(q)
    v, vy_body, w = msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.angular.z
    c, s = math.cos(yaw), math.sin(yaw)
    return Measured((float(p.x), float(p.y), yaw), (c * v - s * vy_body, s * v + c * vy_body, float(w)),
                    _seconds(msg.header.stamp), msg.header.frame_id, msg.child_frame_id)


def decode_pose_stamped(store, data: bytes) -> Measured:
    """geometry_msgs/PoseStamped (motion capture) -> pose; no twist is measured (zeros)."""
    msg = store.deserialize_cdr(data, POSE_STAMPED)
    p, q = msg.pose.position, msg.pose.orientation
    return Measured((float(p.x), float(p.y), yaw_of(q)), (0.0, 0.0, 0.0), _seconds(msg.header.stamp),
                    msg.header.frame_id)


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
    return Measured(compose(origin, m.pose), (c * vx - s * vy, s * vx + c * vy, w), m.stamp, m.frame_id,
                    m.child_frame_id)


# --- the ROS graph -------------------------------------------------------------------------------


def _mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


def liveliness_tokens(store, zid: str, namespace: str, node: str, publishes: list[Topic],
                      subscribes: list[Topic], domain: int = 0) -> list[str]:
    """rmw_zenoh's graph tokens for a node and its publishers/subscriptions (reliable, volatile,
    keep last 10: TOKEN_QOS), so that ROS 2 tools list the bridge. Keys, not relative to any run:
    `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node>` and,
    for a publisher or subscription, `/<topic>/<type>/<type hash>/<qos>` (names with / as %; the
    same on Humble, whose type hash is TypeHashNotSupported)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    base = f"@ros2_lv/{domain}/{zid}/0"
    tokens = [f"{base}/0/NN/%/{_mangle(ns)}/{node}"]
    for k, (kind, topic) in enumerate([("MP", t) for t in publishes] + [("MS", t) for t in subscribes], start=1):
        tokens.append(f"{base}/{k}/{kind}/%/{_mangle(ns)}/{node}/{_mangle(topic.name)}/"
                      f"{dds_type_name(topic.ros_type)}/{topic.type_hash(store)}/{TOKEN_QOS}")
    return tokens
