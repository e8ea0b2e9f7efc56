"""A live view of a running run: the trace's channels served over the Foxglove WebSocket protocol.

`LiveView(world, bus, port)` subscribes to every key of the run (as the recorder does), derives
the same scene channels as the trace (analysis.scene.SceneDeriver: /foxglove/tf, /foxglove/scene,
/foxglove/log) and relays the JSON channels (/coord/status with the schedule and the QP's
status, /robot/<id>/state, ...), all through a Foxglove SDK WebSocket server on 127.0.0.1 (a
loopback address unless told otherwise). Open Foxglove, "Open connection", Foxglove WebSocket,
ws://127.0.0.1:PORT. Times: the run's wall-clock start (`epoch`, UNIX s) plus the run time, as in
the trace.

Messages are taken off the bus's receive thread into a bounded queue (the oldest dropped beyond
QUEUE_LIMIT, counted) and handled by the view's own thread, so a slow viewer never slows the run;
a message that fails validation is skipped (counted by reason).

The protocol has two names for its WebSocket subprotocol: `foxglove.sdk.v1` (the Foxglove SDK,
the Foxglove app) and `foxglove.websocket.v1` (the `@foxglove/ws-protocol` library, older
Foxglove Studio and Lichtblick builds); Foxglove states they carry the same protocol. The SDK's
server (0.30) accepts only the first and has no option for another, so viewers reach it through
`SubprotocolRelay`: a WebSocket server (the `websockets` library) on the view's address that
accepts either name and relays each connection, frame for frame both ways, to the SDK's server
on an ephemeral port of the same loopback address.

A viewer never holds the run up: one whose socket takes no frame for VIEWER_SEND_TIMEOUT s (it
stopped reading) is disconnected, counted (`viewers_dropped_slow`) and logged; closing the view
gives each viewer CLOSE_TIMEOUT s for its close handshake. `up` stops the run's processes before
it closes the view, so a viewer that never answers cannot keep robots moving after Ctrl-C.
"""

from __future__ import annotations

import json
import logging
import queue
import socket
import threading
import time
from collections import Counter

from distrecon.analysis.scene import SceneDeriver
from distrecon.errors import RunFailure
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import Bus
from distrecon.world.model import World

log = logging.getLogger(__name__)

QUEUE_LIMIT = 20_000  # messages waiting for the view before the oldest are dropped
DEFAULT_PORT = 8765  # Foxglove's default
SDK_SUBPROTOCOL = "foxglove.sdk.v1"  # the only name the SDK's own server accepts
SUBPROTOCOLS = (SDK_SUBPROTOCOL, "foxglove.websocket.v1")  # the viewer's choice, in this order of preference
VIEWER_MAX_BYTES = 1 << 20  # a viewer's own messages (subscribe, unsubscribe) are small: a bigger frame closes it
UPSTREAM_TIMEOUT = 5.0  # s for the relay to open its connection to the SDK's server
VIEWER_SEND_TIMEOUT = 2.0  # s a frame may wait for a viewer's socket before that viewer is dropped
CLOSE_TIMEOUT = 1.0  # s for a closing handshake (websockets' default, 10 s, held up's exit)


class SubprotocolRelay:
    """A WebSocket server on host:port (0: a free port; `port` says which) that accepts a viewer
    offering either name of the Foxglove WebSocket subprotocol (SUBPROTOCOLS) and, per viewer,
    opens a connection to the SDK's server on host:upstream with SDK_SUBPROTOCOL and relays
    every frame unchanged (text as text, binary as binary) both ways until either side closes.
    A viewer offering neither name gets HTTP 400. A send to a viewer blocks only that viewer's
    relay thread (the SDK's per-client backlog drops its oldest messages, as direct), and at most
    VIEWER_SEND_TIMEOUT s: then the viewer is disconnected (`viewers_dropped_slow`)."""

    def __init__(self, host: str, port: int, upstream: int):
        from websockets.sync.server import serve

        self.counters: Counter[str] = Counter()
        self.upstream = f"ws://{f'[{host}]' if ':' in host else host}:{upstream}"
        self.server = serve(self._handle, host, port, subprotocols=list(SUBPROTOCOLS), max_size=VIEWER_MAX_BYTES,
                            compression=None, close_timeout=CLOSE_TIMEOUT)
        self.port = int(self.server.socket.getsockname()[1])
        self._lock = threading.Lock()  # guards _sending and counters (the viewers' threads, the watchdog)
        self._sending: dict = {}  # viewer connection -> monotonic s its frame under way was handed to it
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self.server.serve_forever, name="live-relay", daemon=True)
        self._thread.start()
        self._watchdog = threading.Thread(target=self._watch_sends, name="live-relay-watchdog", daemon=True)
        self._watchdog.start()

    def _handle(self, viewer) -> None:
        """One viewer's connection (on its own thread, the websockets server's)."""
        from websockets.exceptions import WebSocketException
        from websockets.sync.client import connect

        self._count(f"viewers.{viewer.subprotocol}")
        try:
            sdk = connect(self.upstream, subprotocols=[SDK_SUBPROTOCOL], max_size=None, compression=None,
                          open_timeout=UPSTREAM_TIMEOUT, close_timeout=CLOSE_TIMEOUT)
        except (OSError, TimeoutError, WebSocketException) as exc:
            self._count("upstream_failed")
            log.warning("live view: the relay cannot reach the Foxglove server at %s (%s); closing a viewer",
                        self.upstream, exc)
            viewer.close(1011, "the live view's server is not reachable")
            return
        with sdk:
            down = threading.Thread(target=_pump, args=(sdk, viewer, lambda frame: self._send(viewer, frame)),
                                    name="live-relay-down", daemon=True)
            down.start()
            _pump(viewer, sdk, sdk.send)
            down.join(timeout=UPSTREAM_TIMEOUT)

    def _count(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    def _send(self, viewer, frame) -> None:
        """One frame to a viewer, watched by _watch_sends while it is under way."""
        with self._lock:
            self._sending[viewer] = time.monotonic()
        try:
            viewer.send(frame)
        finally:
            with self._lock:
                self._sending.pop(viewer, None)

    def _watch_sends(self) -> None:
        """Disconnects a viewer whose frame has waited VIEWER_SEND_TIMEOUT s for its socket (a
        viewer that stopped reading): shutting the socket down ends the blocked send with an error,
        and that viewer's relay with it."""
        while not self._closed.wait(VIEWER_SEND_TIMEOUT / 4):
            now = time.monotonic()
            with self._lock:
                stuck = [v for v, since in self._sending.items() if now - since > VIEWER_SEND_TIMEOUT]
            for viewer in stuck:
                self._drop(viewer, f"it took no frame for {VIEWER_SEND_TIMEOUT:g} s")

    def _drop(self, viewer, why: str) -> None:
        with self._lock:
            if self._sending.pop(viewer, None) is None:
                return  # its send ended meanwhile
        self._count("viewers_dropped_slow")
        log.warning("live view: disconnecting the viewer at %s: %s (not reading)", viewer.remote_address, why)
        try:
            viewer.socket.shutdown(socket.SHUT_RDWR)
        except OSError:  # already closed
            pass

    def close(self) -> None:
        """Stop accepting viewers and close those connected: a viewer with a frame still under
        way cannot take a close frame, so it is disconnected at once; the others get
        CLOSE_TIMEOUT s for their close handshake."""
        self._closed.set()
        with self._lock:
            stuck = list(self._sending)
        for viewer in stuck:
            self._drop(viewer, "the view is closing")
        self.server.shutdown()
        self._thread.join(timeout=2.0)
        self._watchdog.join(timeout=2.0)


def _pump(src, dst, send) -> None:
    """Every frame of src sent on dst (by `send(frame)`), until either closes; then both are closed."""
    from websockets.exceptions import ConnectionClosed

    try:
        for frame in src:  # str: a text frame, bytes: a binary one
            send(frame)
    except (ConnectionClosed, OSError):  # either end closed, or its socket shut down (a dropped viewer)
        pass
    finally:
        dst.close()
        src.close()


class LiveView:
    def __init__(self, world: World, bus: Bus, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 epoch: float | None = None, relay_json: bool = True):
        import foxglove

        self.world = world
        self.counters: Counter[str] = Counter()
        self.decoder = schemas.Decoder.for_world(world)
        self.deriver = SceneDeriver(world)
        self.deriver.on("meta", {"created": time.time() if epoch is None else float(epoch)})
        self.relay_json = relay_json
        self._fg = foxglove
        self.context = foxglove.Context()
        try:  # the SDK's server on an ephemeral port; viewers come in through the relay on `port`
            self.server = foxglove.start_server(name=f"distrecon {world.name}", host=host, port=0,
                                                context=self.context)
        except RuntimeError as exc:  # FoxgloveError: the address is not ours
            raise RunFailure(f"--live {host}:{port}: the Foxglove WebSocket server cannot start ({exc})") from None
        try:
            self.relay = SubprotocolRelay(host, port, self.server.port)
        except OSError as exc:  # the port is taken, the address is not ours
            self.server.stop()
            raise RunFailure(f"--live {host}:{port}: the Foxglove WebSocket server cannot start ({exc})") from None
        # the scene channels exist (and are advertised) from the start, before any message
        self.channels = {topic: foxglove.Channel("/" + topic, schema=schema, message_encoding=schema.encoding,
                                                 context=self.context)
                         for topic, schema in self.deriver.schemas.items()}
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_LIMIT)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="live-view", daemon=True)
        self._thread.start()
        bus.subscribe("**", self._on_message)
        log.info("live view: Foxglove WebSocket on ws://%s:%d (subprotocol %s)", host, self.port,
                 " or ".join(SUBPROTOCOLS))

    @property
    def port(self) -> int:
        """The port viewers connect to (the relay's)."""
        return self.relay.port

    def _on_message(self, key: str, payload: bytes) -> None:
        """On the bus's receive thread: only enqueue."""
        try:
            self._queue.put_nowait((key, payload))
        except queue.Full:
            try:
                self._queue.get_nowait()
                self.counters["dropped"] += 1
                self._queue.put_nowait((key, payload))
            except (queue.Empty, queue.Full):
                self.counters["dropped"] += 1

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                key, payload = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self.handle(key, payload)
            except Exception:  # noqa: BLE001 - a viewer's trouble never stops the run
                self.counters["handler_error"] += 1
                if self.counters["handler_error"] == 1:
                    log.exception("live view: a %s message could not be shown (logged once)", key[:80])

    def handle(self, key: str, payload: bytes) -> None:
        """One message of the run: relayed (JSON) and turned into scene records."""
        if key.startswith(keys.AUX + "/"):
            return  # deliveries: the ground truth is what was published
        try:
            msg = schemas.check_kind(keys.kind(key)[0], self.decoder.decode(payload))
        except schemas.Rejected as exc:
            self.counters[f"rejected.{exc.reason}"] += 1
            return
        if keys.kind(key)[0] == "start":  # a world announced the run's clock (realtime): times from its epoch
            self.deriver.epoch = float(msg["epoch"])
        stamp = msg.get("header", {}).get("stamp", 0.0)
        if self.relay_json:
            self._json_channel(key, msg.get("schema", "")).log(
                json.dumps(msg, separators=(",", ":")).encode(), log_time=self.deriver.log_ns(float(stamp)))
        for topic, _schema, data, ns in self.deriver.on(key, msg):
            self.channels[topic].log(data, log_time=ns)
        self.counters["shown"] += 1

    def _json_channel(self, key: str, schema_name: str):
        ch = self.channels.get(key)
        if ch is None:
            data = json.dumps(schemas.JSON_SCHEMAS.get(schema_name, {"type": "object"})).encode()
            ch = self.channels[key] = self._fg.Channel(
                "/" + key, schema=self._fg.Schema(name=schema_name or "object", encoding="jsonschema", data=data),
                message_encoding="json", context=self.context)
        return ch

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.relay.close()
        self.server.stop()  # closes the relay's connections to it, and so the viewers'
        self.counters.update(self.relay.counters)
        log.info("live view closed: %s", ", ".join(f"{k} {v}" for k, v in sorted(self.counters.items())) or "nothing shown")

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
