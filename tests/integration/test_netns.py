"""A run over a real network stack: the base station and each robot in its own Linux network
namespace, joined by veth links to a bridge namespace, the deployment of deploy/README.md
(router, TLS, credentials, access control) on top, ROS 2 bridges in front of fake ROS 2 robots.

One robot is cut off (its link down), another loses a share of its packets at random (iptables
`statistic` match) for the whole run. The run must stay safe, the cut-off robot must stop on its
bridge's watchdog within cmd_timeout, and it must rejoin when its link returns.

Only addresses inside the namespaces created here are used (10.77.0.0/24, and loopback inside
each namespace); the test never sends to them from the host: it watches the files the
processes write. Everything is removed afterwards, also when the test fails. Needs root,
`ip` and `iptables` (.ci/run installs it); skipped, with the reason, where namespaces cannot be made.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from runtime_helpers import WORLDS, Processes

from distrecon.world.load import load_world

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
WORLD = WORLDS / "lab3.toml"
DURATION = 32.0  # s of run time
SUBNET = "10.77.0"
BASE_IP = f"{SUBNET}.1"
ROS_PORT = 7448  # each robot's own ROS 2 Zenoh network, on loopback inside its namespace
DROP_SHARE = 0.2  # of the packets to and from the lossy robot
CUT_FOR = 5.0  # s the cut-off robot's link is down


def sh(*argv: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, check=check)


class Namespaces:
    """A bridge namespace and one namespace per host, each host's eth0 a veth into the bridge."""

    def __init__(self, hosts: dict[str, str]):
        tag = secrets.token_hex(3)
        self.bridge = f"dr{tag}-br"
        self.ns = {h: f"dr{tag}-{h}" for h in hosts}
        self.created: list[str] = []
        self.addresses = hosts

    def __enter__(self) -> "Namespaces":
        try:
            for name in [self.bridge, *self.ns.values()]:
                sh("ip", "netns", "add", name)
                self.created.append(name)
            sh("ip", "-n", self.bridge, "link", "add", "br0", "type", "bridge")
            sh("ip", "-n", self.bridge, "link", "set", "br0", "up")
            for host, ns in self.ns.items():
                sh("ip", "-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", host, "netns", self.bridge)
                sh("ip", "-n", self.bridge, "link", "set", host, "master", "br0", "up")
                sh("ip", "-n", ns, "addr", "add", f"{self.addresses[host]}/24", "dev", "eth0")
                sh("ip", "-n", ns, "link", "set", "eth0", "up")
                sh("ip", "-n", ns, "link", "set", "lo", "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        for name in reversed(self.created):
            sh("ip", "netns", "del", name, check=False)  # takes its veth ends with it
        self.created.clear()

    def exec(self, host: str, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *argv]

    def run(self, host: str, *argv: str) -> subprocess.CompletedProcess:
        return sh(*self.exec(host, *argv))


def can_make_namespaces() -> str | None:
    """None if this machine can run the test, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    for tool in ("ip", "iptables", "openssl"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (.ci/run installs iptables from Debian's packages)"
    probe = f"dr{secrets.token_hex(3)}-probe"
    made = sh("ip", "netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.strip()}"
    try:
        rule = sh("ip", "netns", "exec", probe, "iptables", "-A", "INPUT", "-m", "statistic", "--mode", "random",
                  "--probability", "0.5", "-j", "DROP", check=False)
        if rule.returncode != 0:
            return f"iptables statistic match unavailable: {rule.stderr.strip()}"
    finally:
        sh("ip", "netns", "del", probe, check=False)
    return None


def truth(path: Path) -> list[dict]:
    """A fake robot's ground truth, one record per integration step: t (UNIX s), pose, cmd."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:  # the line being written
            pass
    return out


def wait_until(what: str, predicate, timeout: float, procs: Processes):
    """Poll files written by the processes, with a deadline (the test may not talk to them)."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        dead = {n: p.returncode for n, p in procs.procs.items() if p.poll() is not None and p.returncode != 0}
        assert not dead, f"while waiting for {what}: processes died {dead}"
        assert time.monotonic() < deadline, f"{what}: not within {timeout} s"
        time.sleep(0.05)  # polling files with a deadline


def moving_after(records, t0):
    return next((r["t"] for r in records if r["t"] > t0 and abs(r["cmd"][0]) + abs(r["cmd"][1]) > 1e-6), None)


def stopped_after(records, t0):
    return next((r["t"] for r in records if r["t"] > t0 and r["cmd"] == [0.0, 0.0]), None)


@pytest.fixture(scope="module")
def network_reason():
    return can_make_namespaces()


def test_a_robot_cut_off_stops_on_its_watchdog_and_rejoins(network_reason, tmp_path):
    if network_reason:
        pytest.skip(network_reason)
    world = load_world(WORLD)
    robots = world.ids
    cut, lossy = robots[1], robots[2]
    hosts = {"base": BASE_IP, **{r: f"{SUBNET}.{10 + k}" for k, r in enumerate(robots)}}
    certs, deploy, logs = tmp_path / "certs", tmp_path / "deploy", tmp_path / "logs"
    logs.mkdir()
    repo = Path(__file__).resolve().parents[2]
    sh("bash", str(repo / "deploy" / "make-certs.sh"), str(certs), BASE_IP)
    endpoint = f"tls/{BASE_IP}:7447"
    sh(sys.executable, "-m", "distrecon", "deploy", str(WORLD), "--out", str(deploy), "--router", endpoint,
       "--tls-ca", str(certs / "ca.pem"), "--tls-cert", str(certs / "router.pem"),
       "--tls-key", str(certs / "router.key"), "--run", "netns")
    py = [sys.executable, "-m", "distrecon"]
    procs = Processes(logs)
    with Namespaces(hosts) as net:
        try:
            net.run(lossy, "iptables", "-A", "INPUT", "-i", "eth0", "-m", "statistic", "--mode", "random",
                    "--probability", str(DROP_SHARE), "-j", "DROP")
            net.run(lossy, "iptables", "-A", "OUTPUT", "-o", "eth0", "-m", "statistic", "--mode", "random",
                    "--probability", str(DROP_SHARE), "-j", "DROP")
            up = procs.start("up", net.exec("base", *py, "up", str(WORLD), "--router", "--zenoh-config-dir",
                                            str(deploy / "base"), "--without", "world", "--clock", "realtime",
                                            "--run", "netns", "--duration", str(DURATION), "-q", "--no-report",
                                            "--out", str(tmp_path / "run")))
            for r in robots:
                procs.start(f"fake-{r}", net.exec(r, *py, "fake-ros2-robot", str(WORLD), "--robot", r, "--run", "ros",
                                                  "--listen", f"tcp/127.0.0.1:{ROS_PORT}",
                                                  "--log", str(logs / f"truth-{r}.jsonl")))
                procs.start(f"bridge-{r}", net.exec(r, *py, "bridge", "ros2", str(WORLD), "--robot", r,
                                                    "--run", "netns", "--duration", str(DURATION),
                                                    "--zenoh-config", str(deploy / f"robot-{r}" / f"bridge-{r}.json5"),
                                                    "--ros-connect", f"tcp/127.0.0.1:{ROS_PORT}"))
            started = time.time()
            for r in robots:  # commands reach every robot through the router
                wait_until(f"{r} commanded", lambda r=r: moving_after(truth(logs / f"truth-{r}.jsonl"), started),
                           90, procs)

            t_cut = time.time()
            net.run(cut, "ip", "link", "set", "eth0", "down")
            t_stop = wait_until(f"{cut} stopped", lambda: stopped_after(truth(logs / f"truth-{cut}.jsonl"), t_cut),
                                5, procs)
            # stays stopped while cut off
            wait_until("the cut to last", lambda: time.time() > t_cut + CUT_FOR, CUT_FOR + 1, procs)
            t_back = time.time()
            assert moving_after(truth(logs / f"truth-{cut}.jsonl"), t_stop + 0.05) is None, \
                f"{cut} moved while cut off"
            net.run(cut, "ip", "link", "set", "eth0", "up")
            t_rejoin = wait_until(f"{cut} commanded again",
                                  lambda: moving_after(truth(logs / f"truth-{cut}.jsonl"), t_back), 20, procs)

            up.wait(DURATION + 60)
            assert up.returncode == 0, procs.log("up")[-3000:]
            counters = net.run(lossy, "iptables", "-nvx", "-L", "INPUT").stdout.splitlines()
            dropped_in = int(next(line for line in counters if "statistic" in line).split()[0])
        finally:
            procs.stop()

    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    # the cut robot's link is clean but for the cut: its bridge's watchdog fires once, at the cut
    watchdog = [line for line in procs.log(f"bridge-{cut}").splitlines() if "watchdog: robot" in line]
    assert len(watchdog) == 1, watchdog
    stop_after_last_cmd = float(watchdog[0].split("command ")[1].split(" s")[0])
    # safety on the ground truth: every pair, sampled on the lossy robot's clock ticks
    tracks = {r: truth(logs / f"truth-{r}.jsonl") for r in robots}
    times = np.array([rec["t"] for rec in tracks[robots[0]]])
    positions = {}
    for r in robots:
        t = np.array([rec["t"] for rec in tracks[r]])
        xy = np.array([rec["pose"][:2] for rec in tracks[r]])
        positions[r] = np.stack([np.interp(times, t, xy[:, 0]), np.interp(times, t, xy[:, 1])], axis=1)
    min_gap = min(float(np.min(np.linalg.norm(positions[a] - positions[b], axis=1)))
                  for i, a in enumerate(robots) for b in robots[i + 1:])
    report = {"stop_after_cut_s": t_stop - t_cut, "stop_after_last_command_s": stop_after_last_cmd,
              "rejoin_after_link_up_s": t_rejoin - t_back, "min_true_gap_m": min_gap,
              "drop_share": DROP_SHARE, "lossy_packets_dropped_in": dropped_in,
              "stale_state_ticks": metrics["stale_state_ticks"], "trace_min_pair_distance_m": metrics["min_pair_distance"],
              "bridges": {k: v for k, v in metrics["nodes"].items() if k.startswith("bridge/")}}
    print(json.dumps(report, default=str))
    timeout = world.runtime.cmd_timeout
    # on the robot's ground truth: stopped within cmd_timeout of the last command it got (which
    # came at most one control period before the cut), to within the fake robot's 20 ms steps
    assert t_stop - t_cut <= timeout + world.control.dt + 0.05
    assert stop_after_last_cmd <= timeout + 0.02, watchdog  # the bridge's own account agrees
    assert t_rejoin - t_back < 10.0
    assert min_gap >= world.safety.radius, f"robots came {min_gap:.3f} m close (R_s {world.safety.radius} m)"
    assert metrics["run_complete"] and metrics["safety_ok"]
    assert dropped_in > 0  # the lossy robot did lose packets
