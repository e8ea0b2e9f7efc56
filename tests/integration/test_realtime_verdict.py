"""A realtime run whose control loop cannot keep real time is not a pass.

Overloaded on purpose: a generated team of 100 robots at 100 Hz, 10,000 robot-ticks a second,
several times what two cores carry at ~0.25 ms of CPU each (at 40 Hz the loop now keeps up but
for a few per cent of its ticks, since the recorder no longer starves the channel).
`up` must exit 3 and the outcome must say what happened, in figures, without calling robots
"unobserved" whose states the trace holds. Before, such a run (patrol_world(200) at 20 Hz:
70-80 of 200 ticks solved) exited 0 with "outcome: complete, safe as recorded (r1 ... r200
... unobserved to the end)".
"""

import json

import pytest

from runtime_helpers import UpRun, expected_code

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_an_overloaded_realtime_loop_exits_3_and_says_why(tmp_path):
    from distrecon.world.generate import patrol_world, to_toml

    world = tmp_path / "overloaded.toml"
    world.write_text(to_toml(patrol_world(100, seed=1, rate=100.0)))
    with UpRun(str(world), tmp_path / "run", "--clock", "realtime", "--engine", "kinematic", "--duration", "5",
               "--no-report") as up:
        code, stdout, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    loop = m["loop"]
    assert loop["unsolved_share"] > loop["max_unsolved_share"] == 0.25, loop  # the overload happened
    assert loop["kept_real_time"] is False and code == expected_code(m) == 3, stdout[-2000:] + stderr[-2000:]
    line = next(ln for ln in stdout.splitlines() if ln.startswith("outcome: "))
    unsolved = loop["ticks"] - loop["ticks_solved"]
    assert line.startswith(f"outcome: the loop did not keep real time: {unsolved} of {loop['ticks']} ticks unsolved")
    assert f"{loop['commands_expired']} of {loop['commands_sent']} commands expired" in line
    assert f"{loop['watchdog_stops']} watchdog stops" in line and "loop latency p50" in line
    assert m["run_complete"] and m["unobserved_robots"] == {}  # every robot's states to the end
    assert "unobserved" not in line
