"""Team messages end to end (protocol/team.py): `up` with runtime.aux = direct sends a tick's
states, commands and nominals as team messages over real Zenoh sessions; the trace holds them as
they came, every reader sees per-robot records, and lockstep `up` still gives the trace of `run`
(which writes per-robot messages), control message for control message."""

import collections
import json
import subprocess
import sys

import pytest
from runtime_helpers import DIRECT, SHORT, WORLDS, UpRun, assert_same_messages, control_messages, same

from test_trace_schemas import check_trace

from distrecon.protocol import keys
from distrecon.protocol.trace import raw_records

pytestmark = pytest.mark.slow


def test_up_with_team_messages_gives_the_trace_of_run(tmp_path):
    with UpRun("patrol5.toml", tmp_path / "up", *DIRECT, *SHORT, "--no-report") as up:
        code, stdout, stderr = up.wait()
    assert code == 0, stderr
    proc = subprocess.run([sys.executable, "-m", "distrecon", "run", str(WORLDS / "patrol5.toml"), "--out",
                           str(tmp_path / "run"), "-q", *DIRECT, *SHORT], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    # what crossed the wire: one TeamState a tick, one TeamCommand a tick, team nominals; no per-robot ones
    kinds = collections.Counter(keys.kind(topic)[0] for topic, _ in raw_records(tmp_path / "up" / "trace.mcap"))
    ticks = 34 * 20
    assert kinds["team_state"] == ticks + 1 and kinds["team_cmd"] == ticks and kinds["team_nominal"] >= ticks
    assert kinds["state"] == kinds["cmd"] == kinds["nominal"] == 0
    a, b = control_messages(tmp_path / "run" / "trace.mcap"), control_messages(tmp_path / "up" / "trace.mcap")
    assert_same_messages(a, b)
    assert keys.state("r1") in a and keys.cmd("r5") in a and keys.nominal("r3") in a
    m_up, m_run = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("up", "run"))
    assert m_up["safety_ok"] and m_up["run_complete"] and m_up["windows"][0]["satisfied"]
    for key in ("safety_ok", "min_pair_distance", "windows", "windows_judged", "windows_satisfied"):
        assert same(m_run[key], m_up[key]), key
    # read by a tool not ours: jsonschema validates every team record on its channel
    seen = check_trace(tmp_path / "up" / "trace.mcap")
    assert seen["TeamState"] == kinds["team_state"] and seen["TeamCommand"] == kinds["team_cmd"]
