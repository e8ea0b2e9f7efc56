"""`up --live PORT`: a Foxglove WebSocket client on 127.0.0.1 watches a real run (every process
over Zenoh) and receives its 3D scene and the coordinator's status while it goes."""

import json
import time

import pytest

from runtime_helpers import FoxgloveClient, UpRun

from distrecon.transport.zenoh_bus import free_port

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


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
