"""The outcome line's figures: a share that is not zero never reads 0%, a latency under 1 s is
in ms, and a run that ended early names the duration it was configured for (metrics.json's
duration_planned_s beside duration_s)."""

from helpers import two_robot_dict
from test_metrics import write_trace

from distrecon.analysis.metrics import compute_metrics, outcome


def breached_loop(**loop) -> dict:
    """Metrics of a complete, safe realtime run whose loop broke its bound."""
    base = {"ticks": 765, "ticks_solved": 765, "unsolved_share": 0.0, "commands_sent": 765, "commands_expired": 1,
            "expired_share": 1 / 765, "max_unsolved_share": 0.0, "watchdog_stops": 0, "latency_p50_ms": 3.04,
            "kept_real_time": False}
    return {"run_complete": True, "safety_ok": True, "windows": [], "windows_judged": 0, "loop": dict(base, **loop)}


def test_a_breach_of_a_zero_share_reads_as_one_and_a_millisecond_latency_in_ms():
    code, line = outcome(breached_loop())
    assert code == 3
    assert ("0 of 765 ticks unsolved (0%), 1 of 765 commands expired (0.13%; at most 0% each: "
            "runtime.max_unsolved_share), 0 watchdog stops, loop latency p50 3.0 ms") in line, line


def test_shares_near_the_ends_and_latencies_of_a_second_or_more():
    line = outcome(breached_loop(expired_share=1e-7, unsolved_share=0.9996, latency_p50_ms=1500.0))[1]
    assert "(99.9%)" in line and "(<0.01%;" in line and "loop latency p50 1.50 s" in line, line
    line = outcome(breached_loop(expired_share=0.25, unsolved_share=1.0))[1]
    assert "(100%)" in line and "(25%;" in line, line


def test_a_run_that_ended_early_names_its_configured_duration(tmp_path):
    d = two_robot_dict(policy="nominal", mode="periodic", length=1.0, t_max_trigger=0.5, rate=4.0)
    d["duration"] = 15.0
    metrics = compute_metrics(write_trace(tmp_path / "early", d, [2.0] * 9))  # states to t = 2 s, dt 0.25 s
    assert metrics["duration_planned_s"] == 15.0 and metrics["duration_s"] == 2.0
    code, line = outcome(metrics)
    assert code == 3 and "the run ended at 2.00 s of 15 s, before its duration" in line, line
