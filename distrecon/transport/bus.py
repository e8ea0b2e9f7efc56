"""The transport seen by process logic: publish, subscribe, liveliness, queries. Injected,
never imported from Zenoh directly: `transport.zenoh_bus.ZenohBus` is the real one, `MemoryBus`
an in-process fake for unit tests of node logic.

Keys given to a bus are *relative* to the run (`robot/r1/state`); the bus adds the run prefix.
`RawBus` adds the keys outside the run that robot bridges need (a robot's ROS 2 topics).
Subscriptions may use `*` (one chunk) and `**` (any number of chunks). Callbacks may run on a
transport thread: nodes push what they receive into an `Inbox` and handle it in their own loop.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter, deque
from typing import Callable, ContextManager, Mapping, Protocol

from distrecon.protocol.keys import kind_label, matches  # noqa: F401 - matches: the transport's too

Handler = Callable[[str, bytes], None]
LivelinessHandler = Callable[[str, bool], None]


class Bus(Protocol):
    run: str
    rejected: Counter[str]  # what the transport itself refused (batches), for the node's status

    def publish(self, key: str, payload: bytes) -> None: ...

    def batch(self, regroup: Mapping[str, str] | None = None) -> ContextManager[None]:
        """What is published inside the block may go out as one message (ZenohBus); the
        receivers' handlers see the messages one by one either way. regroup: batch groups
        merged for a receiving process (keys.receiver_group)."""
        ...

    def subscribe(self, pattern: str, handler: Handler) -> None: ...

    def token(self, key: str) -> None: ...

    def watch(self, pattern: str, handler: LivelinessHandler) -> None: ...

    def serve(self, key: str, answer: Callable[[], bytes]) -> None: ...

    def query(self, key: str, timeout: float) -> list[bytes]: ...

    def close(self) -> None: ...


class RawBus(Bus, Protocol):
    """A bus that also reaches keys outside the run: a robot's own ROS 2 topics (bridges)."""

    def publish_absolute(self, key: str, payload: bytes, attachment: bytes | None = None) -> None: ...

    def subscribe_absolute(self, key: str, handler: Callable[[str, bytes, bytes | None], None]) -> None: ...

    def token_absolute(self, key: str) -> None: ...

    def zid(self) -> str: ...


class MemoryBus:
    """A bus whose messages go to the subscribers of the same `MemoryHub`, synchronously."""

    def __init__(self, hub: "MemoryHub", run: str = "test"):
        self.hub, self.run = hub, run
        self._tokens: list[str] = []
        hub.buses.append(self)
        self.subs: list[tuple[str, Handler]] = []
        self.raw_subs: list[tuple[str, Callable]] = []
        self.watchers: list[tuple[str, LivelinessHandler]] = []
        self.closed = False
        self.rejected: Counter[str] = Counter()

    def publish(self, key: str, payload: bytes) -> None:
        self.hub.published.append((key, payload))
        for bus in list(self.hub.buses):
            for pattern, handler in list(bus.subs):
                if matches(pattern, key):
                    handler(key, payload)

    def subscribe(self, pattern: str, handler: Handler) -> None:
        self.subs.append((pattern, handler))

    def batch(self, regroup: Mapping[str, str] | None = None) -> ContextManager[None]:
        return contextlib.nullcontext()  # synchronous delivery: nothing to gain

    def token(self, key: str) -> None:
        self._tokens.append(key)
        self.hub.tokens.add(key)
        for bus in self.hub.buses:
            for pattern, handler in bus.watchers:
                if matches(pattern, key):
                    handler(key, True)

    def watch(self, pattern: str, handler: LivelinessHandler) -> None:
        self.watchers.append((pattern, handler))
        for key in sorted(self.hub.tokens):
            if matches(pattern, key):
                handler(key, True)

    def serve(self, key: str, answer: Callable[[], bytes]) -> None:
        self.hub.served[key] = answer

    def query(self, key: str, timeout: float) -> list[bytes]:
        return [fn() for k, fn in self.hub.served.items() if matches(key, k)]

    # --- keys outside the run (RawBus) ---------------------------------------------------------------
    def publish_absolute(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        self.hub.published.append(("\0" + key, payload))
        for bus in list(self.hub.buses):
            for pattern, handler in list(bus.raw_subs):
                if matches(pattern, key):
                    handler(key, payload, attachment)

    def subscribe_absolute(self, key: str, handler) -> None:
        self.raw_subs.append((key, handler))

    def token_absolute(self, key: str) -> None:
        self.hub.tokens.add("\0" + key)

    def zid(self) -> str:
        return f"{id(self):032x}"[-32:]

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.hub.buses.remove(self)
        for key in self._tokens:
            self.hub.tokens.discard(key)
            for bus in self.hub.buses:
                for pattern, handler in bus.watchers:
                    if matches(pattern, key):
                        handler(key, False)


class MemoryHub:
    def __init__(self):
        self.buses: list[MemoryBus] = []
        self.tokens: set[str] = set()
        self.published: list[tuple[str, bytes]] = []
        self.served: dict[str, Callable[[], bytes]] = {}


PER_KEY_LIMIT = 20_000  # events of one key waiting in an inbox before its oldest are dropped
BYTES_LIMIT = 256 * 1024 * 1024  # payload bytes waiting in an inbox before the oldest are dropped


class Inbox:
    """A thread-safe, bounded queue of events for a node's loop: ("msg", key, payload) from
    subscriptions and ("alive", key, bool) from liveliness (never dropped).

    Bounded so that no peer can grow a process's memory without limit: when one key has more
    than `per_key` messages waiting, its oldest is dropped; when the waiting payloads exceed
    `max_bytes`, the oldest message is. Drops are counted per key kind (`dropped`), for the
    node's status. Legitimate traffic never comes near either bound (a lagging recorder holds a
    few thousand per key)."""

    def __init__(self, per_key: int = PER_KEY_LIMIT, max_bytes: int = BYTES_LIMIT,
                 latest: frozenset[str] = frozenset()):
        """latest: kinds of key (protocol.keys.kind_label) of which only the newest waiting
        message matters (realtime: a robot's newer state or nominal supersedes the one still
        waiting): a new one replaces it, counted in `superseded`. A process that falls behind
        then catches up at once instead of working through a backlog of stale states."""
        self._latest = latest
        self.superseded: Counter[str] = Counter()
        self._events: deque = deque()  # [event, alive flag]
        self._per_key: dict[str, deque] = {}
        self._bytes = 0
        self._dead = 0  # dropped entries still in _events (compacted now and then)
        self._limit_key, self._limit_bytes = per_key, max_bytes
        self._cond = threading.Condition()
        self.dropped: Counter[str] = Counter()
        self.wakeup = threading.Event()

    def on_message(self, key: str, payload: bytes) -> None:
        with self._cond:
            entry = [("msg", key, payload), True]
            self._events.append(entry)
            q = self._per_key.setdefault(key, deque())
            if q and self._latest and kind_label(key) in self._latest:
                self._drop(q.popleft(), self.superseded)  # the one waiting is stale now
            q.append(entry)
            self._bytes += len(payload)
            if len(q) > self._limit_key:
                self._drop(q.popleft())
            if self._bytes > self._limit_bytes:
                for old in self._events:  # the oldest waiting messages; liveliness events are never dropped
                    if self._bytes <= self._limit_bytes:
                        break
                    if old[1] and old[0][0] == "msg" and old is not entry:
                        q = self._per_key[old[0][1]]
                        q.popleft()  # the oldest waiting message of its key is this one
                        if not q:
                            del self._per_key[old[0][1]]
                        self._drop(old)
            if self._dead > 10_000 and 2 * self._dead > len(self._events):  # forget dropped entries
                self._events = deque(e for e in self._events if e[1])
                self._dead = 0
            self._cond.notify()

    def _drop(self, entry, counts: Counter | None = None) -> None:
        """Mark a waiting message dropped (skipped by `get`) and release its payload; counted
        in `counts` (default `dropped`)."""
        key, payload = entry[0][1], entry[0][2]
        entry[1], entry[0] = False, ("msg", key, b"")
        self._bytes -= len(payload)
        self._dead += 1
        (self.dropped if counts is None else counts)[kind_label(key)] += 1

    def empty(self) -> bool:
        """Whether no event is waiting (dropped entries do not count)."""
        with self._cond:
            return len(self._events) == self._dead

    def dropped_counts(self) -> dict[str, int]:
        """What was dropped so far, by key kind (a copy, safe from any thread)."""
        with self._cond:
            return dict(self.dropped)

    def superseded_counts(self) -> dict[str, int]:
        """Messages replaced by a newer one of the same key before they were read, by kind."""
        with self._cond:
            return dict(self.superseded)

    def on_liveliness(self, key: str, alive: bool) -> None:
        with self._cond:
            self._events.append([("alive", key, alive), True])
            self._cond.notify()

    def get(self, timeout: float | None):
        """The next event, or None after `timeout` seconds (None: wait forever)."""
        deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                while self._events:
                    event, alive = self._events.popleft()
                    if not alive:
                        self._dead -= 1
                        continue
                    if event[0] == "msg":
                        q = self._per_key[event[1]]
                        q.popleft()
                        if not q:
                            del self._per_key[event[1]]
                        self._bytes -= len(event[2])
                    return event
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
