"""The transport seen by process logic: publish, subscribe, liveliness, queries. Injected,
never imported from Zenoh directly: `transport.zenoh_bus.ZenohBus` is the real one, `MemoryBus`
an in-process fake for unit tests of node logic.

Keys given to a bus are *relative* to the run (`robot/r1/state`); the bus adds the run prefix.
`RawBus` adds the keys outside the run that robot bridges need (a robot's ROS 2 topics).
Subscriptions may use `*` (one chunk) and `**` (any number of chunks). Callbacks may run on a
transport thread: nodes push what they receive into an `Inbox` and handle it in their own loop.
"""

from __future__ import annotations

import queue
import threading
from typing import Callable, Protocol

Handler = Callable[[str, bytes], None]
LivelinessHandler = Callable[[str, bool], None]


class Bus(Protocol):
    run: str

    def publish(self, key: str, payload: bytes) -> None: ...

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


def matches(pattern: str, key: str) -> bool:
    """Key-expression match for relative keys with `*` and `**` chunks."""
    p, k = pattern.split("/"), key.split("/")

    def go(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(k)
        if p[i] == "**":
            return any(go(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (p[i] == "*" or p[i] == k[j]) and go(i + 1, j + 1)

    return go(0, 0)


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

    def publish(self, key: str, payload: bytes) -> None:
        self.hub.published.append((key, payload))
        for bus in list(self.hub.buses):
            for pattern, handler in list(bus.subs):
                if matches(pattern, key):
                    handler(key, payload)

    def subscribe(self, pattern: str, handler: Handler) -> None:
        self.subs.append((pattern, handler))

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


class Inbox:
    """A thread-safe queue of events for a node's loop: ("msg", key, payload) from
    subscriptions and ("alive", key, bool) from liveliness."""

    def __init__(self):
        self._q: queue.Queue = queue.Queue()
        self.wakeup = threading.Event()

    def on_message(self, key: str, payload: bytes) -> None:
        self._q.put(("msg", key, payload))

    def on_liveliness(self, key: str, alive: bool) -> None:
        self._q.put(("alive", key, alive))

    def get(self, timeout: float | None):
        """The next event, or None after `timeout` seconds (None: wait forever)."""
        try:
            return self._q.get(timeout=timeout) if timeout is None or timeout > 0 else self._q.get_nowait()
        except queue.Empty:
            return None
