"""The world contract (docs/world-contract.md), checked against every world implementation.

Each implementation is a parameter: a way to start a process that plays the world for
worlds/patrol5.toml on a run of ours. The test plays the coordinator over a real Zenoh session.
A bridge to real robots joins by adding an entry to IMPLEMENTATIONS: the ROS 2 bridge does, on
each of its styles (rmw_zenoh on Jazzy and Humble, and DDS: in front of Cyclone DDS robots and of
Fast DDS robots, a DDS stack we did not write).
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import msgpack
import numpy as np
import pytest
from dds_helpers import fastdds_robot, free_domain
from runtime_helpers import WORLDS

from distrecon.protocol import keys, schemas
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus, free_port
from distrecon.world.load import load_world

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
WORLD = WORLDS / "patrol5.toml"


@dataclass(frozen=True)
class Implementation:
    """How to start a world: the processes (argv lists for a clock), the liveliness names it
    announces, the node whose status counts a robot's commands, what it supports."""

    processes: Callable[[str], list[list[str]]]
    tokens: list[str]
    status_node: Callable[[str], str]
    caps: frozenset = frozenset()


def simulator(engine):
    def argv(clock):
        return [["world", str(WORLD), "--engine", engine, "--clock", clock, "--no-wait", "--duration", "3600",
                 "--aux", "direct", *LOCAL]]  # the contract is on the plain keys: the channel is not a world
    return Implementation(argv, ["world"], lambda robot: "world", frozenset({"lockstep"}))


LOCAL = ("--set", "local.enabled=true")  # worlds take their agents' local commands (docs/world-contract.md)
BRIDGE_EPOCH = {}  # the epoch the bridges of a clock were given (their run's instance)


def ros2_bridges(*ros_flags, fake_flags=(), dds=False):
    """A ROS 2 bridge per robot, each in front of a fake ROS 2 robot speaking rmw_zenoh (or the
    ROS flags' style), both given the same ROS flags (distribution, domain, command type, frame
    ids); fake_flags: the fake robots' alone. dds: both on DDS, in a domain no one else on this
    host uses (loopback only)."""
    def argv(clock):
        out, epoch = [], f"{time.time():.3f}"  # no recorder here: the run's t = 0 is now
        BRIDGE_EPOCH[clock] = float(epoch)
        flags = [*ros_flags, "--style", "dds", "--domain-id", str(free_domain())] if dds else list(ros_flags)
        for r in ROBOTS:
            out.append(["fake-ros2-robot", str(WORLD), "--robot", r, *flags, *fake_flags])
            out.append(["bridge", "ros2", str(WORLD), "--robot", r, "--aux", "direct", "--duration", "3600",
                        "--epoch", epoch, *LOCAL, *flags])
        return out
    return argv


def fastdds_bridges(clock):
    """A DDS bridge per robot in front of a Fast DDS robot (tests/fastdds: another vendor's DDS
    stack, ROS 2's default RMW; skipped where it cannot be built)."""
    robot, domain = str(fastdds_robot()), str(free_domain())
    epoch = f"{time.time():.3f}"
    BRIDGE_EPOCH[clock] = float(epoch)
    out = []
    for r in ROBOTS:
        out.append([robot, domain, r])
        out.append(["bridge", "ros2", str(WORLD), "--robot", r, "--aux", "direct", "--duration", "3600",
                    "--epoch", epoch, *LOCAL, "--style", "dds", "--domain-id", domain])
    return out


ROBOTS = ["r1", "r2", "r3", "r4", "r5"]
# Humble's keys (no type hashes), Twist, a ROS_DOMAIN_ID and a robot's own frame names
HUMBLE = ("--ros-distro", "humble", "--cmd-type", "twist", "--domain-id", "17", "--odom-frame-id", "odom_wheels",
          "--base-frame", "base_footprint")
IMPLEMENTATIONS = {
    "kinematic": simulator("kinematic"),
    "pybullet": simulator("pybullet"),
    "ros2_bridge": Implementation(ros2_bridges(), [f"bridge/{r}" for r in ROBOTS], lambda robot: f"bridge/{robot}"),
    "ros2_bridge_humble": Implementation(ros2_bridges(*HUMBLE), [f"bridge/{r}" for r in ROBOTS],
                                         lambda robot: f"bridge/{robot}"),
    # ROS 2 over DDS (Cyclone DDS on both sides), the robots' odometry best effort
    "ros2_bridge_dds": Implementation(ros2_bridges(fake_flags=("--odom-reliability", "best_effort"), dds=True),
                                      [f"bridge/{r}" for r in ROBOTS], lambda robot: f"bridge/{robot}"),
    "ros2_bridge_fastdds": Implementation(fastdds_bridges, [f"bridge/{r}" for r in ROBOTS],
                                          lambda robot: f"bridge/{robot}"),
}


class WorldUnderTest:
    """A world process on our hub, with what it publishes collected as it arrives."""

    def __init__(self, name, clock, tmp_path):
        impl = IMPLEMENTATIONS[name]
        self.caps, self.status_node = impl.caps, impl.status_node
        self.world = load_world(WORLD)
        port = free_port()
        run = f"contract-{name}-{clock}-{port}"
        self.bus = ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)), run)
        self.decoder = schemas.Decoder(self.world.ids)
        self.states = defaultdict(list)  # robot -> [(receipt time, message)]
        self.status = defaultdict(list)  # node -> [counters]
        self.invalid = []
        self.up = set()
        self._tick = 0
        self.bus.subscribe("robot/*/state", self._on_state)
        self.bus.subscribe("node/**", self._on_status)
        argvs = impl.processes(clock)
        self.epoch = BRIDGE_EPOCH.pop(clock, None)  # bridges: the epoch given; a world announces its own
        self.bus.subscribe(keys.run_start(), self._on_start)
        self.bus.watch(keys.alive("**"), lambda key, up: up and self.up.add(key[len("alive/"):]))
        self.log = open(tmp_path / f"world-{name}-{clock}.log", "w")
        def command(argv):  # a distrecon verb on our hub, or a program of its own (an absolute path)
            if Path(argv[0]).is_absolute():
                return argv
            return [sys.executable, "-m", "distrecon", *argv, "--run", run, "--connect", f"tcp/127.0.0.1:{port}"]

        self.procs = [subprocess.Popen(command(argv), stdout=self.log, stderr=subprocess.STDOUT,
                                       start_new_session=True) for argv in argvs]
        deadline = time.monotonic() + 60
        try:
            while not set(impl.tokens) <= self.up:
                assert time.monotonic() < deadline, f"the world never announced itself ({sorted(self.up)})"
                assert all(p.poll() is None for p in self.procs), "a world process exited at start"
                time.sleep(0.05)  # polling liveliness with a deadline
        except BaseException:
            self.close()  # no fixture will: stop what we started
            raise

    def _on_state(self, key, payload):
        try:
            msg = self.decoder.decode(payload, schemas.ROBOT_STATE)
        except schemas.Rejected as exc:
            self.invalid.append((key, exc.reason))
            return
        self.states[keys.kind(key)[1]].append((time.monotonic(), msg))

    def _on_start(self, key, payload):
        self.epoch = self.decoder.decode(payload, schemas.RUN_START)["epoch"]

    def _on_status(self, key, payload):
        msg = self.decoder.decode(payload, schemas.NODE_STATUS)
        self.status[msg["node"]].append(msg["counters"])

    def command(self, robot, v, tick=None, mode="unicycle", shard=None):
        """A command (from coordinator shard `shard`: None, the unsharded coordinator); without a
        tick, the next of an increasing count (a world refuses older ones)."""
        if tick is None:
            self._tick += 1
            tick = self._tick
        # the run instance the world serves (realtime): a command without it, or of another, is refused
        self.bus.publish(keys.cmd(robot), schemas.encode(schemas.command(robot, tick, 0.0, mode, v, tick,
                                                                         instance=self.epoch, shard=shard)))

    def schedule(self, tick, owner):
        """The scheduling shard's Schedule of `tick`: owner, each robot's shard of 2; of the run
        instance the world serves, as the commands (realtime: another's is refused)."""
        self.bus.publish(keys.schedule(), schemas.encode(schemas.schedule(tick, 0.0, tick, None, [], [], owner, 2,
                                                                          self.world.ids, instance=self.epoch)))

    def latest(self, robot):
        return self.states[robot][-1][1]

    def wait_states(self, robot, n, timeout=30):
        deadline = time.monotonic() + timeout
        while len(self.states[robot]) < n:
            assert time.monotonic() < deadline, f"fewer than {n} states of {robot}"
            time.sleep(0.02)  # polling with a deadline

    def counter(self, name, at_least, robot="r1", timeout=10):
        """A counter of the node that handles robot's commands, once it reaches at_least."""
        history = self.status[self.status_node(robot)]
        deadline = time.monotonic() + timeout
        while not (history and history[-1].get(name, 0) >= at_least):
            assert time.monotonic() < deadline, f"{name} never reached {at_least}: {history[-1:]}"
            time.sleep(0.05)  # polling with a deadline
        return history[-1][name]

    def last_counter(self, name, robot):
        history = self.status[self.status_node(robot)]
        return history[-1].get(name, 0) if history else 0

    def close(self):
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        self.bus.close()
        self.log.close()


@pytest.fixture(scope="module", params=list(IMPLEMENTATIONS))
def realtime_world(request, tmp_path_factory):
    w = WorldUnderTest(request.param, "realtime", tmp_path_factory.mktemp(request.param))
    yield w
    w.close()
    assert all(p.returncode in (0, -15) for p in w.procs), "a world must stop cleanly on SIGTERM"


def drive(w, robot, v, seconds, rate=20.0, shard=None):
    """Send the same command at `rate` Hz for `seconds` (from coordinator shard `shard`)."""
    for _ in range(int(seconds * rate)):
        w.command(robot, v, shard=shard)
        time.sleep(1.0 / rate)  # a command stream at the control rate


def test_publishes_every_robot_at_the_control_rate(realtime_world):
    w = realtime_world
    for rid in w.world.ids:
        w.wait_states(rid, 5)
    start = {rid: len(w.states[rid]) for rid in w.world.ids}
    t0 = time.monotonic()
    time.sleep(2.0)  # measuring a rate over a fixed interval
    elapsed = time.monotonic() - t0
    for rid in w.world.ids:
        got = w.states[rid][start[rid]:]
        assert 0.8 * w.world.control.rate * elapsed <= len(got) <= 1.2 * w.world.control.rate * elapsed, rid
        seqs = [m["header"]["seq"] for _, m in w.states[rid]]
        stamps = [m["header"]["stamp"] for _, m in w.states[rid]]
        assert all(b > a for a, b in zip(seqs, seqs[1:])) and all(b >= a for a, b in zip(stamps, stamps[1:]))
        assert all(m["header"]["robot"] == rid for _, m in w.states[rid])
    assert not w.invalid


def test_unicycle_commands_mean_forward_speed_and_yaw_rate(realtime_world):
    w = realtime_world
    w.wait_states("r1", 1)
    still = np.array(w.latest("r5")["pose"])
    x0, y0, th0 = w.latest("r1")["pose"]
    drive(w, "r1", [0.3, 0.0], 1.5)
    x1, y1, th1 = w.latest("r1")["pose"]
    forward = (x1 - x0) * math.cos(th0) + (y1 - y0) * math.sin(th0)
    sideways = -(x1 - x0) * math.sin(th0) + (y1 - y0) * math.cos(th0)
    assert 0.3 <= forward <= 0.5 and abs(sideways) < 0.05 and abs(th1 - th0) < 0.1
    drive(w, "r1", [0.0, 0.8], 1.0)
    turned = math.remainder(w.latest("r1")["pose"][2] - th1, 2 * math.pi)
    assert 0.5 <= turned <= 1.0  # counter-clockwise
    assert np.linalg.norm(np.array(w.latest("r5")["pose"]) - still) < 1e-3  # nobody else moved


def test_watchdog_stops_a_robot_whose_commands_stop(realtime_world):
    w = realtime_world
    before = w.last_counter("watchdog_stops", "r2")
    drive(w, "r2", [0.3, 0.0], 1.0)
    assert np.linalg.norm(w.latest("r2")["twist"][:2]) > 0.2
    last = time.monotonic()
    deadline = last + 3.0
    while np.linalg.norm(w.latest("r2")["twist"]) > 1e-3:
        assert time.monotonic() < deadline, "the robot did not stop"
        time.sleep(0.01)  # polling with a deadline
    stopped = w.states["r2"][-1][0]
    # cmd_timeout, one tick for the watchdog to notice, and (PyBullet) braking
    assert stopped - last <= w.world.runtime.cmd_timeout + 0.35
    assert w.counter("watchdog_stops", before + 1, robot="r2") >= before + 1


def test_bad_commands_are_refused_and_counted(realtime_world):
    w = realtime_world
    w.wait_states("r3", 1)
    pose = np.array(w.latest("r3")["pose"])
    header = {"robot": "r3", "seq": 0, "stamp": 0.0}
    for _ in range(10):
        w.command("r3", [0.5, 0.0], mode="single_integrator")  # wrong mode for a unicycle
        w.bus.publish(keys.cmd("r3"), msgpack.packb({"schema": schemas.COMMAND, "header": header,
                                                      "mode": "unicycle", "v": [math.nan, 0.0], "tick": 0}))
        w.bus.publish(keys.cmd("r3"), schemas.encode(schemas.command("r4", 0, 0.0, "unicycle", [0.5, 0.0], 0)))
        w.bus.publish(keys.cmd("r3"), b"\x93garbage")
        w.bus.publish(keys.cmd("r3"), msgpack.packb({"schema": "distrecon.Command/7", "header": header}))
        time.sleep(0.05)  # a stream of bad commands
    for reason in ("wrong_mode", "bad_field", "wrong_robot", "malformed", "wrong_version"):
        assert w.counter(f"rejected.{reason}", 10, robot="r3") >= 10, reason
    assert np.linalg.norm(np.array(w.latest("r3")["pose"]) - pose) < 1e-3


def test_commands_beyond_the_robots_limits_are_scaled_down(realtime_world):
    """A world enforces the robot's limits: 50 m/s forward (within what a decoder accepts, far
    beyond the robot) moves it no faster than its wheels."""
    w = realtime_world
    w.wait_states("r4", 1)
    limit = w.world.unicycle.wheel_speed_limit
    x0, y0, _ = w.latest("r4")["pose"]
    t0 = w.latest("r4")["header"]["stamp"]
    drive(w, "r4", [50.0, 0.0], 0.5)
    x1, y1, _ = w.latest("r4")["pose"]
    t1 = w.latest("r4")["header"]["stamp"]
    assert all(np.linalg.norm(m["twist"][:2]) <= limit + 1e-6 for _, m in w.states["r4"])
    assert math.hypot(x1 - x0, y1 - y0) <= limit * (t1 - t0) + 0.05
    assert w.counter("commands_limited", 1, robot="r4") >= 1


def test_a_local_command_acts_only_while_no_coordinator_command_is_in_force(realtime_world):
    """The local safety layer's seam: a robot whose coordinator commands stopped keeps moving on
    its agent's local commands past cmd_timeout, says so in its states, and stops on the
    watchdog once those stop too."""
    w = realtime_world
    w.wait_states("r5", 1)
    drive(w, "r5", [0.3, 0.0], 0.5)
    tick = w._tick
    t_end = time.monotonic() + w.world.runtime.cmd_timeout + 1.0
    while time.monotonic() < t_end:  # the coordinator is gone; the agent steers (a slow turn)
        tick += 1
        now = time.time() - w.epoch
        w.bus.publish(keys.local_cmd("r5"), schemas.encode(schemas.local_command(
            "r5", tick, now, "unicycle", [0.2, 0.5], now + 0.25, "solved", False)))
        time.sleep(0.05)  # a local command stream at the control rate
    last = w.latest("r5")
    assert last.get("local") is True and np.linalg.norm(last["twist"][:2]) > 0.1
    assert w.counter("local_takeovers", 1, robot="r5") >= 1
    deadline = time.monotonic() + 3.0
    while np.linalg.norm(w.latest("r5")["twist"]) > 1e-3:
        assert time.monotonic() < deadline, "the robot did not stop once the local commands stopped"
        time.sleep(0.01)  # polling with a deadline
    assert w.counter("watchdog_stops", 1, robot="r5") >= 1


def test_a_command_from_a_shard_not_owning_its_robot_is_refused_and_counted(realtime_world):
    """Coordinator shards: a world (or bridge) takes the Schedules, and a command from a shard
    that does not own the robot at its tick (here, newer than every Schedule: the newest's) is
    refused and counted; its owner's acts. Commands without a shard (the other tests') are
    judged as ever."""
    w = realtime_world
    w.wait_states("r1", 1)
    w.schedule(w._tick + 1, [1, 0, 0, 0, 0])  # r1 is shard 1's
    w.counter("schedules", 1, robot="r1")
    pose = np.array(w.latest("r1")["pose"])
    drive(w, "r1", [0.3, 0.0], 0.5, shard=0)
    assert w.counter("rejected.not_owner", 10, robot="r1") >= 10
    assert np.linalg.norm(np.array(w.latest("r1")["pose"]) - pose) < 1e-3
    drive(w, "r1", [0.3, 0.0], 0.5, shard=1)
    assert np.linalg.norm(np.array(w.latest("r1")["pose"])[:2] - pose[:2]) > 0.05


@pytest.mark.parametrize("name", [n for n, impl in IMPLEMENTATIONS.items() if "lockstep" in impl.caps])
def test_lockstep_waits_for_the_schedule_of_sharded_commands(name, tmp_path):
    """A lockstep world keeps waiting a tick's sharded commands that arrive before its Schedule (the
    shards' processes race the scheduling shard's), and goes on once it is in."""
    w = WorldUnderTest(name, "lockstep", tmp_path)
    try:
        for rid in w.world.ids:
            w.wait_states(rid, 1)
        for rid in w.world.ids:
            w.command(rid, [0.2, 0.0], tick=0, shard=0)
        w.wait_states("r1", 2, timeout=5)  # the tick is re-published: its commands wait
        assert all(m["header"]["seq"] == 0 for _, m in w.states["r1"])
        w.schedule(0, [0] * w.world.n)
        deadline = time.monotonic() + 10
        while not any(m["header"]["seq"] == 1 for _, m in w.states["r1"]):
            assert time.monotonic() < deadline, "tick 1 never came"
            time.sleep(0.02)  # polling with a deadline
        assert next(m for _, m in w.states["r1"] if m["header"]["seq"] == 1)["applied"][0] == 0  # tick 0's acted
    finally:
        w.close()


@pytest.mark.parametrize("name", [n for n, impl in IMPLEMENTATIONS.items() if "lockstep" in impl.caps])
def test_lockstep_waits_for_every_command_of_the_tick(name, tmp_path):
    w = WorldUnderTest(name, "lockstep", tmp_path)
    try:
        for rid in w.world.ids:
            w.wait_states(rid, 1)
        assert all(m["header"]["seq"] == 0 for rid in w.world.ids for _, m in w.states[rid])
        for rid in w.world.ids[:-1]:
            w.command(rid, [0.2, 0.0], tick=0)
        w.wait_states("r1", 2, timeout=5)  # the tick is re-published while r5's command is missing
        assert all(m["header"]["seq"] == 0 for _, m in w.states["r1"])
        w.command(w.world.ids[-1], [0.2, 0.0], tick=0)
        deadline = time.monotonic() + 10
        while not any(m["header"]["seq"] == 1 for _, m in w.states["r1"]):
            assert time.monotonic() < deadline, "tick 1 never came"
            time.sleep(0.02)  # polling with a deadline
        one = next(m for _, m in w.states["r1"] if m["header"]["seq"] == 1)
        assert one["header"]["stamp"] == pytest.approx(w.world.control.dt)
    finally:
        w.close()
