"""The one-tick form of the run's state rule (cores.ticks.refusals, for a TeamState) gives each
robot the answer of the per-robot rule (cores.ticks.refusal), for any clock and history."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from distrecon.cores import ticks

TICK = st.integers(-1, 60)
TIME = st.floats(-1.0, 4.0, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(seq=st.integers(0, 60), stamp=TIME, run_time=st.floats(0.0, 3.0), lead=st.sampled_from([0.05, 0.25, 1.0]),
       last=st.lists(st.tuples(TICK, TIME), min_size=1, max_size=8))
def test_refusals_is_refusal_robot_by_robot(seq, stamp, run_time, lead, last):
    dt = 0.05
    last_seq = np.array([s for s, _ in last])
    last_stamp = np.array([t for _, t in last])
    codes = ticks.refusals(seq, stamp, dt, lead, run_time, last_seq, last_stamp)
    for i in range(len(last)):
        reason = ticks.refusal(seq, stamp, dt, lead, run_time=run_time, last_seq=int(last_seq[i]),
                               last_stamp=float(last_stamp[i]))
        assert (None if codes[i] == 0 else ticks.REFUSALS[codes[i] - 1]) == reason, i
