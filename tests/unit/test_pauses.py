"""The collector's pauses: timed for the node's status, and setup's objects frozen out of them."""

from __future__ import annotations

import gc

from distrecon.nodes import pauses


def test_every_collection_is_timed_and_counted():
    timer = pauses.GcPauses()
    try:
        gc.collect()
        gc.collect(0)
        c = timer.counters()
        assert c["gc_collections"] == 2
        assert 0 < c["gc_pause_ms_max"] <= c["gc_pause_ms_total"] + 0.05  # rounded to 3 and 1 decimals
        timer.reset()
        assert timer.counters() == {"gc_collections": 0, "gc_pause_ms_max": 0.0, "gc_pause_ms_total": 0.0}
    finally:
        gc.callbacks.remove(timer._on_gc)


def test_settling_freezes_what_setup_built_and_counts_only_the_loops_pauses():
    built = [[i] for i in range(10_000)]  # a process's setup: objects alive from now on
    pauses.settle()
    assert gc.get_freeze_count() >= len(built)
    assert pauses.pauses().counters()["gc_collections"] <= 1  # the settling collection is not the loop's
