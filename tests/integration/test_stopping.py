"""A process stops on SIGTERM however many arrive at once (distrecon.stopping): a signal handler
that set a threading.Event itself could deadlock on the event's lock under a second signal, and
a process `up` started could outlive it (measured: 2 of 20 such children hung under a burst of
200 SIGTERMs; a child of a SIGKILLed `up` gets its parent-death signal more than once)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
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


IGNORING_SIGINT = ["sh", "-c", 'trap "" INT; exec "$0" "$@"']  # a background job of a script: SIGINT inherited ignored


def sigint_ignored(pid: int) -> bool | None:
    """Whether process `pid` ignores SIGINT (its SigIgn mask in /proc), None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            mask = next(int(line.split()[1], 16) for line in f if line.startswith("SigIgn:"))
    except (OSError, StopIteration):
        return None
    return bool(mask & (1 << (signal.SIGINT - 1)))


def test_released_handlers_give_an_inherited_ignored_sigint_its_interrupt_back():
    """stop_on_signals in a process that inherited SIGINT ignored: after release, SIGINT
    interrupts it (KeyboardInterrupt), it is not ignored again."""
    code = textwrap.dedent("""
        import os, signal, threading
        from distrecon.stopping import stop_on_signals
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        stop_on_signals(threading.Event())()  # installed and released at once
        try:
            os.kill(os.getpid(), signal.SIGINT)  # os.kill runs the handler of a signal to itself
            print("ignored")
        except KeyboardInterrupt:
            print("interrupted")
    """)
    out = subprocess.run([*IGNORING_SIGINT, sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "interrupted", out.stdout + out.stderr


def test_up_started_with_sigint_ignored_stops_on_sigint_and_never_ignores_it(tmp_path):
    """`distrecon up` started as a script's background job (SIGINT inherited ignored): from its
    start to its exit SIGINT is never ignored once taken (it was again while up wrote its report,
    and before up reached its handlers), and a SIGINT during the run stops it: exit 130, every
    process it started gone."""
    from runtime_helpers import WORLDS, alive, run_bus, wait_for_sim_time

    out = tmp_path / "run"
    argv = [*IGNORING_SIGINT, sys.executable, "-m", "distrecon", "up", str(WORLDS / "patrol5.toml"), "--out",
            str(out), "-q", "--clock", "realtime", "--engine", "kinematic", "--duration", "30", "--snapshots", "1"]
    up = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen: list[bool] = []  # SIGINT ignored or not, each time it changed, until up exits

    def watch() -> None:
        while (now := sigint_ignored(up.pid)) is not None:
            if not seen or seen[-1] != now:
                seen.append(now)
            time.sleep(0.005)  # sampling /proc: no event tells a signal disposition's change

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    pids: dict[str, int] = {}
    try:
        manifest_path, manifest = out / "processes.json", None
        deadline = time.monotonic() + 60
        while manifest is None:
            assert up.poll() is None and time.monotonic() < deadline, "up wrote no processes.json"
            try:
                manifest = json.loads(manifest_path.read_text())
            except (OSError, json.JSONDecodeError):  # not there yet, or being written
                time.sleep(0.05)  # polling a file with a deadline
        pids = manifest["processes"]
        with run_bus(manifest) as bus:
            wait_for_sim_time(bus, 1.0)
            os.kill(up.pid, signal.SIGINT)
        _, err = up.communicate(timeout=120)
        watcher.join(10)
        assert up.returncode == 130, err
        assert not [name for name, pid in pids.items() if alive(pid)]
        assert True in seen, seen  # the sampling saw it inherited ignored (sh's trap, before up)
        taken = seen[seen.index(True):]
        assert taken == [True, False], f"SIGINT ignored again after up took it (ignored or not, in turn): {seen}"
    finally:
        for pid in [up.pid, *pids.values()]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if up.poll() is None:
            up.wait(10)
