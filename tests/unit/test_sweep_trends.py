"""The paper's sweep trends (analysis.claims.sweep_trends): Spearman over every run of a slice,
known answers on rows built by hand."""

import pytest

from distrecon.analysis.claims import sweep_trends, trends_markdown


def rows(dev_of, robots=(3, 5, 8), windows=(20.0, 30.0, 40.0), configs=3):
    """Sweep rows with deviation dev_of(n, T, c)."""
    return [{"n_robots": n, "window": T, "config": c, "mean_control_deviation": dev_of(n, T, c)}
            for n in robots for T in windows for c in range(configs)]


def test_trends_that_hold_beyond_the_spread_are_called():
    s1, s2 = sweep_trends(rows(lambda n, T, c: 0.01 * n - 0.001 * T + 0.001 * c))
    assert s1.held is True and s2.held is True
    slice0 = s1.measured["slices"][0]
    assert slice0["spearman_rho"] > 0.8 and slice0["p"] < 0.05
    assert [v["runs"] for v in slice0["values"]] == [3, 3, 3]
    assert slice0["values"][0]["min"] <= slice0["values"][0]["mean"] <= slice0["values"][0]["max"]


def test_an_opposite_trend_is_not_held_and_noise_is_not_called():
    s1, s2 = sweep_trends(rows(lambda n, T, c: -0.01 * n + 0.001 * T))
    assert s1.held is False and s2.held is False
    # within each configuration the order along n is mixed: no trend to call
    mixed = {(3, 0): 0.02, (5, 0): 0.03, (8, 0): 0.01, (3, 1): 0.03, (5, 1): 0.01, (8, 1): 0.02,
             (3, 2): 0.01, (5, 2): 0.03, (8, 2): 0.02}
    s1, _ = sweep_trends(rows(lambda n, T, c: mixed[(n, c)]))
    assert s1.held is None and "not significant" in s1.why


def test_a_trend_inside_every_configuration_is_called_although_their_spread_is_larger():
    """Blocked by configuration (Page's test): layouts that differ by more than the effect do
    not hide an effect each layout shows."""
    offset = [0.0, 0.05, 0.10]
    s1, _ = sweep_trends(rows(lambda n, T, c: offset[c] + 1e-4 * n))
    assert s1.held is True and all(s["test"] == "page" for s in s1.measured["slices"])
    assert all(s["spearman_rho"] < 0.5 for s in s1.measured["slices"])  # pooled, the spread swamps it


def test_one_value_per_axis_is_not_measurable_and_failed_runs_are_ignored():
    r = rows(lambda n, T, c: 0.01 * n, windows=(30.0,))
    r.append({"n_robots": 4, "window": 30.0, "config": 0, "mean_control_deviation": None})
    s1, s2 = sweep_trends(r)
    assert s1.held is True and s2.held is None and "two or more values" in s2.why
    table = trends_markdown([s1, s2])
    assert "rises with the team size" in table and "not shown" in table


@pytest.mark.parametrize("varied", [0.3, 0.5])
def test_varied_keys_make_their_own_slices(varied):
    r = [dict(x, vary={"reconnection.c": varied}) for x in rows(lambda n, T, c: 0.01 * n + c * 1e-4)]
    s1, _ = sweep_trends(r)
    assert all(s["vary"] == {"reconnection.c": varied} for s in s1.measured["slices"])


def test_three_runs_in_order_are_not_a_trend():
    """One configuration, three windows, deviation falling: the exact one-sided p is 1/6."""
    _, s2 = sweep_trends(rows(lambda n, T, c: 1.0 / T, robots=(5,), configs=1))
    (only,) = s2.measured["slices"]
    assert only["test"] == "kendall" and only["p"] == pytest.approx(1 / 6) and s2.held is None
