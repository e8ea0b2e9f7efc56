"""`bench loop`'s floors: each target beside the best the loop's own measurements allow it."""

import pytest

from distrecon.studies.bench import TARGETS, floors


def loop_result() -> dict:
    """A `bench loop` result with made-up but consistent cells."""
    return {
        "machine": {"cpus": 2},
        "zenoh_round_trip": {"p50_ms": 0.1, "p99_ms": 0.2},
        "zenoh_round_trip_after_idle": {"p50_ms": 0.3, "p99_ms": 0.8},
        "realtime": {
            "N=5 shipped": {"latency_p50_ms": 7.0, "latency_p99_ms": 11.0, "deadline_misses": 0, "world_ticks": 200,
                            "coordinator_compute_ms_p50": 2.0, "coordinator_compute_ms_p99": 3.0, "hops": 4},
            "N=20 shipped": {"latency_p50_ms": 10.0, "latency_p99_ms": 24.0, "deadline_misses": 1, "world_ticks": 200,
                             "latency_steady_p50_ms": 9.0, "latency_steady_p99_ms": 14.0,
                             "coordinator_compute_ms_p50": 4.0, "coordinator_compute_ms_p99": 9.0, "hops": 4},
            "N=100 channel": {"deadline_misses": 3, "world_ticks": 200},
        },
        "lockstep_patrol5_kinematic": {"shipped": {"sim_seconds": 60.0, "sim_per_wall": 6.5,
                                                   "cpu_s": {"coordinator": 4.0, "channel": 2.8, "world": 1.5,
                                                             "recorder": 3.4, "agents/r1.r5": 2.3}}},
        "run": {"patrol5_kinematic": {"sim_seconds": 60.0, "sim_per_wall": 12.0, "assemble_solve_s": 0.7},
                "scale100_10s": {"sim_seconds": 10.0, "sim_per_wall": 1.5, "assemble_solve_s": 0.4},
                "imports_seconds": 0.6},
    }


def by_figure(rows):
    return {(r["cell"], r["figure"]): r for r in rows}


def test_every_target_has_a_row_and_the_bounds_follow_from_the_cells():
    rows = by_figure(floors(loop_result()))
    assert len(rows) == len(TARGETS)
    p50 = rows["realtime / N=5 shipped", "latency_p50_ms"]
    assert p50["bound"] == pytest.approx(2.0 + 4 * 0.15)  # the tick, then four hops at half the idle round trip
    assert (p50["met"], p50["bound_allows_target"]) == (False, False)
    p99 = rows["realtime / N=20 shipped", "latency_p99_ms"]
    assert p99["bound"] == pytest.approx(9.0 + 4 * 0.4) and p99["met"] and p99["bound_allows_target"]
    assert (p99["steady"], p99["steady_met"]) == (14.0, True)  # without the run's first second
    assert (p50["steady"], p50["steady_met"]) == (None, None)  # a cell without the figure: no verdict
    assert "steady" not in rows["realtime / N=20 shipped", "deadline_misses"]
    misses = rows["realtime / N=100 channel", "miss_fraction"]
    assert misses["measured"] == pytest.approx(0.015) and misses["met"] is False and misses["bound"] is None
    assert rows["realtime / N=20 shipped", "deadline_misses"]["met"] is False
    lock = rows["lockstep_patrol5_kinematic / shipped", "sim_per_wall"]
    assert lock["bound"] == pytest.approx(60.0 / (14.0 / 2))  # 14 CPU seconds on two cores
    assert lock["bound_allows_target"] is False
    run = rows["run / patrol5_kinematic", "sim_per_wall"]
    assert run["bound"] == pytest.approx(60.0 / 1.3) and run["bound_allows_target"] is False
    assert rows["run / scale100_10s", "sim_per_wall"]["bound"] == pytest.approx(10.0)
    assert rows["run / scale100_10s", "sim_per_wall"]["bound_allows_target"] is True


def test_without_the_idle_round_trip_the_back_to_back_one_bounds_the_hops():
    loop = loop_result()
    del loop["zenoh_round_trip_after_idle"]
    p50 = by_figure(floors(loop))["realtime / N=5 shipped", "latency_p50_ms"]
    assert p50["bound"] == pytest.approx(2.0 + 4 * 0.05)


def test_the_busiest_process_bounds_lockstep_when_the_cores_do_not():
    loop = loop_result()
    loop["machine"]["cpus"] = 16
    lock = by_figure(floors(loop))["lockstep_patrol5_kinematic / shipped", "sim_per_wall"]
    assert lock["bound"] == pytest.approx(60.0 / 4.0)


def test_missing_cells_give_no_bound_and_no_verdict():
    rows = floors({"machine": {"cpus": 2}})
    assert len(rows) == len(TARGETS)
    assert all(r["measured"] is None and r["met"] is None and r["bound"] is None for r in rows)


def test_cpu_per_robot_tick_is_all_processes_cpu_over_robots_times_ticks_due():
    from distrecon.studies.bench import cpu_per_robot_tick_ms

    m = {"n_robots": 100, "duration_s": 15.0, "nodes": {"world": {"cpu_s": 1.0}, "coordinator": {"cpu_s": 2.0},
                                                        "recorder": {"cpu_s": 3.0}}}
    assert cpu_per_robot_tick_ms(m, 0.05) == pytest.approx(1e3 * 6.0 / (100 * 300))
    m["nodes"]["agents/r1.r25"] = {"ticks_answered": 1}  # a process that did not say: no figure, not a low one
    assert cpu_per_robot_tick_ms(m, 0.05) is None


def test_bench_loop_refuses_an_unknown_cell_before_any_work():
    from distrecon.studies.bench import DEFAULT_CELLS, loop

    assert "lock1000" not in DEFAULT_CELLS  # opt-in: ~15 s of a 2-core host
    with pytest.raises(ValueError, match="unknown bench loop cells nope"):
        loop(cells=("lock5", "nope"))


def test_cpu_per_robot_tick_after_start_leaves_out_each_process_start_up():
    from distrecon.studies.bench import cpu_per_robot_tick_after_start_ms

    m = {"n_robots": 5, "duration_s": 60.0, "nodes": {"world": {"cpu_s": 1.5, "cpu_start_s": 0.5},
                                                      "coordinator": {"cpu_s": 2.0, "cpu_start_s": 1.0}}}
    assert cpu_per_robot_tick_after_start_ms(m, 0.05) == pytest.approx(1e3 * 2.0 / (5 * 1200))
