"""The live view's relay: both names of the Foxglove WebSocket subprotocol are served, any
other is refused at the handshake (a MemoryBus run; the viewers are `websockets` clients on
127.0.0.1; the official Node client is tested against `up --live` in test_live.py)."""

import json

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from distrecon import load_world
from distrecon.launch.live import SUBPROTOCOLS, LiveView
from distrecon.transport.bus import MemoryBus, MemoryHub
from distrecon.world.shipped import world_path


def test_a_viewer_offering_either_name_is_served_and_any_other_is_refused():
    world = load_world(world_path("patrol5"))
    with LiveView(world, MemoryBus(MemoryHub()), port=0) as live:
        with pytest.raises(InvalidStatus) as refused:
            connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.websocket.v2"], open_timeout=5)
        assert refused.value.response.status_code == 400
        for name in ("foxglove.websocket.v1", "foxglove.sdk.v1"):
            with connect(f"ws://127.0.0.1:{live.port}", subprotocols=[name], open_timeout=5) as ws:
                assert ws.subprotocol == name
                info = json.loads(ws.recv(timeout=10))
                assert info["op"] == "serverInfo" and info["name"] == "distrecon patrol5"
                advertised = json.loads(ws.recv(timeout=10))
                assert advertised["op"] == "advertise"
                assert "/foxglove/scene" in {c["topic"] for c in advertised["channels"]}
        # a client offering both (as the Foxglove app does) gets the SDK's own name
        with connect(f"ws://127.0.0.1:{live.port}", subprotocols=list(reversed(SUBPROTOCOLS)), open_timeout=5) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
    assert live.counters["viewers.foxglove.websocket.v1"] == 1 and live.counters["viewers.foxglove.sdk.v1"] == 2
