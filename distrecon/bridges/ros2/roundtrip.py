"""`distrecon bench ros2`: the round trip between a bridge and its robot, command published ->
odometry back, on each ROS 2 style, measured in the same run (the styles' rounds interleaved).

The robot is `fake-ros2-robot --echo` in its own process, which answers every command at once
with an odometry carrying it (twist = the command); this process is the bridge's side: the
bridge's own CmdVel publishes a TwistStamped whose linear.x is unique to the command, and the
first odometry whose twist carries it closes the round trip. Both styles go the same way through
the codec (rosbags CDR) and the bridge's ros_bus interface: rmw_zenoh over a Zenoh session on
tcp/127.0.0.1 (multicast scouting off), dds over Cyclone DDS on the loopback-only config in a
domain no one on this host uses. Results in ms (p50, p90, p99, max, mean) and the commands whose
answer never came within ANSWER_TIMEOUT.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import threading
import time
from contextlib import ExitStack

import numpy as np

from distrecon.bridges.ros2 import codec as ros2
from distrecon.bridges.ros2.bridge import CmdVel
from distrecon.stats import p50_p99_ms
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus, free_port

log = logging.getLogger(__name__)

STYLES = ("rmw_zenoh", "dds")
ANSWER_TIMEOUT = 2.0  # s: a command not answered by then is counted lost
MATCH_TIMEOUT = 30.0  # s for the robot process to start and its topics to meet ours
V_STEP = 1e-4  # m/s: command k is v = (k + 1) V_STEP, exact through CDR's float64


def _one(world_path: str, style: str, count: int, period: float) -> tuple[dict, list[float]]:
    """One style's round trips: `count` commands `period` s apart against a fresh echo robot.
    Returns the round's JSON cell (ms) and its round trips (s)."""
    store = ros2.typestore()
    answered: dict[float, float] = {}  # v -> monotonic time its odometry came back
    lock = threading.Lock()

    def on_odom(key, payload, attachment):
        now = time.monotonic()
        try:
            v = ros2.decode_odometry(store, payload).twist  # world-frame twist of the odometry frame's start
        except Exception:  # noqa: BLE001 - not ours to judge here
            return
        speed = round((v[0] ** 2 + v[1] ** 2) ** 0.5 / V_STEP)
        with lock:
            answered.setdefault(speed, now)

    with ExitStack() as stack:
        argv = [sys.executable, "-m", "distrecon", "fake-ros2-robot", world_path, "--robot", "r1", "--style", style,
                "--echo"]
        if style == "dds":
            from distrecon.bridges.ros2.dds import DdsBus, free_domain

            domain = free_domain()
            bus = stack.enter_context(DdsBus(domain))
            argv += ["--domain-id", str(domain)]
        else:
            domain, port = 0, free_port()
            bus = stack.enter_context(ZenohBus(SessionOptions(listen=(f"tcp/127.0.0.1:{port}",)), "bench", block=False))
            argv += ["--connect", f"tcp/127.0.0.1:{port}", "--run", "bench"]
        cmd = CmdVel(bus, "r1", "r1", style=style, domain=domain)
        odom = ros2.Topic(ros2.topic_name("r1", "odom"), ros2.ODOMETRY, style, domain)
        bus.subscribe_absolute(odom.key(store), on_odom)
        robot = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
        stack.callback(_stop, robot)
        deadline = time.monotonic() + MATCH_TIMEOUT
        probe = count + 1  # a speed no measured command has: its echo says the robot hears us
        while probe not in answered:  # (a robot at rest reports speed 0 before it has heard anything:
            # with DDS its odometry can match us before our commands match it)
            if time.monotonic() > deadline or robot.poll() is not None:
                raise RuntimeError(f"bench ros2: the {style} echo robot did not answer within {MATCH_TIMEOUT:g} s")
            cmd.send(probe * V_STEP, 0.0)
            time.sleep(0.05)  # a probe stream until the first answer
        sent: dict[int, float] = {}
        for k in range(1, count + 1):
            sent[k] = time.monotonic()
            cmd.send(k * V_STEP, 0.0)
            time.sleep(period)  # a command stream at 1 / period Hz
        end = time.monotonic() + ANSWER_TIMEOUT
        while time.monotonic() < end and not all(k in answered for k in sent):
            time.sleep(0.01)  # the last answers, with a deadline
    rtt = [answered[k] - t for k, t in sent.items() if k in answered]
    out = {"style": style, "commands": count, "answered": len(rtt), "lost": count - len(rtt)}
    if rtt:
        out.update(p50_p99_ms(rtt), p90_ms=float(np.percentile(rtt, 90)) * 1e3, max_ms=max(rtt) * 1e3,
                   mean_ms=float(np.mean(rtt)) * 1e3)
    return out, rtt


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def measure(world_path: str, seconds: float = 10.0, period: float = 0.02, rounds: int = 2,
            styles: tuple[str, ...] = STYLES) -> dict:
    """The round trips of each style, `rounds` rounds interleaved (A B A B), each round
    seconds / (rounds * len(styles)) s of commands `period` s apart. Returns the JSON: per
    round, and per style over all its rounds' round trips (`by_style`), in ms."""
    count = max(10, int(seconds / (rounds * len(styles)) / period))
    per_round = []
    samples: dict[str, list[float]] = {style: [] for style in styles}  # s, every round's
    for r in range(rounds):
        for style in styles:
            cell, rtt = _one(world_path, style, count, period)
            samples[style] += rtt
            cell["round"] = r
            log.info("bench ros2: %s round %d: p50 %.3f ms, p99 %.3f ms, %d lost", style, r, cell.get("p50_ms", -1),
                     cell.get("p99_ms", -1), cell["lost"])
            per_round.append(cell)
    pooled = {}
    for style in styles:
        cells = [c for c in per_round if c["style"] == style and "p50_ms" in c]
        pooled[style] = {"p50_ms": p50_p99_ms(samples[style])["p50_ms"] if samples[style] else None,
                         "worst_p99_ms": max((c["p99_ms"] for c in cells), default=None),
                         "lost": sum(c["lost"] for c in per_round if c["style"] == style)}
    return {"what": "command published -> odometry back, bridge side to an echo robot process, loopback",
            "period_s": period, "commands_per_round": count, "rounds": per_round, "by_style": pooled}
