"""Metrics from hand-made traces: the windows are half-open and ground truth decides."""


import tomllib

import pytest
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


def write_trace(path, world_dict, gaps, dt=0.25, status_copies=1, r2_from=0, published=None):
    """A trace where the pair is `gaps[k]` apart at stamp k dt, with window events.
    status_copies: each tick's status written that often (a coordinator repeating a tick);
    r2_from: the first tick with a state of r2 (a robot seen late, as in realtime);
    published: the world's final `states_published` counter (None: no world status)."""
    from distrecon.world.load import parse_world
    text = toml_text(world_dict)
    world = parse_world(tomllib.loads(text), source="hand")
    path.mkdir(parents=True, exist_ok=True)
    with TraceWriter(path / "trace.mcap", ("r1", "r2")) as tw:
        tw.write("meta", meta_message(world, text))
        for k, gap in enumerate(gaps):
            t = k * dt
            tw.write(keys.state("r1"), schemas.robot_state("r1", k, t, [0, 0, 0], [0, 0, 0]))
            if k >= r2_from:
                tw.write(keys.state("r2"), schemas.robot_state("r2", k, t, [gap, 0, 0], [0, 0, 0]))
            if k == len(gaps) - 1:
                break  # the final state gets no control tick
            events = []
            if abs(t % 1.0) < 1e-9:
                events.append({"kind": "window_start", "window": int(t), "t": t, "t_max_trigger": t + 0.5,
                               "deadline": t + 1.0})
            for _ in range(status_copies):
                tw.write(keys.status(), {"schema": schemas.COORD_STATUS,
                                         "header": schemas.header("coordinator", k, t), "tick": k,
                                         "policy": "nominal", "window": None, "u_nom": [[0, 0], [0, 0]],
                                         "u": [[0, 0], [0, 0]], "qp": {"status": "solved", "fallback": False, "solve_ms": 0.1},
                                         "edges": [], "events": events})
        if published is not None:
            tw.write(keys.node_status("world"), schemas.node_status("world", "world", 1, t,
                                                                   {"states_published": published}, final=True))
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


def test_a_robot_unobserved_to_the_end_qualifies_the_safety_verdict():
    """A robot whose states stopped (a dead bridge: its robot drove on, unseen) is safe only as
    far as the trace has seen; one stale for a while mid-run and heard again is not."""
    from distrecon.analysis.metrics import outcome

    clean = {"run_complete": True, "safety_ok": True, "windows": [], "duration_s": 32.0}
    assert outcome(clean) == (0, "outcome: complete, safe, every judged window satisfied")
    mid = dict(clean, stale_robots={"r3": {"seconds": 4.5, "from_s": 12.5, "to_s": 17.0}})
    assert outcome(mid) == outcome(clean)
    dark = dict(clean, stale_robots={"r3": {"seconds": 19.8, "from_s": 12.2, "to_s": 32.0},
                                     "r1": {"seconds": 0.1, "from_s": 0.9, "to_s": 0.9}})
    assert outcome(dark) == (0, "outcome: complete, safe as recorded (r3 from t = 12.2 s unobserved to the end), "
                                "every judged window satisfied")
