"""Stopping a process on SIGINT/SIGTERM without taking a lock in a signal handler.

A Python signal handler runs in the main thread between two bytecodes: also while that thread
holds the lock of a `threading.Event` (inside its `set` or `wait`), and a second signal runs a
second handler inside the first (a process `up` started gets SIGTERM from its parent-death
setting, which can arrive more than once). A handler that calls `Event.set` then waits for ever
for the lock the code it interrupted holds: measured, runs whose `up` was SIGKILLed sometimes
left a channel or agent process blocked in `Event.set` under a nested handler, an orphan (2 runs
in 45); a user's second Ctrl-C could do the same to `up`.

Here the Python-level handler does nothing; the interpreter's C-level handler writes the
signal's number to a pipe (`signal.set_wakeup_fd`), and a thread of our own reads it and sets
the events. One pipe and one thread per process, whatever the number of events.

A process started in the background by a shell without job control (`distrecon up ... &` in a
script) inherits SIGINT ignored, and Python leaves it so: `kill -INT` then did nothing until
`up` reached its handlers, and nothing again after them. `take_sigint` gives SIGINT its
KeyboardInterrupt handler back; `up` calls it first thing, and `stop_on_signals` puts that
handler back on release, never the inherited SIG_IGN.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from typing import Callable

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_lock = threading.Lock()  # guards _events and _fd (taken in normal code, never in a handler)
_events: list[tuple[threading.Event, frozenset[int], Callable[[int], None] | None]] = []
_fd: int | None = None  # the wake-up pipe's write end, once set up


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
            for event, signals, on_signal in targets:
                if signum not in signals:
                    continue
                if on_signal is not None:
                    try:
                        on_signal(signum)
                    except Exception:  # noqa: BLE001 - a log line must not keep the process from stopping
                        log.exception("a signal callback failed")
                event.set()


def take_sigint() -> None:
    """SIGINT raises KeyboardInterrupt again if this process inherited it ignored (a background
    job of a shell without job control); any other handler is left as it is. Main thread only."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        log.debug("SIGINT was inherited ignored: it interrupts this process again")


def stop_on_signals(event: threading.Event, on_signal: Callable[[int], None] | None = None,
                    signals=STOP_SIGNALS) -> Callable[[], None]:
    """Set `event` when the process gets one of `signals` (on_signal(signum) first, e.g. a log
    line), from a thread of its own. Call from the main thread (Python's rule for signals).
    Returns `release`: the event is no longer set, and the handlers this call replaced are
    put back (SIGINT's KeyboardInterrupt, if it was ignored: take_sigint)."""
    global _fd
    if signal.SIGINT in signals:
        take_sigint()
    entry = (event, frozenset(int(s) for s in signals), on_signal)
    with _lock:
        if _fd is None:
            read_fd, write_fd = os.pipe()
            os.set_blocking(write_fd, False)
            threading.Thread(target=_watch, args=(read_fd,), name="signals", daemon=True).start()
            signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
            _fd = write_fd
        _events.append(entry)
    previous = {s: signal.signal(s, _nothing) for s in signals}

    def release() -> None:
        with _lock:
            if entry in _events:
                _events.remove(entry)
        for s, handler in previous.items():
            signal.signal(s, handler)

    return release
