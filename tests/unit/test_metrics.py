"""Metrics from hand-made traces: the windows are half-open and ground truth decides."""


import json
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from helpers import two_robot_dict

from distrecon.analysis.metrics import compute_metrics
from distrecon.protocol import keys, schemas
from distrecon.protocol.trace import TraceWriter, meta_message, open_trace


def toml_text(d: dict) -> str:
    """A world dict back to TOML text (enough for the test worlds)."""
    import json

    def value(v):
        return json.dumps(v) if not isinstance(v, bool) else str(v).lower()

    lines = []
    def table(prefix, d):
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and k != "robots"}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {value(v)}")
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)
    table("", d)
    for r in d["robots"]:
        lines.append("[[robots]]")
        lines += [f"{k} = {value(v)}" for k, v in r.items()]
    return "\n".join(lines) + "\n"


def write_trace(path, world_dict, gaps, dt=0.25, status_copies=1, r2_from=0, published=None, r2_until=None,
                clock=None, solved=lambda k: True, stale=(), world_counters=None, extra=None):
    """A trace where the pair is `gaps[k]` apart at stamp k dt, with window events.
    status_copies: each tick's status written that often (a coordinator repeating a tick);
    r2_from, r2_until: the first and last tick with a state of r2 (a robot seen late, as in
    realtime; one whose states stopped, as a dead bridge's); published: the world's final
    `states_published` counter (None: no world status); clock: the recorder's clock (the trace's
    meta); solved(k): whether tick k has a coordinator status; stale: robots every status
    lists as planned around without a fresh state; world_counters: more of the world's counters;
    extra(k, t): more (topic, message) records written after tick k's states."""
    from distrecon.world.load import parse_world
    text = toml_text(world_dict)
    world = parse_world(tomllib.loads(text), source="hand")
    path.mkdir(parents=True, exist_ok=True)
    with TraceWriter(path / "trace.mcap", ("r1", "r2")) as tw:
        tw.write("meta", meta_message(world, text, **({"clock": clock} if clock else {})))
        for k, gap in enumerate(gaps):
            t = k * dt
            tw.write(keys.state("r1"), schemas.robot_state("r1", k, t, [0, 0, 0], [0, 0, 0]))
            if k >= r2_from and (r2_until is None or k <= r2_until):
                tw.write(keys.state("r2"), schemas.robot_state("r2", k, t, [gap, 0, 0], [0, 0, 0]))
            for topic, msg in (extra(k, t) if extra else ()):
                tw.write(topic, msg)
            if k == len(gaps) - 1:
                break  # the final state gets no control tick
            events = []
            if abs(t % 1.0) < 1e-9:
                events.append({"kind": "window_start", "window": int(t), "t": t, "t_max_trigger": t + 0.5,
                               "deadline": t + 1.0})
            for _ in range(status_copies if solved(k) or events else 0):
                tw.write(keys.status(), {"schema": schemas.COORD_STATUS,
                                         "header": schemas.header("coordinator", k, t), "tick": k,
                                         "policy": "nominal", "window": None, "u_nom": [[0, 0], [0, 0]],
                                         "u": [[0, 0], [0, 0]], "qp": {"status": "solved", "fallback": False, "solve_ms": 0.1},
                                         "edges": [], "events": events, **({"stale": list(stale)} if stale else {})})
        if published is not None or world_counters:
            counters = dict(world_counters or {}, **({"states_published": published} if published is not None else {}))
            tw.write(keys.node_status("world"), schemas.node_status("world", "world", 1, t, counters, final=True))
    return open_trace(path)


def test_a_contact_at_the_deadline_belongs_to_the_next_window(tmp_path):
    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 2.0
    gaps = [5.0, 5.0, 5.0, 5.0, 2.0, 2.0, 5.0, 5.0, 5.0]  # in range at t = 1.0 and 1.25 only
    m = compute_metrics(write_trace(tmp_path, d, gaps))
    w0, w1 = m["windows"]
    assert w0["satisfied"] is False and w0["edges"][0]["connected_at"] is None
    assert w1["satisfied"] is True and w1["edges"][0]["connected_at"] == 1.0
    assert m["joint_connectivity_ok"] is False
    assert m["min_pair_distance"] == 2.0 and m["safety_ok"]


def test_an_unsafe_approach_is_reported(tmp_path):
    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 1.0
    m = compute_metrics(write_trace(tmp_path, d, [5.0, 1.0, 0.2, 1.0, 2.0]))
    assert m["min_pair_distance"] == 0.2 and m["safety_ok"] is False


def test_a_repeated_tick_is_counted_once(tmp_path):
    """A coordinator answers a repeated tick again, status included: one solve per tick."""
    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 1.0
    gaps = [5.0, 5.0, 2.0, 2.0, 5.0]
    once = compute_metrics(write_trace(tmp_path / "once", d, gaps))
    twice = compute_metrics(write_trace(tmp_path / "twice", d, gaps, status_copies=2))
    assert once["qp"]["solves"] == twice["qp"]["solves"] == 4
    assert once["qp"]["assemble_solve_s"] == twice["qp"]["assemble_solve_s"] == pytest.approx(4 * 0.1e-3)
    assert once["windows"] == twice["windows"]


def test_initial_connectivity_is_judged_once_every_robot_is_seen(tmp_path):
    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 1.0
    m = compute_metrics(write_trace(tmp_path, d, [2.0] * 5, r2_from=1))
    assert m["initially_connected"] is True


def test_a_run_cut_short_is_not_complete(tmp_path):
    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 2.0
    assert compute_metrics(write_trace(tmp_path / "full", d, [5.0] * 9))["run_complete"] is True
    assert compute_metrics(write_trace(tmp_path / "cut", d, [5.0] * 5))["run_complete"] is False


def test_states_the_trace_lacks_are_counted_and_fail_a_lockstep_outcome(tmp_path):
    """The world says how many states it published; a trace with fewer lost some on the way
    (a recorder's transport closed under load): loud in lockstep, reported in realtime."""
    from distrecon.analysis.metrics import outcome

    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 1.0
    gaps = [5.0] * 5
    assert compute_metrics(write_trace(tmp_path / "none", d, gaps))["states_unrecorded"] is None
    whole = compute_metrics(write_trace(tmp_path / "whole", d, gaps, published=10))
    assert whole["states_unrecorded"] == 0
    lossy = compute_metrics(write_trace(tmp_path / "lossy", d, gaps, published=13))
    assert lossy["states_unrecorded"] == 3
    code, line = outcome(dict(lossy, run={"clock": "lockstep"}))
    assert code == 3 and "lacks 3 of the robot states" in line
    assert outcome(dict(lossy, run={"clock": "realtime"}))[0] == outcome(dict(whole, run={"clock": "lockstep"}))[0]


def test_a_robot_unobserved_to_the_end_qualifies_the_safety_verdict(tmp_path):
    """A robot whose states stopped (a dead bridge: its robot drove on, unseen) is safe only as
    far as the trace has seen; one the coordinator planned around as stale to the end (a loop
    that fell behind) while the trace holds its states is observed: the verdict is plain."""
    from distrecon.analysis.metrics import outcome

    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 2.0
    gaps = [2.0] * 9  # in range: every window satisfied
    clean = compute_metrics(write_trace(tmp_path / "clean", d, gaps))
    assert outcome(clean) == (0, "outcome: complete, safe, every judged window satisfied")
    stale = compute_metrics(write_trace(tmp_path / "stale", d, gaps, stale=("r1", "r2")))
    assert stale["stale_robots"]["r2"]["to_s"] == 1.75 and stale["unobserved_robots"] == {}
    assert outcome(stale) == outcome(clean)
    dark = compute_metrics(write_trace(tmp_path / "dark", d, gaps, r2_until=2))
    assert dark["unobserved_robots"] == {"r2": 0.5}
    assert outcome(dark) == (0, "outcome: complete, safe as recorded (r2 from t = 0.5 s unobserved to the end), "
                                "every judged window satisfied")
    late = compute_metrics(write_trace(tmp_path / "late", d, gaps, r2_until=6))  # 1.5 s: within DARK_AT_END
    assert late["unobserved_robots"] == {} and outcome(late) == outcome(clean)


@pytest.mark.parametrize("ticks, solved, sent, expired, share, unsolved_share, expired_share, kept", [
    (300, 300, 1500, 0, 0.25, 0.0, 0.0, True),          # every tick solved, nothing expired
    (200, 133, 26600, 0, 0.25, 0.335, 0.0, False),      # patrol_world(200) on 2 cores: a third unsolved
    (100, 75, 375, 0, 0.25, 0.25, 0.0, True),           # at the bound: kept
    (100, 74, 370, 0, 0.25, 0.26, 0.0, False),          # one tick past it
    (100, 100, 500, 200, 0.25, 0.0, 0.4, False),        # every tick solved, 40% of the commands expired
    (100, 100, 500, 900, 0.25, 0.0, 1.0, False),        # a counter beyond what was sent: at most all of it
    (0, 0, 0, 0, 0.25, 0.0, 0.0, True),                 # nothing due (a run that ended at once)
    (50, 60, 100, 0, 0.0, 0.0, 0.0, True),              # repeated ticks do not make the share negative
    (50, 0, 0, 0, 0.9, 1.0, 0.0, False),                # no tick solved at all
    (100, 100, 500, -10**15, 0.25, 0.0, 0.0, True),     # a negative counter (a peer's) counts as none
])
def test_the_real_time_verdict_known_answers(ticks, solved, sent, expired, share, unsolved_share, expired_share,
                                             kept):
    from distrecon.analysis.metrics import kept_real_time

    v = kept_real_time(ticks, solved, sent, expired, share)
    assert v["unsolved_share"] == pytest.approx(unsolved_share) and v["expired_share"] == pytest.approx(expired_share)
    assert v["kept_real_time"] is kept


def test_a_realtime_trace_that_fell_behind_fails_its_outcome_with_the_figures(tmp_path):
    """Half the ticks unsolved and commands expired: exit 3, and the outcome says so in figures;
    the same states in lockstep, or with every tick solved, are a pass."""
    from distrecon.analysis.metrics import outcome

    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5, rate=4.0)
    d["duration"] = 4.0
    gaps = [2.0] * 17  # ticks 0..15, dt 0.25 s; in range: every window satisfied
    behind = compute_metrics(write_trace(tmp_path / "behind", d, gaps, clock="realtime", solved=lambda k: k % 2 == 0,
                                         world_counters={"rejected.expired": 3, "watchdog_stops": 2,
                                                         "latency_p50_ms": 1500.0}))
    loop = behind["loop"]
    assert (loop["ticks"], loop["ticks_solved"], loop["commands_sent"], loop["commands_expired"]) == (16, 8, 16, 3)
    assert loop["kept_real_time"] is False and loop["max_unsolved_share"] == 0.25
    code, line = outcome(behind)
    assert code == 3
    assert line == ("outcome: the loop did not keep real time: 8 of 16 ticks unsolved (50%), 3 of 16 commands "
                    "expired (19%; at most 25% each: runtime.max_unsolved_share), 2 watchdog stops, loop latency "
                    "p50 1.50 s")
    kept = compute_metrics(write_trace(tmp_path / "kept", d, gaps, clock="realtime"))
    assert kept["loop"]["kept_real_time"] is True and outcome(kept)[0] == 0
    lockstep = compute_metrics(write_trace(tmp_path / "lockstep", d, gaps, clock="lockstep", solved=lambda k: k % 2 == 0))
    assert lockstep["loop"] is None and outcome(lockstep)[0] == 0
    d["runtime"] = {"max_unsolved_share": 0.6}  # the world's own bound
    lenient = compute_metrics(write_trace(tmp_path / "lenient", d, gaps, clock="realtime", solved=lambda k: k % 2 == 0))
    assert lenient["loop"]["kept_real_time"] is True and outcome(lenient)[0] == 0


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_a_state_the_run_refuses_is_left_out_of_the_metrics_and_counted(tmp_path, clock):
    """Issue 36: one state of r2 stamped 500 s ahead (its tick plausible), which the coordinator
    refuses, made a 4 s run's metrics say 504 s, its loop 2016 ticks, r1 unobserved and the
    outcome exit 3; one of r1 stamped 500 s behind made it 'seen' at t < 0. The trace keeps
    both; the metrics leave them out by the run's own rule (cores.ticks.refusal) and count them."""
    from distrecon.analysis.metrics import outcome

    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5, rate=4.0)
    d["duration"] = 4.0
    gaps = [2.0] * 17  # ticks 0..15, dt 0.25 s; in range: every window satisfied

    def garbage(k, t):
        if k == 8:
            yield keys.state("r2"), schemas.robot_state("r2", k + 1, t + 500.0, [0.1, 0, 0], [0, 0, 0])
        if k == 10:
            yield keys.state("r1"), schemas.robot_state("r1", k + 1, t - 500.0, [1.9, 0, 0], [0, 0, 0])

    m = compute_metrics(write_trace(tmp_path, d, gaps, clock=clock, extra=garbage))
    assert m["duration_s"] == 4.0 and m["run_complete"] is True
    assert m["states_refused"] == 2 and m["states_refused_reasons"] == {"stamp_ahead": 1, "stamp_behind": 1}
    assert m["min_pair_distance"] == 2.0 and m["unobserved_robots"] == {}
    if clock == "realtime":
        assert m["loop"]["ticks"] == 16 and m["loop"]["kept_real_time"] is True
    code, line = outcome(m)
    assert code == 0
    assert line.endswith("; 2 robot states of the trace left out, as the run refuses them (stamp_ahead 1, "
                         "stamp_behind 1)"), line
    clean = compute_metrics(write_trace(tmp_path / "clean", d, gaps, clock=clock))
    assert clean["states_refused"] == 0 and "left out" not in outcome(clean)[1]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(clock=st.sampled_from(["realtime", "lockstep"]),
       garbage=st.lists(st.tuples(st.integers(0, 15), st.integers(0, 10**6), st.floats(-1e5, 1e5)), max_size=6))
def test_no_state_the_decoder_accepts_stretches_the_run_or_is_left_out_uncounted(clock, garbage):
    """States of r2 of any seq and stamp inside the decoder's bounds (Limits.for_world: seq up
    to 10^6, |stamp| up to 1e5 s) among a clean 4 s trace: the run still lasts 4 s, give or take
    what the rule lets through (a state at most state_timeout ahead), every state stamped or
    numbered beyond that is counted as refused, and r1 is observed to the end."""
    import tempfile

    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5, rate=4.0)
    d["duration"] = 4.0
    gaps = [2.0] * 17  # ticks 0..15, dt 0.25 s

    def extra(k, t):
        for at, seq, stamp in garbage:
            if at == k:
                yield keys.state("r2"), schemas.robot_state("r2", seq, stamp, [2.0, 0, 0], [0, 0, 0])

    with tempfile.TemporaryDirectory() as tmp:
        trace = write_trace(Path(tmp), d, gaps, clock=clock, extra=extra)
        m = compute_metrics(trace)
    dt, lead = trace.world.control.dt, trace.world.runtime.state_timeout
    slack = max(lead, dt) + dt
    assert 4.0 <= m["duration_s"] <= 4.0 + slack
    beyond = sum(1 for at, seq, stamp in garbage
                 if not (at * dt - slack <= stamp <= at * dt + slack) or seq > at + (lead + dt) / dt + 1)
    assert m["states_refused"] >= beyond
    if clock == "realtime":
        assert m["loop"]["ticks"] <= 16 + math.ceil(slack / dt)
    assert "r1" not in m["unobserved_robots"]


def test_up_records_how_supervision_ended_beside_the_traces_verdict(tmp_path):
    """A run/end before the duration: up's record says the run's owner ended it, the trace says
    the run is not complete, and no field says otherwise (one truth: run_complete)."""
    from distrecon.launch.up import Supervised, report

    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5)
    d["duration"] = 2.0
    write_trace(tmp_path, d, [5.0] * 5)  # states to t = 1.0 s of 2.0
    sup = Supervised("two-1", "realtime", None, False, True, {"world": "exit code 0"}, {}, 1.0, [])
    code = report(tmp_path, sup, print_summary=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert code == 3 and m["run_complete"] is False and m["duration_s"] == 1.0
    assert m["run"]["stopped_by"] == "run_end"
    assert not [k for k in m["run"] if "complete" in k]  # completeness is said once, at the top
    assert Supervised("x", "realtime", "process world died", False, True, {}, {}, None, []).stopped_by == "failure"
    assert Supervised("x", "realtime", None, True, False, {}, {}, None, []).stopped_by == "interrupt"
