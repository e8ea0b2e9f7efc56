"""ROS 2 over DDS with a real DDS stack (Cyclone DDS) on both sides, over loopback only.

The DDS bus in-process: which publishers and subscriptions the bridge's endpoints match (a
best-effort reader matches a reliable and a best-effort publisher alike), and the one line it
gives for each way of not matching (another type name, a QoS policy, nothing there). The
loopback-only config as Cyclone itself reads it (its own trace). And the done-when run: the
fake DDS robots and `up lab3 --without world --clock realtime` with one DDS bridge per robot run
lab3 to its end, safe and every window met, exit 0, with the robots' odometry reliable and then
best effort; a robot whose type name or QoS cannot be matched fails its bridge in one line.

Every participant runs in a DDS domain no one else on this host uses (dds_helpers.free_domain);
processes are stopped by their process group, also when a test fails.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from dds_helpers import fastdds_robot, free_domain
from runtime_helpers import WORLDS, Processes, UpRun, expected_code

from distrecon.bridges.ros2 import codec as ros2

dds = pytest.importorskip("distrecon.bridges.ros2.dds")  # the `dds` extra (in `test`)

LAB3 = WORLDS / "lab3.toml"
STORE = ros2.typestore()
CMD = ros2.Topic("/r1/cmd_vel", ros2.TWIST_STAMPED, "dds").key(STORE)
ODOM = ros2.Topic("/r1/odom", ros2.ODOMETRY, "dds").key(STORE)


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        assert time.monotonic() < deadline, what
        time.sleep(0.01)  # polling with a deadline
    return value


@pytest.mark.parametrize("reliability", ["reliable", "best_effort"])
def test_the_bridges_reader_matches_a_reliable_or_a_best_effort_odometry_publisher(reliability):
    got = []
    domain = free_domain()
    with dds.DdsBus(domain) as bridge, dds.DdsBus(domain, writer_qos=ros2.DdsQos(reliability=reliability)) as robot:
        bridge.subscribe_absolute(ODOM, lambda key, payload, att: got.append(ros2.decode_odometry(STORE, payload)))
        robot.subscribe_absolute(CMD, lambda key, payload, att: None)
        bridge.publish_absolute(CMD, ros2.encode_twist_stamped(STORE, 0.0, 0.0, time.time()))
        robot.publish_absolute(ODOM, ros2.encode_odometry(STORE, (0.0, 0.0, 0.0), (0.0, 0.0), time.time()))
        assert bridge.wait_matched([CMD, ODOM], 10.0) is None
        for k in range(5):
            robot.publish_absolute(ODOM, ros2.encode_odometry(STORE, (k, 0.0, 0.0), (0.1, 0.0), 1.7e9 + k))
        wait_for(lambda: any(m.stamp == 1.7e9 + 4 for m in got), 5.0, "odometry never came")
        assert not bridge.problems() and not robot.problems()


@pytest.mark.parametrize("robot_side,line", [
    (dict(reader_qos=ros2.DdsQos(durability="transient_local")),
     "a subscription on rt/r1/cmd_vel (geometry_msgs::msg::dds_::TwistStamped_) requests a DURABILITY this side "
     "cannot match (this side offers reliable, volatile, keep last 10)"),
    (dict(cmd_type=ros2.TWIST),
     "the robot subscribes to rt/r1/cmd_vel as geometry_msgs::msg::dds_::Twist_, this side as "
     "geometry_msgs::msg::dds_::TwistStamped_"),
])
def test_a_robot_the_bridge_cannot_match_is_told_in_one_line_at_once(robot_side, line):
    domain = free_domain()
    cmd_type = robot_side.pop("cmd_type", ros2.TWIST_STAMPED)
    robot_cmd = ros2.Topic("/r1/cmd_vel", cmd_type, "dds").key(STORE)
    with dds.DdsBus(domain) as bridge, dds.DdsBus(domain, **robot_side) as robot:
        robot.subscribe_absolute(robot_cmd, lambda key, payload, att: None)
        robot.publish_absolute(ODOM, ros2.encode_odometry(STORE, (0.0, 0.0, 0.0), (0.0, 0.0), time.time()))
        bridge.subscribe_absolute(ODOM, lambda key, payload, att: None)
        bridge.publish_absolute(CMD, ros2.encode_twist_stamped(STORE, 0.0, 0.0, time.time()))
        t0 = time.monotonic()
        told = bridge.wait_matched([CMD, ODOM], 20.0)
        assert told is not None and told.startswith(line) and "\n" not in told, told
        assert time.monotonic() - t0 < 10.0  # at once, not at the end of the wait


def test_a_robot_whose_topics_never_appear_is_named_after_the_bounded_wait():
    with dds.DdsBus(free_domain()) as bridge:
        bridge.subscribe_absolute(ODOM, lambda key, payload, att: None)
        bridge.publish_absolute(CMD, ros2.encode_twist_stamped(STORE, 0.0, 0.0, time.time()))
        t0 = time.monotonic()
        told = bridge.wait_matched([CMD, ODOM], 0.5)
        assert 0.5 <= time.monotonic() - t0 < 2.0
    assert told.startswith("no subscription of rt/r1/cmd_vel (geometry_msgs::msg::dds_::TwistStamped_); "
                           "no publisher of rt/r1/odom (nav_msgs::msg::dds_::Odometry_) on DDS domain "), told


def test_cyclone_itself_reads_the_loopback_config_as_loopback_only(tmp_path):
    """Config-level: Cyclone's own trace of the config every test and local run uses selects the
    loopback interface alone, its own address 127.0.0.1, multicast off, and discovery peers on
    127.0.0.1 only. (Cyclone binds its receiving sockets to any address; it sends on the
    selected interface only.)"""
    trace = tmp_path / "cyclone.log"
    config = ros2.LOOPBACK_CYCLONE_CONFIG.replace(
        "  </Domain>",
        f"<Tracing><Category>config,discovery</Category><OutputFile>{trace}</OutputFile></Tracing></Domain>")
    with dds.DdsBus(free_domain(), config) as bus:
        bus.publish_absolute(CMD, ros2.encode_twist_stamped(STORE, 0.0, 0.0, time.time()))
    lines = trace.read_text().splitlines()
    selected = [line.split("selected interfaces: ")[1] for line in lines if "selected interfaces: " in line]
    assert len(selected) == 1 and selected[0].startswith("lo ") and "," not in selected[0], selected
    assert [line.split("ownip: ")[1] for line in lines if "ownip: " in line] == ["udp/127.0.0.1"]
    assert any("Domain/General/AllowMulticast/#text: false {" in line for line in lines)
    peers = [line.split("add_peer_address: add ")[1] for line in lines if "add_peer_address: add " in line]
    assert peers and all(p.startswith("udp/127.0.0.1:") for p in peers), peers


# --- the done-when run: lab3 over DDS, in real time -----------------------------------------------


class Robots(Processes):
    """Fake DDS robots and their DDS bridges: `distrecon` verbs, each in its own process group."""

    def start(self, name: str, *argv: str) -> subprocess.Popen:
        return super().start(name, [sys.executable, "-m", "distrecon", *argv])


@pytest.mark.slow
@pytest.mark.realtime
@pytest.mark.parametrize("odom_reliability", ["reliable", "best_effort"])
def test_lab3_runs_to_its_end_in_real_time_with_dds_robots(odom_reliability, tmp_path):
    domain, run = str(free_domain()), f"dds-lab3-{os.getpid()}-{odom_reliability}"
    robots = Robots(tmp_path)
    # the first window whole (34 s) with reliable odometry; best effort the first 12 s: the reader's
    # match and the loop through it are what differ, not the windows (the suite's time on 2 cores)
    whole = odom_reliability == "reliable"
    try:
        with UpRun("lab3.toml", tmp_path / "run", "--without", "world", "--clock", "realtime", "--run", run,
                   "--no-report", "--duration", "34" if whole else "12") as up:
            hub = up.manifest()["hub"]
            for r in ("r1", "r2", "r3"):
                robots.start(f"fake-{r}", "fake-ros2-robot", str(LAB3), "--robot", r, "--style", "dds",
                             "--domain-id", domain, "--odom-reliability", odom_reliability,
                             "--log", str(tmp_path / f"truth-{r}.jsonl"))
                robots.start(f"bridge-{r}", "bridge", "ros2", str(LAB3), "--robot", r, "--style", "dds",
                             "--domain-id", domain, "--run", run, "--connect", hub)
            code, _, err = up.wait(180)
    finally:
        robots.stop()
    bridges = {r: robots.log(f"bridge-{r}") for r in ("r1", "r2", "r3")}
    assert code == 0, err[-3000:] + "".join(log[-1500:] for log in bridges.values())
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert expected_code(metrics) == 0 and metrics["safety_ok"] is True and metrics["run_complete"]
    if whole:
        assert metrics["windows_judged"] >= 1 and metrics["windows_satisfied"] == metrics["windows_judged"]
    for r, log in bridges.items():
        assert "the robot's topics matched on DDS domain" in log and "ERROR" not in log, log[-2000:]
        assert robots.procs[f"bridge-{r}"].returncode == 0
    moved = [json.loads(line) for line in (tmp_path / "truth-r1.jsonl").read_text().splitlines()[:-1]]
    assert max(abs(rec["cmd"][0]) for rec in moved) > 0.05  # commands reached the robot over DDS


@pytest.mark.parametrize("fake_flags,told", [
    (("--cmd-type", "twist"), "the robot subscribes to rt/r1/cmd_vel as geometry_msgs::msg::dds_::Twist_"),
    (("--cmd-durability", "transient_local"), "requests a DURABILITY this side cannot match"),
])
def test_a_robot_of_another_type_name_or_qos_fails_its_bridge_in_one_line(fake_flags, told, tmp_path):
    domain = str(free_domain())
    robots = Robots(tmp_path)
    try:
        robots.start("fake", "fake-ros2-robot", str(LAB3), "--robot", "r1", "--style", "dds", "--domain-id", domain,
                     *fake_flags)
        bridge = subprocess.run([sys.executable, "-m", "distrecon", "bridge", "ros2", str(LAB3), "--robot", "r1",
                                 "--style", "dds", "--domain-id", domain, "--epoch", f"{time.time():.3f}",
                                 "--robot-wait", "30"], capture_output=True, text=True, timeout=60)
    finally:
        robots.stop()
    errors = [line for line in bridge.stderr.splitlines() if line.startswith("distrecon: ")]
    assert bridge.returncode == 1 and len(errors) == 1 and told in errors[0], bridge.stderr[-2000:]
    assert errors[0].startswith("distrecon: bridge r1: ")


def test_the_round_trip_bench_answers_every_command_on_both_styles():
    """`bench ros2` runs (its numbers are a benchmark's, not judged here): every command of
    each style comes back as an odometry from the echo robot process."""
    from distrecon.bridges.ros2 import roundtrip

    result = roundtrip.measure(str(LAB3), seconds=1.0, period=0.02, rounds=1)
    assert [c["style"] for c in result["rounds"]] == list(roundtrip.STYLES)
    assert all(c["answered"] == c["commands"] >= 10 for c in result["rounds"]), result


# --- against Fast DDS (eProsima's stack, ROS 2's default RMW): tests/fastdds/fastdds_robot.cpp ----


def bridge_against(robot_argv: list[str], domain: int, *flags: str) -> subprocess.CompletedProcess:
    """A DDS bridge in front of a robot process, for a run long over: it exits 1 after its robot's
    topics matched (or in one line naming why they did not)."""
    robot = subprocess.Popen(robot_argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        return subprocess.run([sys.executable, "-m", "distrecon", "bridge", "ros2", str(LAB3), "--robot", "r1",
                               "--style", "dds", "--domain-id", str(domain), "--robot-wait", "30",
                               "--epoch", f"{time.time() - 100:.3f}", "--duration", "1", *flags],
                              capture_output=True, text=True, timeout=60)
    finally:
        os.killpg(robot.pid, signal.SIGTERM)
        robot.wait(10)


@pytest.mark.parametrize("qos", ["reliable", "best_effort"])
def test_the_bridge_matches_a_fast_dds_robot_publishing_reliable_or_best_effort(qos):
    domain = free_domain()
    flags = ["--best-effort"] if qos == "best_effort" else []
    done = bridge_against([str(fastdds_robot()), str(domain), "r1", *flags], domain)
    assert f"the robot's topics matched on DDS domain {domain}" in done.stderr, done.stderr[-2000:]


def test_a_fast_dds_robot_of_another_type_name_fails_its_bridge_in_one_line():
    domain = free_domain()
    done = bridge_against([str(fastdds_robot()), str(domain), "r1", "--twist"], domain)
    errors = [line for line in done.stderr.splitlines() if line.startswith("distrecon: ")]
    assert done.returncode == 1 and errors == [
        "distrecon: bridge r1: the robot subscribes to rt/r1/cmd_vel as geometry_msgs::msg::dds_::Twist_, this side "
        "as geometry_msgs::msg::dds_::TwistStamped_ (DDS matches no other type: --cmd-type, or the robot's message "
        "type)"], done.stderr[-2000:]
    done = bridge_against([str(fastdds_robot()), str(domain), "r1", "--twist"], domain, "--cmd-type", "twist")
    assert f"the robot's topics matched on DDS domain {domain}" in done.stderr, done.stderr[-2000:]


def test_a_bridge_whose_robot_dies_says_so_once_and_counts_it(tmp_path):
    """SIGKILL the DDS robot mid-run: its endpoints go away when its lease ends (1 s here, in
    the robot's loopback config: Cyclone's default is 10 s), and the bridge logs one WARNING per
    topic naming it and the time, counted as robot_lost."""
    domain = str(free_domain())
    config = tmp_path / "short-lease.xml"
    config.write_text(ros2.LOOPBACK_CYCLONE_CONFIG.replace(
        "<Discovery>", "<Discovery>\n      <LeaseDuration>1s</LeaseDuration>"))
    robots = Robots(tmp_path)
    try:
        fake = robots.start("fake", "fake-ros2-robot", str(LAB3), "--robot", "r1", "--style", "dds", "--domain-id",
                            domain, "--dds-config", str(config))
        robots.start("bridge", "bridge", "ros2", str(LAB3), "--robot", "r1", "--style", "dds", "--domain-id", domain,
                     "--epoch", f"{time.time():.3f}", "--duration", "60", "--robot-wait", "30")
        wait_for(lambda: "first tick" in robots.log("bridge"), 40.0, "the bridge never started its run")
        os.kill(fake.pid, signal.SIGKILL)
        fake.wait(10)
        went = "the robot's cmd_vel subscription of /r1/cmd_vel and publisher of /r1/odom went away at run time"
        wait_for(lambda: went in robots.log("bridge"), 20.0,
                 "the bridge never noticed its robot died: " + robots.log("bridge")[-2000:])
        assert robots.procs["bridge"].poll() is None  # a lost robot is told, not the bridge's end
    finally:
        robots.stop()
    lost = [line for line in robots.log("bridge").splitlines() if "went away" in line]
    assert len(lost) == 1 and " WARNING " in lost[0] and " UTC): is the robot up?" in lost[0], lost


def test_a_bridge_interrupted_while_waiting_for_its_robot_exits_130(tmp_path):
    robots = Robots(tmp_path)
    try:
        bridge = robots.start("bridge", "bridge", "ros2", str(LAB3), "--robot", "r1", "--style", "dds",
                              "--domain-id", str(free_domain()), "--epoch", f"{time.time():.3f}", "--robot-wait", "60")
        wait_for(lambda: "waiting up to 60 s for the robot's topics" in robots.log("bridge"), 30.0,
                 "the bridge never waited for its robot: " + robots.log("bridge")[-2000:])
        os.kill(bridge.pid, signal.SIGINT)
        code = bridge.wait(20)
    finally:
        robots.stop()
    assert code == 130, robots.log("bridge")[-2000:]
