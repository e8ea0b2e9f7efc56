"""The one module that owns Zenoh: session configuration, opening, and the Zenoh `Bus`.

Default (local runs, tests): peer mode, multicast scouting off, listening on
tcp/127.0.0.1:<port> (0: any free port) and connecting to given loopback endpoints. Peers never
relay for each other, so every peer listens and gossip scouting (on, over existing links) lets
a star of peers around one hub form a full mesh. Other setups: client/peer/router with given
endpoints, or a user's own Zenoh config file (`--zenoh-config`, as `distrecon deploy` writes
them). Timestamps are always on. A client retries its router for 30 s at open, then fails;
once open it reconnects by itself whenever the link returns (measured: within 0.5 s of a
router's restart).

Measured on this machine (zenoh 1.10.2): peer-to-peer round trip p50 46 us; a SIGKILLed
process's liveliness token disappears within 1 ms (its TCP link closes), a frozen one after its
own lease, which we set to 2 s. The default publisher drops under load, so ours block (a
bridge's drop: it must keep its pace, and its watchdog, when its link dies).

Zenoh's own warnings (a link closed on its lease, a transport closed after a publisher blocked
for 5 s) go to the process's stderr, hence its log under `up`: without them a message lost in
Zenoh leaves no trace. RUST_LOG (e.g. `zenoh=debug`) chooses more; colours only on a terminal.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import re
import socket
import sys
import threading
from collections import Counter
from typing import Mapping

import zenoh

from distrecon.errors import RunFailure, UsageError
from distrecon.protocol import keys, schemas
from distrecon.transport.bus import Handler, LivelinessHandler, matches

log = logging.getLogger(__name__)

LEASE_MS = 2000  # a frozen process is declared gone after this (it advertises its own lease)
CONNECT_TIMEOUT_MS = 30000  # a client retries its router this long at open, then fails loudly
ROUTES_MAX = 65536  # item keys whose handlers a batching session remembers
BLOCK_CLOSE_MS = 5000  # Zenoh's: a publisher blocked this long on a full queue closes its transport
# Lockstep trades the quick verdict on a frozen peer for nothing lost: a transport closes when its
# peer reads nothing for a lease or a publisher blocks for BLOCK_CLOSE_MS, and what was queued on
# it is gone (measured: a subscriber stalled 8 s lost 2894 of 3000 messages with Zenoh's 5 s, 290
# with a 2 s lease alone, none with these). A loaded lockstep run only slows (a recorder that fell
# behind lost 84 ticks of states that way, stop 23), and a dead process still closes its link.
LOCKSTEP_LEASE_MS = 10_000
LOCKSTEP_BLOCK_CLOSE_MS = 60_000


class SessionConfigError(UsageError, ValueError):
    """A Zenoh configuration that cannot be used: a bad file, endpoint or flag combination
    (the CLI prints it in one line and exits 2)."""


class SessionOpenError(RunFailure):
    """A valid configuration whose session did not open (no router within the connect
    timeout, a port in use, a TLS or credential failure)."""


def zenoh_message(exc: Exception) -> str:
    """Zenoh's error text, without the Rust source locations and JSON5 wrapping it adds."""
    text = str(exc)
    inner = re.search(r'msg: "(.*?)"', text)
    text = inner.group(1) if inner else text
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", text).strip()


@dataclasses.dataclass(frozen=True)
class SessionOptions:
    mode: str = "peer"  # peer | client | router
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    config_file: str | None = None  # a user's Zenoh config: used as is, our defaults not applied
    lease_ms: int = LEASE_MS
    connect_timeout_ms: int = CONNECT_TIMEOUT_MS  # a client gives up opening after this
    block_close_ms: int = BLOCK_CLOSE_MS  # a publisher blocked this long closes its transport
    # batches (schemas.BATCH): `ZenohBus.batch()` sends what is published inside it as one
    # message, and this session unpacks the batches it receives. Local simulated runs only
    # (`up` sets it): a batch's items bypass a deployment's per-key access control
    batch: bool = False

    def for_lockstep(self) -> "SessionOptions":
        """These options with lockstep's patience (LOCKSTEP_LEASE_MS, LOCKSTEP_BLOCK_CLOSE_MS)."""
        return dataclasses.replace(self, lease_ms=LOCKSTEP_LEASE_MS, block_close_ms=LOCKSTEP_BLOCK_CLOSE_MS)

    def config(self) -> zenoh.Config:
        """The Zenoh config; SessionConfigError for a file or endpoint Zenoh does not accept."""
        if self.config_file and self.batch:
            raise SessionConfigError("batched messages are for local simulated runs: a batch's items would "
                                     "bypass the access control of a Zenoh config file")
        if self.config_file:
            try:
                conf = zenoh.Config.from_file(str(self.config_file))
            except zenoh.ZError as exc:
                raise SessionConfigError(f"{self.config_file}: not a usable Zenoh config: {zenoh_message(exc)}") from None
            conf.insert_json5("timestamping/enabled", "true")
            return conf
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        for where, endpoints in (("listen", self.listen), ("connect", self.connect)):
            try:
                conf.insert_json5(f"{where}/endpoints", json.dumps(list(endpoints)))
            except zenoh.ZError as exc:
                raise SessionConfigError(f"bad --{where} endpoint in {', '.join(endpoints)}: "
                                         f"{zenoh_message(exc)}") from None
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("timestamping/enabled", "true")
        conf.insert_json5("transport/link/tx/lease", str(int(self.lease_ms)))
        conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                          str(int(self.block_close_ms) * 1000))  # us
        conf.insert_json5("connect/retry", "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}")
        if self.mode == "router":  # read-only admin space: `@/<zid>/router` lists the sessions
            conf.insert_json5("adminspace", '{enabled: true, permissions: {read: true, write: false}}')
        if self.mode == "client":  # wait for a router that is starting; reconnect for ever once open
            conf.insert_json5("connect/timeout_ms", str(int(self.connect_timeout_ms)))
        return conf


def connect_endpoints(config_file: str) -> list[str]:
    """The endpoints a Zenoh config file connects to (SessionConfigError if it is not one)."""
    return json.loads(SessionOptions(config_file=str(config_file)).config().get_json("connect/endpoints"))


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (bound and released; a tiny race is possible)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_zenoh_log_started = False


ZENOH_LOG = "warn,zenoh::net::runtime::orchestrator=error"  # not its start-up "scouting delay elapsed"


def start_zenoh_log(level: str = ZENOH_LOG) -> None:
    """Zenoh's log (Rust tracing, to stderr) at `level` unless RUST_LOG says otherwise; once per
    process (Zenoh allows one subscriber)."""
    global _zenoh_log_started
    if _zenoh_log_started:
        return
    _zenoh_log_started = True
    if not sys.stderr.isatty():
        os.environ.setdefault("NO_COLOR", "1")  # log files, not terminals: no escape codes
    zenoh.init_log_from_env_or(level)


def _callback(fn):
    return zenoh.handlers.Callback(fn, indirect=False)


class ZenohBus:
    """A `Bus` over one Zenoh session. Use as a context manager: the session is always closed
    (an unclosed session with callback subscribers hangs the interpreter at exit)."""

    def __init__(self, options: SessionOptions, run: str, block: bool = True):
        """block: publishers wait when Zenoh's queue is full (nothing lost under load), else
        they drop (a process that must keep its own pace whatever the network does: bridges)."""
        self.run = run
        self.options = options
        self._congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        config = options.config()
        start_zenoh_log()
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as exc:
            where = options.config_file or ", ".join(options.connect or options.listen)
            raise SessionOpenError(f"no Zenoh session ({options.mode if not options.config_file else 'config'} "
                                   f"{where}): {zenoh_message(exc)}") from None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._keep: list = []  # subscribers and tokens live as long as the bus
        self._lock = threading.Lock()
        self._prefix = keys.absolute(run, "")
        self._batching = options.batch
        self._subs: list[tuple[str, Handler]] = []  # what a received batch's items are matched against
        # item key -> the handlers it goes to: a batch carries the same keys tick after tick, and
        # a process hosting 25 agents has ~50 patterns (bounded: keys of garbage items are many)
        self._routes: dict[str, list[Handler]] = {}
        self._pending = threading.local()  # .items: what `batch()` holds back on this thread
        self.rejected: Counter[str] = Counter()  # batches refused (malformed, oversized, nested)
        # the batch keys this session listens to (keys.batch_patterns of its subscriptions, and
        # aux/batch itself), in the order declared: a batch whose key several of them match is
        # unpacked once, by the first (`_batch_owner`: batch key -> that pattern)
        self._batch_subs: list[str] = []
        self._batch_owner: dict[str, str] = {}
        if self._batching:
            self._listen_batches(keys.aux_batch())

    def _listen_batches(self, pattern: str) -> None:
        if pattern in self._batch_subs:
            return
        self._batch_subs.append(pattern)
        # not our own batches: the sender has no use for what it delivers to others
        self._keep.append(self.session.declare_subscriber(
            self._abs(pattern), _callback(lambda sample: self._on_batch(sample, pattern)),
            allowed_origin=zenoh.Locality.REMOTE))

    def _abs(self, key: str) -> str:
        return keys.absolute(self.run, key)

    def _rel(self, key) -> str:
        return keys.relative(self.run, str(key))

    def publish(self, key: str, payload: bytes) -> None:
        pending = getattr(self._pending, "items", None)
        if pending is not None and keys.batch_group(key) is not None:
            pending.append((key, payload))
            return  # a key never batched (statuses, run/...) goes out at once
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(self._abs(key), congestion_control=self._congestion)
                self._publishers[key] = pub
        pub.put(payload)

    @contextlib.contextmanager
    def batch(self, regroup: Mapping[str, str] | None = None):
        """What this thread publishes inside the block goes out at its end as one Batch per
        `keys.batch_group` on keys.aux_batch(group), in order within each, the groups in the
        order of their last items: what was published last (the nominal that completes an
        agent's tick, the status after a tick's commands) still arrives after everything
        before it. A group of one item goes out as it is; nothing is held back unless the
        session's `batch` is on. A Zenoh message costs its receiver ~15 us of Python and a thread
        hand-over ~20 us more whatever its size, and its sender a wake-up of Zenoh's runtime per
        destination (docs/performance.md), and a lockstep tick of the channel delivers ~25 at
        once; grouped, a process receives only the batches that have something for its
        subscriptions.

        regroup: group -> the group it goes out in instead, for a sender that knows which
        process receives what: `keys.receiver_group(process)`, which that process takes on
        `keys.aux_inbox(process)` (the channel's deliveries to the five agents of one process:
        one message, not five). A block inside a block is part of the outer one (its regroup)."""
        if not self._batching or getattr(self._pending, "items", None) is not None:
            yield
            return
        self._pending.items = []
        try:
            yield
        finally:
            items, self._pending.items = self._pending.items, None
            groups: dict[str, list] = {}
            for key, payload in items:
                group = keys.batch_group(key)
                if regroup:
                    group = regroup.get(group, group)
                members = groups.pop(group, [])  # re-inserted: dict order = the order of last items
                members.append((key, payload))
                groups[group] = members
            for group, members in groups.items():
                if len(members) == 1:
                    self.publish(*members[0])
                    continue
                for k in range(0, len(members), schemas.BATCH_MAX_ITEMS):
                    self.publish(keys.aux_batch(group), schemas.encode_batch(members[k:k + schemas.BATCH_MAX_ITEMS]))

    def _on_batch(self, sample, pattern: str) -> None:
        """A received batch: each item to every subscription whose pattern matches its key, in
        order, as if it had come alone. A batch that does not decode is counted and goes as it
        is to the subscriptions that match the batch key (a recorder's `**` records the refusal).
        `pattern`: the batch subscription it came through (only the first that matches its key
        unpacks it)."""
        batch_key = self._rel(sample.key_expr)
        owner = self._batch_owner.get(batch_key)
        if owner is None:
            owner = next((p for p in self._batch_subs if matches(p, batch_key)), pattern)
            if len(self._batch_owner) >= ROUTES_MAX:
                self._batch_owner.clear()
            self._batch_owner[batch_key] = owner
        if owner != pattern:
            return
        payload = sample.payload.to_bytes()
        try:
            items = schemas.decode_batch(payload)
        except schemas.Rejected as exc:
            self.rejected[f"batch_{exc.reason}"] += 1
            items = [(batch_key, payload)]
        else:
            if any(keys.is_batch(key) for key, _ in items):
                self.rejected["batch_nested"] += 1
                items = [item for item in items if not keys.is_batch(item[0])]
        routes = self._routes
        for key, data in items:
            handlers = routes.get(key)
            if handlers is None:
                handlers = [handler for pattern, handler in self._subs if matches(pattern, key)]
                if len(routes) >= ROUTES_MAX:
                    routes.clear()
                routes[key] = handlers
            for handler in handlers:
                handler(key, data)

    def subscribe(self, pattern: str, handler: Handler) -> None:
        """handler(relative key, payload) runs on Zenoh's receive thread (indirect=False): the
        messages of one sender reach a bus's handlers in the order they were published, across
        all its subscriptions (with the default, each subscription has its own Python thread and
        a sender's status could overtake its commands). Handlers must be quick: ours enqueue.
        With batches on, a batch's items reach the handlers whose patterns match them."""
        batches = self._abs(keys.aux_batch())
        nested = batches + "/"

        def on_sample(sample) -> None:
            key = str(sample.key_expr)
            if self._batching and (key == batches or key.startswith(nested)):
                return  # _on_batch hands out its items
            handler(self._rel(key), sample.payload.to_bytes())

        self._subs.append((pattern, handler))
        self._routes = {}
        if self._batching:
            for batch_pattern in keys.batch_patterns(pattern):
                self._listen_batches(batch_pattern)
        self._keep.append(self.session.declare_subscriber(self._abs(pattern), _callback(on_sample)))

    def token(self, key: str) -> None:
        self._keep.append(self.session.liveliness().declare_token(self._abs(key)))

    def watch(self, pattern: str, handler: LivelinessHandler) -> None:
        def on_sample(sample) -> None:
            handler(self._rel(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._keep.append(self.session.liveliness().declare_subscriber(self._abs(pattern), _callback(on_sample),
                                                                        history=True))

    def serve(self, key: str, answer) -> None:
        """Answer queries on key with answer() -> bytes (a Zenoh queryable)."""
        abs_key = self._abs(key)

        def on_query(query) -> None:
            query.reply(abs_key, answer())

        self._keep.append(self.session.declare_queryable(abs_key, _callback(on_query)))

    def query(self, key: str, timeout: float) -> list[bytes]:
        """Payloads of the replies to a query on key, within timeout seconds."""
        return [r.ok.payload.to_bytes() for r in self.session.get(self._abs(key), timeout=timeout) if r.ok]

    # --- keys outside the run (ROS 2 topics): for bridges ----------------------------------------
    def publish_absolute(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        with self._lock:
            pub = self._publishers.get("\0" + key)
            if pub is None:
                pub = self.session.declare_publisher(key, congestion_control=self._congestion)
                self._publishers["\0" + key] = pub
        pub.put(payload, attachment=attachment)

    def subscribe_absolute(self, key: str, handler) -> None:
        """handler(key, payload, attachment bytes or None), on Zenoh's receive thread."""
        def on_sample(sample) -> None:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            handler(str(sample.key_expr), sample.payload.to_bytes(), att)

        self._keep.append(self.session.declare_subscriber(key, _callback(on_sample)))

    def token_absolute(self, key: str) -> None:
        self._keep.append(self.session.liveliness().declare_token(key))

    def zid(self) -> str:
        return str(self.session.info.zid())

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> "ZenohBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
