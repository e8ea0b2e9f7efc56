"""Stopping a process on SIGINT/SIGTERM without taking a lock in a signal handler.

A Python signal handler runs in the main thread between two bytecodes: also while that thread
holds the lock of a `threading.Event` (inside its `set` or `wait`), and a second signal runs a
second handler inside the first (a process `up` started gets SIGTERM from its parent-death
setting, which can arrive more than once). A handler that calls `Event.set` then waits for ever
for the lock the code it interrupted holds: measured, 1 in ~30 runs whose `up` was SIGKILLed
left a channel or agent process blocked in `Event.set` under a nested handler, an orphan.

Here the Python-level handler does nothing; the interpreter's C-level handler writes the
signal's number to a pipe (`signal.set_wakeup_fd`), and a thread of our own reads it and sets
the events. One pipe and one thread per process, whatever the number of events.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from typing import Callable

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_lock = threading.Lock()  # guards _events and _started (taken in normal code, never in a handler)
_events: list[tuple[threading.Event, Callable[[int], None] | None]] = []
_started = False


def _nothing(signum, frame) -> None:
    """The Python-level handler: the wake-up fd has the signal already."""


def _watch(read_fd: int) -> None:
    while True:
        data = os.read(read_fd, 64)
        if not data:
            return
        with _lock:
            targets = list(_events)
        for signum in data:
            for event, on_signal in targets:
                if on_signal is not None:
                    try:
                        on_signal(signum)
                    except Exception:  # noqa: BLE001 - a log line must not keep the process from stopping
                        log.exception("a signal callback failed")
                event.set()


def stop_on_signals(event: threading.Event, on_signal: Callable[[int], None] | None = None) -> None:
    """Set `event` when the process gets SIGINT or SIGTERM (on_signal(signum) first, e.g. a log
    line), from a thread of its own. Call from the main thread (Python's rule for signals)."""
    global _started
    with _lock:
        _events.append((event, on_signal))
        if _started:
            return
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        threading.Thread(target=_watch, args=(read_fd,), name="signals", daemon=True).start()
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
        for s in STOP_SIGNALS:
            signal.signal(s, _nothing)
        _started = True
