"""A process stops on SIGTERM however many arrive at once (distrecon.stopping): a signal handler
that set a threading.Event itself could deadlock on the event's lock under a second signal, and
a process `up` started could outlive it (measured: 2 of 20 such children hung under a burst of
200 SIGTERMs; a child of a SIGKILLed `up` gets its parent-death signal more than once)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(f"""
    from distrecon.nodes.base import Node
    from distrecon.transport.bus import MemoryBus, MemoryHub
    from distrecon.world.load import load_world

    node = Node(load_world({str(ROOT / "worlds" / "patrol5.toml")!r}), MemoryBus(MemoryHub()), "recorder")
    node.install_signal_handlers()
    print("ready", flush=True)
    while not node.stop.wait(0.0005):  # the main thread in and out of the event's lock
        pass
""")


def test_a_burst_of_sigterms_stops_every_node_process():
    hung = []
    for attempt in range(20):
        child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True,
                                 start_new_session=True)
        try:
            assert child.stdout.readline().strip() == "ready"
            for _ in range(200):
                try:
                    os.kill(child.pid, signal.SIGTERM)
                except ProcessLookupError:
                    break
            try:
                # 0, or SIGTERM's own exit: a signal still arriving while the interpreter shuts down
                # meets its default handler again (Python resets them at exit); either way it stopped
                assert child.wait(10) in (0, -signal.SIGTERM)
            except subprocess.TimeoutExpired:
                hung.append(attempt)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait(10)
    assert not hung, f"children still running 10 s after a burst of SIGTERMs: attempts {hung}"


def test_release_puts_the_handlers_back():
    from distrecon.stopping import stop_on_signals

    before = signal.getsignal(signal.SIGUSR1)
    event = threading.Event()
    release = stop_on_signals(event, signals=(signal.SIGUSR1,))
    try:
        os.kill(os.getpid(), signal.SIGUSR1)
        assert event.wait(10)  # set by the signals thread
    finally:
        release()
    assert signal.getsignal(signal.SIGUSR1) is before
