"""`distrecon fake-ros2-robot`: a stand-in for a ROS 2 robot on Zenoh, for tests and dry runs.

It speaks exactly what a robot under rmw_zenoh (or zenoh-bridge-ros2dds) would, of a given
distribution (jazzy: type hashes in keys; humble: TypeHashNotSupported) and ROS_DOMAIN_ID: it
listens for one command type on its cmd_vel key (geometry_msgs/TwistStamped or Twist, by default
the distribution's, as a driver subscribes to one type: a command of the other type has another
key and never reaches it) — and, like rmw_zenoh, drops samples that carry no valid attachment —
integrates a unicycle at `rate` Hz with the last command, and publishes nav_msgs/Odometry on its
odom key (with an attachment), with header.frame_id `frames.odom` and child_frame_id
`frames.base`, in an odometry frame that starts at zero where it stands, as a robot's does. Like
many drivers it has no command timeout of its own: stopping is the bridge's job. With `log`, it
appends its ground truth in the world frame ({"t": UNIX s, "pose": [x, y, yaw], "cmd": [v, omega]})
to a JSON-lines file.

Over DDS (style dds) it is a plain DDS participant (its bus a dds.DdsBus, made by the CLI with
the QoS asked for: its odometry reliable or best effort, its cmd_vel subscription volatile or
transient local), as a ROS 2 node on Fast DDS or Cyclone DDS is on the wire.
"""

from __future__ import annotations

import itertools
import json
import logging
import threading
import time

from distrecon.bridges.ros2 import codec as ros2
from distrecon.control import unicycle
from distrecon.stopping import stop_on_signals
from distrecon.world.model import World

log = logging.getLogger(__name__)


class FakeRos2Robot:
    def __init__(self, world: World, bus, robot_id: str, namespace: str, style: str = "rmw_zenoh", domain: int = 0,
                 rate: float = 50.0, log_path: str | None = None, start=None, distro: str = "jazzy",
                 cmd_type: str | None = None, frames: ros2.Frames | None = None, echo: bool = False):
        """rate: Hz of the integration and of odometry; cmd_type: twist or twist_stamped (None:
        the distribution's); frames: its odometry's frame ids (default odom, base_link); echo:
        also answer every command at once with an odometry carrying it (twist = the command),
        for round-trip benchmarks (roundtrip.py). ValueError for a bad option."""
        ros2.check_domain_id(domain)
        ros2.check_namespace(namespace)
        self.store = ros2.typestore(distro)
        self.frames = frames if frames is not None else ros2.Frames()
        self.bus, self.style, self.rate = bus, style, rate
        robot = world.robots[world.index(robot_id)]
        self.pose = list(start if start is not None else robot.start)  # world frame (ground truth)
        self.odom_origin = tuple(self.pose)  # its odometry starts at zero here, as a robot's does
        self.cmd = (0.0, 0.0)
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.cmd_topic = ros2.Topic(ros2.topic_name(namespace, "cmd_vel"), ros2.cmd_ros_type(cmd_type, distro), style,
                                    domain, distro)
        self.odom_topic = ros2.Topic(ros2.topic_name(namespace, "odom"), ros2.ODOMETRY, style, domain, distro)
        self.gid = ros2.gid_for(f"fake/{namespace}")
        self.seq = itertools.count(1)
        self.dropped_without_attachment = 0
        self.cmds_received = 0  # commands decoded and taken
        self.echo = echo
        self.log = open(log_path, "a") if log_path else None
        bus.subscribe_absolute(self.cmd_topic.key(self.store), self._on_cmd)

    def _on_cmd(self, key, payload, attachment) -> None:
        if self.style == "rmw_zenoh" and ros2.parse_attachment(attachment) is None:
            self.dropped_without_attachment += 1  # what rmw_zenoh does
            return
        try:
            v, w = ros2.decode_cmd(self.store, self.cmd_topic.ros_type, payload)
        except Exception:  # noqa: BLE001 - garbage on the wire
            return
        with self.lock:
            self.cmd = (v, w)
            self.cmds_received += 1
            pose = ros2.relative(self.odom_origin, self.pose)
        if self.echo:
            self._publish_odometry(pose, (v, w))

    def _publish_odometry(self, pose, twist) -> None:
        """Odometry of pose (x, y, yaw in the odometry frame) and body twist (v, omega), stamped now."""
        att = ros2.attachment(next(self.seq), self.gid) if self.style == "rmw_zenoh" else None
        odom = ros2.encode_odometry(self.store, pose, twist, time.time(), frame_id=self.frames.odom,
                                    child=self.frames.base)
        self.bus.publish_absolute(self.odom_topic.key(self.store), odom, att)

    def run(self) -> int:
        dt = 1.0 / self.rate
        start = time.monotonic()
        next_tick = start
        while not self.stop.is_set():
            with self.lock:
                v, w = self.cmd
            self.pose = [float(c) for c in unicycle.integrate(self.pose, v, w, dt)]
            self._publish_odometry(ros2.relative(self.odom_origin, self.pose), (v, w))
            if self.log:
                self.log.write(json.dumps({"t": time.time(), "pose": self.pose, "cmd": [v, w]}) + "\n")
                self.log.flush()
            next_tick += dt
            self.stop.wait(max(0.0, next_tick - time.monotonic()))
        if self.log:
            self.log.close()
        return 0


def main(world: World, bus, robot_id: str, **options) -> int:
    robot = FakeRos2Robot(world, bus, robot_id, **options)
    stop_on_signals(robot.stop)
    log.info("fake ROS 2 robot %s: cmd_vel on %s, odom on %s", robot_id, robot.cmd_topic.key(robot.store),
             robot.odom_topic.key(robot.store))
    return robot.run()
