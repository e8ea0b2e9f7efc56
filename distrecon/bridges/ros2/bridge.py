"""`distrecon bridge ros2`: one real robot, speaking ROS 2 over Zenoh, in the world's place.

The bridge fulfils the world contract (docs/world-contract.md) for one robot of the world file:
it publishes `robot/<id>/state` from the robot's odometry (nav_msgs/Odometry: its frame starts
where the robot stood, its start pose of the world file, unless `odom_frame="world"`) or a
motion-capture pose (geometry_msgs/PoseStamped, in the world frame), and turns the coordinator's
unicycle commands into geometry_msgs/TwistStamped (stamped with this host's ROS time, in the
robot's base frame) or geometry_msgs/Twist on the robot's cmd_vel. Its command gate refuses bad
commands and its watchdog sends a zero command the moment the last valid command is older than
`runtime.cmd_timeout` (cmd_vel is published at the control rate either way: drivers expect a
stream). A measurement whose header.frame_id (and odometry's child_frame_id) is not the one
expected (`ros2.Frames`) is refused, counted as `rejected.ros_frame_id` (or
`rejected.ros_child_frame_id`) and logged at a limited rate. A state is
published only for a measurement received since the last one published, and a measurement whose
header stamp is not newer than the last one taken is ignored, so a silent robot, or a driver
republishing a frozen odometry, goes stale at the coordinator instead of looking fresh.
`serve`: one run after another (the systemd unit), the robot stopped in between.

Time: a bridge keeps the run's time on its host's wall clock, from the epoch (t = 0) and the
duration that the recorder serves; tick k is at epoch + k dt on every robot, so hosts must be
synchronised (chrony or PTP) to well under a control period: the coordinator ages states and
dates commands (valid_until) on that clock. At t = duration a bridge's part in the run ends; the
run itself is ended by its owner (the recorder, for a run of bridges), never by a bridge, so that
neither a compromised robot nor a host whose clock jumps forward can end the fleet's run.

ROS 2 side (codec.py): rmw_zenoh keys of Jazzy (type hashes) or Humble (none), in a
ROS_DOMAIN_ID, with the attachment rmw_zenoh requires (or zenoh-bridge-ros2dds keys), CDR through
rosbags, rmw_zenoh graph tokens so that ROS 2 tools list the bridge. The ROS network may be
another Zenoh network than the run's (`--ros-connect`). Or DDS itself (style dds, dds.py): the
bridge is a DDS participant of the robot's domain, the robot's Fast DDS or Cyclone DDS stack
needs nothing else; before the run it waits (at most `RosSide.robot_wait`) for the robot's
cmd_vel subscription and measurement publisher to match, and fails in one line naming what
never appeared, a type name that differs or the QoS policy that cannot be matched. The same
gate, frame checks, watchdog and local commands on every style: only the ros_bus differs.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections import deque
from contextlib import ExitStack
from dataclasses import dataclass, replace

from distrecon.bridges.ros2 import codec as ros2
from distrecon.cores.world import CommandGate
from distrecon.errors import EXIT_INTERRUPTED, RunFailure, UsageError
from distrecon.nodes.base import RunClock
from distrecon.nodes.contract import WorldContract
from distrecon.protocol import schemas
from distrecon.stats import p50_p99_ms
from distrecon.transport.bus import Bus
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus
from distrecon.world.model import World

log = logging.getLogger(__name__)


STOP_REPEATS = 3  # a stop is sent this many times: the robot's link may drop one
SENT_AT_KEPT = 200  # ticks: a command answering an older state is not counted in the latency
STAMP_RESET = 1.0  # s: a measurement stamped this much before the newest means the robot's clock was reset
CLOCK_JUMP = 1.0  # s: the wall clock moving this much further than a tick means it was stepped
ROBOT_WAIT_MAX = 3600.0  # s: --robot-wait at most (a bridge waiting longer waits forever to its unit)
FRAME_LOG_PERIOD = 10.0  # s: a refused frame_id is logged at most this often (per reason)


class CmdVel:
    """A robot's cmd_vel: geometry_msgs/TwistStamped (header: this host's ROS time, the
    robot's base frame) or geometry_msgs/Twist in CDR, with rmw_zenoh's attachment (one
    publisher gid, increasing sequence numbers). Usable before the run's session exists, so
    that a (re)started bridge stops its robot first.

    cmd_type: twist or twist_stamped (None: the distribution's, ros2.DEFAULT_CMD_TYPE); distro:
    jazzy or humble (its keys); domain: the ROS_DOMAIN_ID. ValueError for a bad option."""

    def __init__(self, ros_bus, robot_id: str, namespace: str, topic: str = "cmd_vel", style: str = "rmw_zenoh",
                 domain: int = 0, legacy_attachment: bool = False, cmd_type: str | None = None,
                 distro: str = "jazzy", base_frame: str = "base_link"):
        if style not in ros2.STYLES:
            raise ValueError(f"style must be one of {', '.join(ros2.STYLES)}, not {style!r}")
        ros2.check_domain_id(domain)
        self.ros_bus, self.style, self.legacy = ros_bus, style, legacy_attachment
        self.base_frame = ros2.check_frame_id(base_frame, "--base-frame")
        self.store = ros2.typestore(distro)
        self.topic = ros2.Topic(ros2.topic_name(namespace, topic), ros2.cmd_ros_type(cmd_type, distro), style,
                                domain, distro)
        self.key = self.topic.key(self.store)
        self.gid = ros2.gid_for(f"distrecon-bridge/{namespace}/{robot_id}")
        self.seq = itertools.count(1)
        self.sent = 0

    def send(self, v: float, w: float) -> None:
        att = ros2.attachment(next(self.seq), self.gid, legacy=self.legacy) if self.style == "rmw_zenoh" else None
        payload = ros2.encode_cmd(self.store, self.topic.ros_type, v, w, time.time(), self.base_frame)
        self.ros_bus.publish_absolute(self.key, payload, att)
        self.sent += 1

    def stop(self) -> None:
        for _ in range(STOP_REPEATS):
            self.send(0.0, 0.0)


class Ros2Bridge(WorldContract):
    def __init__(self, world: World, bus: Bus, cmd_vel: CmdVel, robot_id: str, namespace: str,
                 odom_topic: str = "odom", pose_topic: str | None = None, odom_frame: str = "start",
                 latency_window: int = 2000, frames: ros2.Frames | None = None):
        """frames: the frame ids expected of the robot's measurements (default odom, base_link,
        world); the base frame is the commands' (cmd_vel.base_frame) unless given."""
        if robot_id not in world.ids:
            raise ValueError(f"no robot {robot_id!r} in {world.source} (robots: {', '.join(world.ids)})")
        if world.robots[world.index(robot_id)].dynamics != "unicycle":
            raise ValueError(f"robot {robot_id} is a {world.robots[world.index(robot_id)].dynamics}: the ROS 2 "
                             "bridge drives differential-drive (unicycle) robots with geometry_msgs/Twist(Stamped)")
        super().__init__(world, bus, f"bridge/{robot_id}", robot=robot_id)  # its robot's commands, local ones too
        self._sender = robot_id
        self.robot_id, self.cmd_vel, self.ros_bus = robot_id, cmd_vel, cmd_vel.ros_bus
        self.store = cmd_vel.store
        self.epoch = time.time()  # the run's epoch, set by each run (_run); the gate keeps the run's clock
        self.index = world.index(robot_id)
        self.uni = world.unicycle
        style, domain, distro = cmd_vel.style, cmd_vel.topic.domain, cmd_vel.topic.distro
        self.frames = frames if frames is not None else ros2.Frames(base=cmd_vel.base_frame)
        self._frame_logged: dict[str, float] = {}  # reason -> monotonic time it was last logged
        measured_type = ros2.POSE_STAMPED if pose_topic else ros2.ODOMETRY
        if odom_frame not in ("start", "world"):
            raise ValueError(f"odom_frame must be start or world, not {odom_frame!r}")
        # odometry starts at zero where the robot stands: at its start pose of the world file
        # (unless its odometry is already in the world frame); motion capture is in the world frame
        self.origin = world.robots[self.index].start if odom_frame == "start" and not pose_topic else (0.0, 0.0, 0.0)
        self.measured = ros2.Topic(ros2.topic_name(namespace, pose_topic or odom_topic), measured_type, style, domain,
                                   distro)
        self.namespace, self.style = namespace, style
        self.latest: ros2.Measured | None = None
        self.latest_rx = -math.inf
        self.latest_stamp = -math.inf  # s, the header stamp of the newest measurement taken
        self.published_stamp = -math.inf
        self.latency: deque[float] = deque(maxlen=latency_window)  # s, state published -> command sent on
        self.sent_at: dict[int, float] = {}  # state tick -> monotonic time it was published
        self._problems_told = 0  # (dds) QoS mismatches of the ros_bus logged so far
        self._robot_matched: dict[str, bool] = {}  # (dds) key -> whether its robot endpoint was matched at the last tick
        self.ros_bus.subscribe_absolute(self.measured.key(self.store), self.inbox_ros)

    # the ROS side enqueues too: the node's loop is the only thread that acts
    def inbox_ros(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        self.inbox.on_message("\0ros", payload)

    def announce(self) -> None:
        super().announce()
        if self.style == "rmw_zenoh":
            for token in ros2.liveliness_tokens(self.store, self.ros_bus.zid(), self.namespace,
                                                f"distrecon_bridge_{self.robot_id}", [self.cmd_vel.topic],
                                                [self.measured], self.cmd_vel.topic.domain):
                self.ros_bus.token_absolute(token)

    def _on_ros(self, payload: bytes) -> None:
        try:
            if self.measured.ros_type == ros2.ODOMETRY:
                m = ros2.decode_odometry(self.store, payload)
            else:
                m = ros2.decode_pose_stamped(self.store, payload)
        except Exception as exc:  # noqa: BLE001 - a robot's garbage must not stop the bridge
            self.count("rejected.ros_cdr")
            log.debug("bad ROS sample: %s", exc)
            return
        if not all(math.isfinite(v) for v in (*m.pose, *m.twist, m.stamp)):
            self.count("rejected.ros_non_finite")
            return
        if not self._frames_ok(m):
            return
        if m.stamp > 0 and self.latest_stamp - STAMP_RESET < m.stamp <= self.latest_stamp:
            self.count("ros_not_newer")  # repeated or reordered (0: unstamped, judged by arrival)
            return
        if m.stamp > 0 and m.stamp <= self.latest_stamp - STAMP_RESET:
            log.warning("bridge %s: the robot's stamps went back %.1f s (its clock was reset): taking them",
                        self.robot_id, self.latest_stamp - m.stamp)
            self.count("ros_stamp_resets")
        self.latest_stamp = m.stamp
        self.latest, self.latest_rx = ros2.in_world(m, self.origin), time.monotonic()
        self.count("ros_measurements")

    def _frames_ok(self, m: ros2.Measured) -> bool:
        """Whether a measurement is in the frames expected of it; if not it is counted as
        rejected.ros_frame_id (header.frame_id) or rejected.ros_child_frame_id (odometry's
        child_frame_id) and logged, at most once per FRAME_LOG_PERIOD per reason."""
        if self.measured.ros_type == ros2.ODOMETRY:
            checks = [("ros_frame_id", "header.frame_id", m.frame_id, self.frames.odom, "--odom-frame-id"),
                      ("ros_child_frame_id", "child_frame_id", m.child_frame_id, self.frames.base, "--base-frame")]
        else:
            checks = [("ros_frame_id", "header.frame_id", m.frame_id, self.frames.world, "--pose-frame-id")]
        for reason, field, got, expected, flag in checks:
            if got == expected:
                continue
            self.count(f"rejected.{reason}")
            now = time.monotonic()
            if now - self._frame_logged.get(reason, -math.inf) >= FRAME_LOG_PERIOD:
                self._frame_logged[reason] = now
                log.warning("bridge %s: refusing %s on %s: %s %r, expected %r (%s); %d refused so far",
                            self.robot_id, self.measured.ros_type, self.measured.name, field, got[:64], expected,
                            flag, self.counters[f"rejected.{reason}"])
            return False
        return True

    def actuate(self, i: int, v) -> None:
        """Its robot's command in force, v (2,) = (v m/s, omega rad/s), on cmd_vel now."""
        self.cmd_vel.send(float(v[0]), float(v[1]))
        self.counters["twists_published"] = self.cmd_vel.sent

    def _on_cmd(self, key: str, payload: bytes) -> None:
        """A coordinator's command (its robot's row of a TeamCommand, or on robot/<id>/local the
        agent's local one), applied on receipt if it acts (`take`: within the wheels' limits, the
        gate scales)."""
        for msg in self._commands(key, payload):  # or the shards' Schedule (every robot's: `take` feeds the gate)
            if msg["header"]["robot"] != self.robot_id and msg["schema"] != schemas.SCHEDULE:
                continue
            if self.take(msg, self._now()) is not None and msg["schema"] == schemas.COMMAND:
                sent = self.sent_at.pop(msg["tick"], None)
                if sent is not None:
                    self.latency.append(time.monotonic() - sent)

    def run(self, epoch: float | None = None, serve: bool = False) -> int:
        """Tick k of the run is at wall-clock time epoch + k dt (the recorder's epoch unless
        given): every bridge of a team publishes on the same grid, so the coordinator gets a
        tick's states together, and every one ends the run at t = duration (the first run/end
        counts). The watchdog runs at the instant a command goes stale, not at the next tick.

        serve: run after run, as a service does: when a run ends (or the recorder still serves
        one that is over) wait for the recorder's next epoch instead of exiting. Returns 0, or
        1 for a run that is over before the bridge could join it (not serving)."""
        self.cmd_vel.stop()  # whatever a previous bridge left the robot doing
        log.info("bridge %s: %s commands on %s; %s from %s (frames: %s)", self.robot_id, self.cmd_vel.topic.ros_type,
                 self.cmd_vel.key, self.measured.ros_type, self.measured.key(self.store), self.frames)
        try:
            self.announce()
            if not serve:
                clock = RunClock(epoch) if epoch is not None else self.run_clock()
                return self._run(clock) if clock is not None else 0  # None: stopped while waiting
            last = None
            while not self.stop.is_set():
                clock = self._next_run(last)
                if clock is None:  # stopped while waiting
                    break
                self._run(clock)
                self.cmd_vel.stop()  # between runs the robot stands
                last = clock.epoch
                self.gate = CommandGate(self.world)  # the next run's commands count from tick 0 again
                self.sent_at.clear()
            return 0
        finally:
            self.cmd_vel.stop()  # leave the robot standing, however the bridge ends
            self.counters["twists_published"] = self.cmd_vel.sent

    def _world_of(self, clock: RunClock) -> World:
        """The world file's, lasting as long as the run the recorder serves (up --duration)."""
        if clock.duration is None or clock.duration == self.world.duration:
            return self.world
        return replace(self.world, duration=clock.duration)  # checked finite > 0 by Node.run_clock

    def _over(self, clock: RunClock) -> bool:
        return math.floor((time.time() - clock.epoch) / self.world.control.dt) + 1 > self._world_of(clock).ticks

    def _next_run(self, last: float | None) -> RunClock | None:
        """The recorder's clock of a run that is not the last one served and is not over."""
        waiting_logged = False
        while True:
            clock = self.run_clock()
            if clock is None or (clock.epoch != last and not self._over(clock)):
                return clock
            if not waiting_logged:
                log.info("bridge %s: waiting for the next run", self.robot_id)
                waiting_logged = True
            self._idle(1.0)

    def _idle(self, seconds: float) -> None:
        """Wait between runs: keep the robot's newest measurement, drop run messages."""
        deadline = time.monotonic() + seconds
        while not self.stop.is_set() and (left := deadline - time.monotonic()) > 0:
            ev = self.next_event(left)
            if ev is not None and ev[0] == "msg" and ev[1] == "\0ros":
                self.isolated(self._on_ros, ev[2])

    def _run(self, clock: RunClock) -> int:
        if self._over(clock):
            log.error("the run started %.1f s ago and lasts %.1f s: it is over", time.time() - clock.epoch,
                      self._world_of(clock).duration)
            return 1
        if self._world_of(clock) is not self.world:
            log.info("bridge %s: the run lasts %g s (the recorder's), not the world file's %g s", self.robot_id,
                     clock.duration, self.world.duration)
            self.world = self._world_of(clock)
            self.decoder = schemas.Decoder.for_world(self.world)  # its bounds follow the run's length
        epoch = self.epoch = clock.epoch
        self.gate.instance = epoch  # commands of another instance of this run are refused
        dt, ticks = self.world.control.dt, self.world.ticks
        k = max(0, math.floor((time.time() - epoch) / dt) + 1)
        log.info("bridge %s: run epoch %.3f, first tick %d of %d", self.robot_id, epoch, k, ticks)
        while not self.stop.is_set() and k <= ticks:
            tick_at = time.monotonic() + (epoch + k * dt - time.time())
            due = self.gate.next_deadline(self.index)  # the watchdog's next instant, on the run's clock
            wake = min(tick_at, time.monotonic() + due - self._now() + 1e-3)
            ev = self.next_event(max(0.0, wake - time.monotonic()))
            if ev is not None and ev[0] == "msg":
                if ev[1] == "\0ros":
                    self.isolated(self._on_ros, ev[2])
                else:
                    self.isolated(self._on_cmd, ev[1], ev[2])
            self._watchdog(self._now())  # zero, or the local command taking over, on cmd_vel at once
            if time.monotonic() < tick_at:
                continue
            self._tick(k, time.time() - epoch)
            k += 1
            behind = math.floor((time.time() - epoch) / dt) + 1
            if behind > k:
                self.count("deadline_misses")
                if behind - k > CLOCK_JUMP / dt:  # not a late tick: the host's clock stepped forward
                    self.count("clock_jumps")
                    log.error("bridge %s: this host's clock jumped %.1f s forward; is it synchronised?",
                              self.robot_id, (behind - k) * dt)
                k = behind
        if k > ticks:  # the run is over for this robot; ending the run is its owner's (never a bridge's)
            log.info("bridge %s: the run is over at tick %d; this robot's part ends", self.robot_id, ticks)
        self.publish_status(time.time() - epoch, final=True)
        return 0

    def _publish_states(self, k: int, t: float) -> None:
        """Its robot's state of tick k at run time t (s), from a measurement taken since the last
        one published (none: nothing, the robot goes stale)."""
        if self.latest is None or self.latest_rx <= self.published_stamp:
            return
        m = self.latest
        self._publish_state(self.index, k, t, m.pose, m.twist)
        self.count("states_published")
        self.published_stamp = self.latest_rx
        self.sent_at[k] = time.monotonic()
        while next(iter(self.sent_at)) < k - SENT_AT_KEPT:  # ticks only grow: the oldest first
            del self.sent_at[next(iter(self.sent_at))]

    def _report_qos_mismatches(self) -> None:
        """(dds) A remote endpoint on the robot's topics whose QoS cannot be matched, seen since the
        robot's own matched: logged once, in one line, and counted (ros_qos_mismatches)."""
        problems = self.ros_bus.problems()
        for line in problems[self._problems_told:]:
            log.error("bridge %s: %s", self.robot_id, line)
            self.count("ros_qos_mismatches")
        self._problems_told = len(problems)

    def _watch_robot(self, t: float) -> None:
        """(dds) The robot's endpoints, by the match counts of the cmd_vel writer (publication
        matched) and the measurement reader (subscription matched), polled at each tick (t: run
        time, s). Endpoints that go away (a robot that died or left: Cyclone drops it when its
        lease ends) are logged in one WARNING naming their topics and the time, and counted once
        (robot_lost); their return is logged as INFO."""
        lost, back = [], []
        for key, what in ((self.cmd_vel.key, f"cmd_vel subscription of {self.cmd_vel.topic.name}"),
                          (self.measured.key(self.store), f"publisher of {self.measured.name}")):
            now = self.ros_bus.matched(key) > 0
            was = self._robot_matched.get(key)
            self._robot_matched[key] = now
            if was is not None and was != now:
                (back if now else lost).append(what)
        if lost:
            self.count("robot_lost")
            log.warning("bridge %s: the robot's %s went away at run time %.2f s (%s UTC): is the robot up?",
                        self.robot_id, " and ".join(lost), t, time.strftime("%H:%M:%S", time.gmtime(self.epoch + t)))
        if back:
            log.info("bridge %s: the robot's %s is back at run time %.2f s", self.robot_id, " and ".join(back), t)

    def _now(self) -> float:
        """The run's clock (s): this host's wall clock minus the run's epoch."""
        return time.time() - self.epoch

    def _tick(self, k: int, t: float) -> None:
        """Tick k at run time t (s): the stream of cmd_vel, the state, the status."""
        if self.style == "dds":
            self._report_qos_mismatches()
            self._watch_robot(t)
        self._gate_counters()
        if self.gate.held(self.index):  # the stream drivers expect: zero, or the agent's local command
            self.actuate(self.index, self.gate.command(self.index))
        self._publish_states(k, t)
        if self.latency:
            p = p50_p99_ms(self.latency)
            self.counters["latency_p50_ms"], self.counters["latency_p99_ms"] = p["p50_ms"], p["p99_ms"]
        self.publish_status(t)


@dataclass(frozen=True)
class RosSide:
    """How the bridge reaches its robot: the robot's ROS names and, when the robot is its own
    Zenoh network (`connect`), that network's endpoints; for style dds the Cyclone config
    (`dds_config`, XML; None: CYCLONEDDS_URI, else loopback only) and how long to wait for the
    robot's topics (`robot_wait`, s)."""

    namespace: str
    style: str = "rmw_zenoh"
    domain: int = 0  # ROS_DOMAIN_ID, 0..232
    distro: str = "jazzy"  # jazzy (type hashes in keys) or humble (none)
    cmd_type: str | None = None  # twist or twist_stamped; None: the distribution's (ros2.DEFAULT_CMD_TYPE)
    cmd_topic: str = "cmd_vel"
    odom_topic: str = "odom"
    pose_topic: str | None = None
    odom_frame: str = "start"  # where the odometry frame is: start (the world file's start pose) or world
    frames: ros2.Frames = ros2.Frames()  # the frame ids expected (odom, base, world)
    legacy_attachment: bool = False
    connect: tuple[str, ...] = ()
    mode: str = "client"
    dds_config: str | None = None
    robot_wait: float = 10.0  # s

    def __post_init__(self):
        ros2.check_namespace(self.namespace)
        if self.style == "dds" and self.connect:
            raise ValueError("--ros-connect is a Zenoh network: the dds style reaches the robot over DDS")
        if not (math.isfinite(self.robot_wait) and 0 < self.robot_wait <= ROBOT_WAIT_MAX):
            raise ValueError(f"--robot-wait {self.robot_wait!r}: expected seconds > 0, at most {ROBOT_WAIT_MAX:g}")


def main(world: World, robot_id: str, run_session: SessionOptions, run: str, ros: RosSide,
         epoch: float | None = None, serve: bool = False) -> int:
    """The bridge process. The robot's side opens first when it is its own network (DDS, or
    `connect`): a (re)started bridge stops its robot before it waits for the run's network (up
    to the client's connect timeout) and the run's epoch. On the run's network the first stop
    follows its opening. Bad ROS names or options raise UsageError; over DDS, a robot whose
    topics do not match within ros.robot_wait raises RunFailure naming why."""
    with ExitStack() as stack:
        def cmd_vel_on(ros_bus):
            try:
                return CmdVel(ros_bus, robot_id, ros.namespace, ros.cmd_topic, ros.style, ros.domain,
                              ros.legacy_attachment, cmd_type=ros.cmd_type, distro=ros.distro,
                              base_frame=ros.frames.base)
            except ValueError as exc:
                raise UsageError(str(exc)) from None

        cmd_vel = None
        if ros.style == "dds":  # the robot's DDS domain
            from distrecon.bridges.ros2.dds import DdsBus

            try:
                dds_bus = DdsBus(ros.domain, ros.dds_config)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            cmd_vel = cmd_vel_on(stack.enter_context(dds_bus))
            cmd_vel.stop()
        elif ros.connect:  # the robot's own ROS 2 network
            cmd_vel = cmd_vel_on(stack.enter_context(ZenohBus(
                SessionOptions(mode=ros.mode, listen=(), connect=ros.connect), "ros", block=False)))
            cmd_vel.stop()
        bus = stack.enter_context(ZenohBus(run_session, run, block=False))  # a dead link must never stall the watchdog
        cmd_vel = cmd_vel or cmd_vel_on(bus)
        try:
            node = Ros2Bridge(world, bus, cmd_vel, robot_id, ros.namespace, odom_topic=ros.odom_topic,
                              pose_topic=ros.pose_topic, odom_frame=ros.odom_frame, frames=ros.frames)
        except ValueError as exc:
            cmd_vel.stop()
            raise UsageError(str(exc)) from None
        node.install_signal_handlers()
        if ros.style == "dds":
            log.info("bridge %s: waiting up to %g s for the robot's topics on DDS domain %d", robot_id, ros.robot_wait,
                     ros.domain)
            problem = cmd_vel.ros_bus.wait_matched([cmd_vel.key, node.measured.key(node.store)], ros.robot_wait,
                                                   node.stop)
            if node.stop.is_set():  # SIGINT / SIGTERM while waiting for the robot: interrupted, as every verb
                return EXIT_INTERRUPTED
            if problem is not None:
                raise RunFailure(f"bridge {robot_id}: {problem}")
            log.info("bridge %s: the robot's topics matched on DDS domain %d", robot_id, ros.domain)
        return node.run(epoch, serve=serve)
