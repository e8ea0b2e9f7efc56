"""`up --live PORT`: a Foxglove WebSocket client on 127.0.0.1 watches a real run (every process
over Zenoh) and receives its 3D scene and the coordinator's status while it goes: one offering
the subprotocol `foxglove.sdk.v1` (the Foxglove app's; the `websockets` library here), and the
official client library `@foxglove/ws-protocol` (npm), which offers `foxglove.websocket.v1` only
(the SDK's own server answered it HTTP 400)."""

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from runtime_helpers import FoxgloveClient, UpRun, alive, run_bus, wait_for_sim_time

from distrecon.transport.zenoh_bus import free_port

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

WS_PROTOCOL = ("@foxglove/ws-protocol@0.8.0", "ws@8")  # the client library, and the WebSocket it runs on in Node
CLIENT_JS = Path(__file__).resolve().parents[1] / "js" / "ws_protocol_client.cjs"


def ws_protocol_modules() -> Path:
    """node_modules holding WS_PROTOCOL, installed once into the user's cache by npm (from the
    registry); skips only when node or npm is not on this machine."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are needed to run the @foxglove/ws-protocol client")
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "distrecon-tests"
    home = cache / ("npm-" + "-".join(p.replace("/", "_").replace("@", "") for p in WS_PROTOCOL))
    if not (home / "node_modules" / "@foxglove" / "ws-protocol" / "package.json").exists():
        cache.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=cache))  # installed aside, then moved in whole: no half install
        proc = subprocess.run(["npm", "install", "--prefix", str(staging), "--no-audit", "--no-fund",
                               "--loglevel=error", *WS_PROTOCOL], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"npm install {' '.join(WS_PROTOCOL)} failed:\n{proc.stderr[-2000:]}"
        try:
            staging.rename(home)
        except OSError:  # another worker got there first
            shutil.rmtree(staging, ignore_errors=True)
    return home / "node_modules"


def test_a_loopback_client_watches_a_realtime_run_through_up_live(tmp_path):
    port = free_port()
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--duration", "8",
               "--no-report", "--live", str(port)) as up:
        up.manifest()
        client = FoxgloveClient(port, time.monotonic() + 60)
        try:
            scene = client.channel("/foxglove/scene")
            status = client.channel("/coord/status")
            assert scene["schemaName"] == "foxglove.SceneUpdate"
            client.subscribe(scene, 1)
            client.subscribe(status, 2)
            scenes = client.messages(1, 3)
            statuses = client.messages(2, 1)
        finally:
            client.close()
        code, _, err = up.wait(timeout=120)
    assert code == 0, err
    assert all(len(payload) > 100 for _, payload in scenes)
    assert json.loads(statuses[0][1])["schema"].startswith("distrecon.CoordStatus")
    t = [ns for ns, _ in scenes]
    assert t == sorted(t) and abs(t[0] / 1e9 - time.time()) < 120  # anchored to the run's real start


def test_the_official_ws_protocol_client_watches_a_realtime_run(tmp_path):
    """@foxglove/ws-protocol's FoxgloveClient, in Node, offering foxglove.websocket.v1: the
    handshake succeeds with that name, serverInfo and the run's channels are advertised, and a
    subscribed channel's message arrives, all over 127.0.0.1."""
    modules = ws_protocol_modules()
    port = free_port()
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--duration", "6",
               "--no-report", "--live", str(port)) as up:
        up.manifest()
        node = subprocess.run(["node", str(CLIENT_JS), str(port), "/coord/status", "60"], capture_output=True,
                              text=True, timeout=120, env=dict(os.environ, NODE_PATH=str(modules)))
        code, _, err = up.wait(timeout=120)
    assert node.returncode == 0, node.stdout + node.stderr
    seen = json.loads(node.stdout.splitlines()[-1])
    assert seen["offered"] == seen["subprotocol"] == "foxglove.websocket.v1"
    assert seen["serverInfo"]["name"] == "distrecon patrol5"
    topics = {c["topic"]: c for c in seen["channels"]}
    assert topics["/foxglove/scene"]["schemaName"] == "foxglove.SceneUpdate" and "/coord/status" in topics
    status = json.loads(seen["message"]["text"])
    assert status["schema"].startswith("distrecon.CoordStatus")
    assert abs(int(seen["message"]["timestamp_ns"]) / 1e9 - time.time()) < 120  # the run's real time
    assert code == 0, err



@contextlib.contextmanager
def stalled_viewer(port: int, deadline: float):
    """A viewer on 127.0.0.1 that subscribes to every advertised channel, then never reads again
    (not even the close frame): a receive buffer of 4 KiB, so the relay's sends to it fill up.
    Its socket is closed on exit."""
    from websockets.sync.client import connect

    while True:  # the server may still be starting
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"], max_size=None,
                         open_timeout=5)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)  # polling a port that is not open yet, with a deadline
    with ws:
        try:
            ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            while True:
                msg = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
                if msg.get("op") == "advertise" and any(c["topic"] == "/coord/status" for c in msg["channels"]):
                    break
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c["id"], "channelId": c["id"]}
                                                                      for c in msg["channels"]]}))
            yield ws
        finally:
            ws.close_socket()  # no close handshake: it never reads


def test_ctrl_c_stops_the_robots_at_once_with_a_viewer_that_stopped_reading(tmp_path):
    """SIGINT to up while a live viewer has stopped reading: the processes are stopped first, so
    the world records no state long after the interrupt (it went on 10 s, the relay waiting for the
    viewer's close handshake before up stopped anyone), and up exits 130 with no process left.
    The fact checked is simulated time (realtime clock): the trace ends within a few seconds of
    the interrupt's, not the 10 s of websockets' default close timeout."""
    port = free_port()
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--duration", "40",
               "--no-report", "--live", str(port)) as up:
        manifest = up.manifest()
        with stalled_viewer(port, time.monotonic() + 60):
            with run_bus(manifest) as bus:
                at_sigint = wait_for_sim_time(bus, 3.0)
                os.kill(up.proc.pid, signal.SIGINT)
            code, _, err = up.wait(timeout=120)
            assert code == 130, err
            assert not [name for name, pid in manifest["processes"].items() if alive(pid)]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["run"]["stopped_by"] == "interrupt"
    assert metrics["run"]["wall_s"] > 2.0  # ready to the interrupt: known, not null (it was)
    assert metrics["duration_s"] < at_sigint + 5.0, (metrics["duration_s"], at_sigint, err[-2000:])
