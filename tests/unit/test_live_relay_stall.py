"""The live view's relay never waits on a viewer that stopped reading: its frame waits at most
VIEWER_SEND_TIMEOUT s for the viewer's socket, then that viewer is disconnected and counted
(`viewers_dropped_slow`), and closing the relay does not wait for its close handshake. All on
127.0.0.1: an upstream `websockets` server stands in for the SDK's and sends without pause."""

import socket
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from websockets.sync.server import serve

from distrecon.launch.live import SDK_SUBPROTOCOL, SubprotocolRelay

FRAME = bytes(64 * 1024)  # a large message data frame


def flood(connection) -> None:
    """The upstream's handler: frames until the relay closes its connection."""
    try:
        while True:
            connection.send(FRAME)
    except ConnectionClosed:
        pass


def test_a_viewer_that_stopped_reading_is_disconnected_and_counted():
    upstream = serve(flood, "127.0.0.1", 0, subprotocols=[SDK_SUBPROTOCOL], compression=None, close_timeout=1)
    threading.Thread(target=upstream.serve_forever, daemon=True).start()
    relay = SubprotocolRelay("127.0.0.1", 0, upstream.socket.getsockname()[1])
    try:
        stalled = connect(f"ws://127.0.0.1:{relay.port}", subprotocols=["foxglove.websocket.v1"], max_size=None,
                          open_timeout=5, compression=None)
        with stalled:
            stalled.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # and never reads
            deadline = time.monotonic() + 30
            while not relay.counters["viewers_dropped_slow"] and time.monotonic() < deadline:
                time.sleep(0.05)  # polling a counter with a deadline: the drop has no event a test can wait on
            assert relay.counters["viewers_dropped_slow"] == 1, dict(relay.counters)
            stalled.close_socket()
    finally:
        relay.close()
        upstream.shutdown()
