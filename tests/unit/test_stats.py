"""The team-vectorised rolling windows the coordinator's delay estimates rest on, against numpy
on the same samples."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from distrecon.stats import RollingWindows

samples = st.lists(st.tuples(st.integers(0, 4), st.floats(0.0, 10.0)), max_size=200)


@settings(max_examples=200, deadline=None)
@given(samples, st.integers(1, 9))
def test_median_and_maximum_are_those_of_each_series_last_window(pushes, window):
    roll = RollingWindows(5, window)
    series = [[] for _ in range(5)]

    def check(fallback):
        median, maximum = roll.median(fallback), roll.maximum(fallback)
        for i, values in enumerate(series):
            last = values[-window:]
            assert median[i] == (np.median(last) if last else fallback[i])
            assert maximum[i] == (max(last) if last else fallback[i])

    for k, (i, value) in enumerate(pushes):
        roll.push(i, value)
        series[i].append(value)
        if k % 3 == 0:  # asked between pushes too (and twice, another fallback): nothing kept goes stale
            check(np.full(5, -1.0))
    check(np.arange(5, dtype=float) - 10.0)
    np.testing.assert_array_equal(roll.has(), [bool(v) for v in series])
    roll.clear()
    np.testing.assert_array_equal(roll.median(np.arange(5.0)), np.arange(5.0))
    np.testing.assert_array_equal(roll.maximum(np.arange(5.0)), np.arange(5.0))


def test_percentiles_of_a_deque_a_generator_and_an_array_agree():
    from collections import deque

    import numpy as np

    from distrecon.stats import p50_p99_ms

    values = [0.001 * i for i in range(1, 501)]
    expect = p50_p99_ms(np.array(values))
    assert p50_p99_ms(deque(values, maxlen=1000)) == expect == p50_p99_ms(v for v in values)
    assert p50_p99_ms(deque()) == {"p50_ms": None, "p99_ms": None} == p50_p99_ms(iter(()))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.dictionaries(st.integers(0, 4), st.floats(0.0, 10.0), max_size=5), max_size=60),
       st.integers(1, 9))
def test_a_batch_of_pushes_is_those_pushes_one_by_one(batches, window):
    """push_many (one sample for several series at once, as the coordinator takes a tick's
    states) leaves the windows as the same pushes one at a time."""
    many, one = RollingWindows(5, window), RollingWindows(5, window)
    fallback = np.full(5, -1.0)
    for batch in batches:
        many.push_many(np.array(list(batch), dtype=np.int64), np.array(list(batch.values()), dtype=float))
        for i, value in batch.items():
            one.push(i, value)
        np.testing.assert_array_equal(many.median(fallback), one.median(fallback))
        np.testing.assert_array_equal(many.maximum(fallback), one.maximum(fallback))
        np.testing.assert_array_equal(many.has(), one.has())
