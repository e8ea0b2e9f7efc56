"""An overloaded realtime loop degrades, never stalls (issue 33).

The team of test_realtime_verdict.py, too large for real time on `up`'s shared host: 100 robots
at 40 Hz with the channel in the loop. Before, in 8 of 11 runs of 20 s the whole loop stopped
for 0.4-1.1 s at least once: the recorder, busy with its backlog, took the channel's messages
once per GIL switch interval (5 ms); the channel's queue towards it filled, its blocking puts
waited, and neither states reached the coordinator nor commands the world, so the world's
watchdog stopped every robot (100 or 200 watchdog stops a run). The run must go on to its end
with the robots commanded throughout, ticks missed and counted, and the trace whole."""

import json

import pytest

from runtime_helpers import UpRun

pytestmark = [pytest.mark.slow, pytest.mark.realtime]


def test_an_overloaded_realtime_loop_never_stops_the_team(tmp_path):
    from distrecon.world.generate import patrol_world, to_toml

    world = tmp_path / "overloaded.toml"
    world.write_text(to_toml(patrol_world(100, seed=1, rate=40.0)))
    with UpRun(str(world), tmp_path / "run", "--clock", "realtime", "--engine", "kinematic", "--duration", "10",
               "--no-report") as up:
        code, stdout, stderr = up.wait(timeout=300)
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    loop = m["loop"]
    assert loop["ticks_solved"] < loop["ticks"], loop  # overloaded: not every tick is solved
    # no moment without commands long enough for the world's watchdog (0.5 s): the loop went on
    assert loop["watchdog_stops"] == 0, (loop, stdout[-2000:])
    assert m["run_complete"] and m["states_unrecorded"] == 0 and m["unobserved_robots"] == {}
