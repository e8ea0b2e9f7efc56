"""bench shards --up: the WORLD:M,... argument and an end-to-end cell's figures from a run's
metrics (known answers; the runs themselves are the benchmark's, not a test's)."""

from __future__ import annotations

import pytest

from distrecon.studies import shards


def test_the_up_argument_is_a_world_and_shard_counts():
    assert shards.parse_up("scale1000:4") == ("scale1000", [4])
    assert shards.parse_up("scale1000:1,4") == ("scale1000", [1, 4])
    assert shards.parse_up("/w/a:b.toml:2") == ("/w/a:b.toml", [2])  # the last colon separates
    for bad in ("scale1000", ":4", "scale1000:", "scale1000:4,", "scale1000:-1", "scale1000:x"):
        with pytest.raises(ValueError, match="--up must be WORLD:M"):
            shards.parse_up(bad)


def test_an_up_cell_reports_every_process_and_each_shard():
    node = {"cpu_s": 3.0, "cpu_start_s": 1.0, "ticks": 40, "tick_compute_ms_p50": 5.0, "tick_compute_ms_p99": 9.0}
    metrics = {"nodes": {"coordinator/0": node, "coordinator/1": {**node, "cpu_s": 2.0}, "world": {"cpu_s": 1.5},
                         "recorder": {"cpu_s": 1.0, "cpu_start_s": 0.5}},
               "run": {"wall_s": 4.0, "stopped_by": "run_end", "restarts": {}}, "run_complete": True,
               "duration_s": 2.0, "qp": {"p50_ms": 1.0, "p99_ms": 2.0, "fallbacks": 0},
               "min_pair_distance": 1.2, "safety_radius": 0.4, "safety_ok": True, "mean_control_deviation": 0.1}
    c = shards.up_cell(metrics, 2, 0)
    assert c["wall_s"] == 4.0 and c["sim_per_wall"] == 0.5 and c["cpu_total_s"] == 7.5
    assert c["cpu_after_start_s"] == {"coordinator/0": 2.0, "coordinator/1": 1.0, "recorder": 0.5, "world": None}
    assert list(c["coordinators"]) == ["coordinator/0", "coordinator/1"]
    assert c["coordinators"]["coordinator/1"] == {"ticks": 40, "tick_compute_ms_p50": 5.0, "tick_compute_ms_p99": 9.0,
                                                  "cpu_s": 2.0}
    assert c["safety"] == {"min_pair_distance_m": 1.2, "safety_radius_m": 0.4, "ok": True}
    one = shards.up_cell({**metrics, "nodes": {"coordinator": node}}, 1, 0)
    assert list(one["coordinators"]) == ["coordinator"]  # M = 1: the one coordinator
