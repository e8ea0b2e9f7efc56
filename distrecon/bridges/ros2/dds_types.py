"""The ROS 2 messages of the bridge as DDS types, as ROS 2's middlewares declare them (pure).

Rules of this module: one Python class per IDL struct, named and laid out as the message
definitions of ROS 2 (rosidl), with the DDS type name rosidl gives it (`pkg::msg::dds_::Type_`),
final extensibility, so that Cyclone DDS writes them in XCDR1 (plain CDR, encapsulation
CDR_LE), byte for byte what rmw_cyclonedds_cpp and rmw_fastrtps_cpp put on the wire (the unit
tests hold every type's bytes against rosbags' CDR of the ROS 2 message definitions). Only
cyclonedds.idl (pure Python) is imported: no DDS entity lives here (dds.py has those).

    builtin_interfaces/Time, std_msgs/Header, geometry_msgs/{Vector3, Twist, TwistStamped,
    Point, Quaternion, Pose, PoseWithCovariance, TwistWithCovariance, PoseStamped},
    nav_msgs/Odometry
"""

# no `from __future__ import annotations`: cyclonedds.idl resolves the field types at run time
from dataclasses import dataclass, field

try:
    import cyclonedds.idl.types as t
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.annotations import final
except ImportError as exc:  # the `dds` extra
    raise ImportError("the DDS bridge needs Cyclone DDS: pip install 'distrecon[dds]'") from exc


def _zeros36() -> list[float]:
    return [0.0] * 36


@dataclass
@final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
@final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
@final
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
@final
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
@final
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@dataclass
@final
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
@final
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
@final
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
@final
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: t.array[t.float64, 36] = field(default_factory=_zeros36)  # row-major 6x6


@dataclass
@final
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: t.array[t.float64, 36] = field(default_factory=_zeros36)  # row-major 6x6


@dataclass
@final
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
@final
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


# ROS type (pkg/msg/Type) -> its DDS type; every type a bridge or a fake robot puts on a topic
BY_ROS_TYPE: dict[str, type[IdlStruct]] = {
    "builtin_interfaces/msg/Time": Time, "std_msgs/msg/Header": Header, "geometry_msgs/msg/Vector3": Vector3,
    "geometry_msgs/msg/Twist": Twist, "geometry_msgs/msg/TwistStamped": TwistStamped,
    "geometry_msgs/msg/Point": Point, "geometry_msgs/msg/Quaternion": Quaternion, "geometry_msgs/msg/Pose": Pose,
    "geometry_msgs/msg/PoseWithCovariance": PoseWithCovariance,
    "geometry_msgs/msg/TwistWithCovariance": TwistWithCovariance, "geometry_msgs/msg/PoseStamped": PoseStamped,
    "nav_msgs/msg/Odometry": Odometry,
}
BY_DDS_NAME: dict[str, type[IdlStruct]] = {cls.__idl_typename__: cls for cls in BY_ROS_TYPE.values()}
