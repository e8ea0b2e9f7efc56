"""Starting `distrecon up` in tests, reaching its run over Zenoh, and cleaning up after it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from distrecon.protocol import keys, schemas
from distrecon.protocol.trace import open_trace
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus

ROOT = Path(__file__).parent.parent
WORLDS = ROOT / "worlds"


class UpRun:
    """A `distrecon up` subprocess. Use as a context manager: on exit, whatever is still
    running of it (up itself and the children it listed) is killed by PID."""

    def __init__(self, world: str, out: Path, *args: str):
        self.out = out
        self.argv = [sys.executable, "-m", "distrecon", "up", str(WORLDS / world), "--out", str(out), "-q", *args]
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> "UpRun":
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        return self

    def manifest(self, timeout: float = 60.0) -> dict:
        """processes.json, once up has written it."""
        path = self.out / "processes.json"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if path.exists():
                try:
                    return json.loads(path.read_text())
                except json.JSONDecodeError:
                    pass  # being written
            if self.proc.poll() is not None:
                raise AssertionError(f"up exited early: {self.proc.returncode}\n{self.proc.stderr.read()}")
            time.sleep(0.05)  # polling a file with a deadline
        raise AssertionError("up wrote no processes.json")

    def wait(self, timeout: float = 300.0) -> tuple[int, str, str]:
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out, err

    def pids(self) -> dict[str, int]:
        path = self.out / "processes.json"
        return json.loads(path.read_text())["processes"] if path.exists() else {}

    def __exit__(self, *exc) -> None:
        for pid in [self.proc.pid, *self.pids().values()]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if self.proc.poll() is None:
            self.proc.wait(timeout=10)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purposes
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def run_bus(manifest: dict) -> ZenohBus:
    """A peer session joined to a running `up`'s hub, on that run's keys (unpacking the
    channel's batches as the run's processes do)."""
    return ZenohBus(SessionOptions(connect=(manifest["hub"],), batch=manifest.get("batch", False)), manifest["run"])


def wait_for_sim_time(bus: ZenohBus, sim_time: float, timeout: float = 60.0) -> float:
    """Block until a coord/status with a stamp >= sim_time arrives; returns that stamp."""
    reached = threading.Event()
    latest = [0.0]
    decoder = schemas.Decoder(())

    def on_status(key, payload):
        try:
            msg = decoder.decode(payload, schemas.COORD_STATUS)
        except schemas.Rejected:
            return
        latest[0] = max(latest[0], msg["header"]["stamp"])
        if latest[0] >= sim_time:
            reached.set()

    bus.subscribe(keys.status(), on_status)
    assert reached.wait(timeout), f"the run did not reach t = {sim_time} s (at {latest[0]})"
    return latest[0]


def expected_code(metrics: dict) -> int:
    """The exit code `run` and `up` must give a finished run: 0 complete, safe, every judged
    window satisfied and (realtime) real time kept, else 3 (analysis.metrics.outcome)."""
    kept = (metrics["run_complete"] and metrics["safety_ok"] is not False
            and metrics["windows_satisfied"] == metrics["windows_judged"]
            and (metrics.get("loop") or {}).get("kept_real_time", True))
    return 0 if kept else 3


class FoxgloveClient:
    """A Foxglove WebSocket client (the `websockets` library) on 127.0.0.1: it reads the
    advertised channels, subscribes to one and reads its message data frames."""

    def __init__(self, port: int, deadline: float):
        from contextlib import ExitStack

        from websockets.sync.client import connect

        self.deadline = deadline
        self._stack = ExitStack()
        while True:  # the server may still be starting
            try:
                self.ws = self._stack.enter_context(connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                                            open_timeout=5))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)  # polling a port that is not open yet, with a deadline
        self.channels: dict[str, dict] = {}

    def _next(self):
        return self.ws.recv(timeout=max(0.01, self.deadline - time.monotonic()))

    def channel(self, topic: str) -> dict:
        """The advertised channel of `topic`, once the server has advertised it."""
        while topic not in self.channels:
            frame = self._next()
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    self.channels.update({c["topic"]: c for c in msg["channels"]})
        return self.channels[topic]

    def subscribe(self, channel: dict, sub_id: int = 1) -> None:
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": channel["id"]}]}))

    def messages(self, sub_id: int, count: int) -> list[tuple[int, bytes]]:
        """`count` message data frames of subscription `sub_id`: (log time ns, payload)."""
        import struct

        got = []
        while len(got) < count:
            frame = self._next()
            if isinstance(frame, bytes) and frame[:1] == b"\x01":
                sub, log_ns = struct.unpack("<IQ", frame[1:13])
                if sub == sub_id:
                    got.append((log_ns, frame[13:]))
        return got

    def close(self) -> None:
        self._stack.close()


def same(a, b, tol=1e-9) -> bool:
    """Equal, numbers to within tol (the parity of lockstep `up` and `run`: positions equal to 1e-9)."""
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and abs(a - b) <= tol
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k], tol) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y, tol) for x, y in zip(a, b))
    return a == b


class Processes:
    """Processes started here, each in its own process group; stopped by PID at the end."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "wb")
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        log.close()
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def stop(self) -> None:
        for sig, grace in ((signal.SIGINT, 8.0), (signal.SIGKILL, 5.0)):
            running = [p for p in self.procs.values() if p.poll() is None]
            for p in running:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            for p in running:
                try:
                    p.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass


# patrol5 without its channel process (shards need runtime.aux = "direct") and with holds released
# by dwell time: in a direct run the mesh is the real one, so data exchange (and a release by it)
# depends on when beacons arrive, not on the tick; every control message is then deterministic
DIRECT = ("--engine", "kinematic", "--set", "runtime.aux=direct", "--set", "reconnection.hold.release=dwell")
SHORT = ("--duration", "34")  # the first window whole and the second's first triggers
CONTROL = ("state", "cmd", "nominal", "status", "schedule", "shard_status", "plan")


def control_messages(path):
    """{topic: {seq: message}} of the control loop's messages, QP times left out."""
    out: dict = {}
    for topic, msg in open_trace(path).records():
        if keys.kind(topic)[0] not in CONTROL or topic.startswith(keys.AUX + "/"):  # run's deliveries
            continue
        msg = dict(msg)
        if "qp" in msg:
            msg["qp"] = {k: v for k, v in msg["qp"].items() if not k.endswith("_ms")}
        out.setdefault(topic, {})[msg["header"]["seq"]] = msg
    return out


def assert_same_messages(a: dict, b: dict) -> None:
    """Two {topic: {seq: message}} (`control_messages`) hold the same messages, numbers to 1e-9
    (`same`); a difference names its topic, tick and fields."""
    assert sorted(a) == sorted(b), sorted(set(a) ^ set(b))
    for topic in a:
        assert sorted(a[topic]) == sorted(b[topic]), topic
        for seq, msg in a[topic].items():
            other = b[topic][seq]
            assert same(msg, other), (topic, seq, {k: (v, other.get(k)) for k, v in msg.items()
                                                   if not same(v, other.get(k))})
