"""The record survives: a recorder killed outright leaves a readable trace, a full disk stops it
cleanly with a final status."""

import json
import os
import signal
import subprocess
import sys

import pytest

from runtime_helpers import ROOT, UpRun, run_bus, wait_for_sim_time

from distrecon import load_world
from distrecon.protocol import keys, schemas
from distrecon.protocol.trace import open_trace

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_a_sigkilled_recorder_leaves_a_readable_trace(tmp_path):
    """SIGKILL the recorder 12 s into a realtime run: every command still reads the trace, the
    metrics say it is truncated, and at least 90% of the ticks before the kill are in it."""
    with UpRun("patrol5.toml", tmp_path, "--clock", "realtime", "--engine", "kinematic", "--duration", "20",
               "--no-report") as up:
        manifest = up.manifest()
        with run_bus(manifest) as bus:
            killed_at = wait_for_sim_time(bus, 12.0)
        os.kill(manifest["processes"]["recorder"], signal.SIGKILL)
        code, _, stderr = up.wait(timeout=120)
    assert code == 1 and "recorder" in stderr
    trace = open_trace(tmp_path)
    ticks = [m["header"]["seq"] for t, m in trace.records() if t == keys.state("r1")]
    assert trace.truncated
    assert max(ticks) >= 0.9 * killed_at * 20, (max(ticks), killed_at)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["trace_truncated"] and not m["run_complete"]
    report = subprocess.run([sys.executable, "-m", "distrecon", "report", str(tmp_path)], capture_output=True,
                            text=True, timeout=120)
    assert report.returncode == 0, report.stderr


@pytest.fixture
def small_disk(tmp_path):
    """A 256 kB tmpfs (needs root, as CI has): the disk fills during a run."""
    path = tmp_path / "disk"
    path.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(path)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root)")
    yield path
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_a_full_disk_stops_the_recorder_cleanly_with_a_final_status(small_disk):
    from distrecon.nodes.base import Clock
    from distrecon.nodes.recorder import RecorderNode
    from distrecon.transport.bus import MemoryBus, MemoryHub

    world = load_world(ROOT / "worlds" / "patrol5.toml")
    hub = MemoryHub()
    node = RecorderNode(world, MemoryBus(hub), small_disk, (ROOT / "worlds" / "patrol5.toml").read_text(), Clock())
    sender = MemoryBus(hub)
    k = 0
    while not node.stop.is_set() and k < 100_000:  # states until the disk is full
        for rid in world.ids:
            sender.publish(keys.state(rid), schemas.encode(schemas.robot_state(rid, k % 1000, 0.05 * k,
                                                                               [k % 7, 0.1, 0.0], [0, 0, 0])))
        k += 1
        ev = node.next_event(0)
        while ev is not None:
            if ev[0] == "msg":
                node.isolated(node.record, ev[1], ev[2])
            ev = node.next_event(0)
    assert node.stop.is_set() and node.write_failed and "No space" in node.write_failed
    assert node.run() == 1
    finals = [schemas.Decoder(world.ids).decode(p) for key, p in hub.published if key == keys.node_status("recorder")]
    assert finals[-1]["final"] and finals[-1]["counters"]["trace_write_failed"] == 1
    trace = open_trace(small_disk)
    assert sum(1 for _ in trace.records()) > 100 and trace.truncated
