"""The garbage collector's pauses in a process's loop: measured, and kept short.

CPython stops a thread for every collection; a full (generation 2) one walks every tracked
object, the modules, the world and the Zenoh and numpy state a process builds at start
included. `settle()`, called once a node's setup is done, moves everything alive then into the
permanent generation (`gc.freeze`): later collections walk only what the loop itself
allocated. `GcPauses` times every collection through `gc.callbacks`, for the node's status
(`gc_collections`, `gc_pause_ms_max`, `gc_pause_ms_total`): a realtime loop's tail latency
can then be told apart from a collector's pause.
"""

from __future__ import annotations

import gc
import time


class GcPauses:
    """Every collection of this process timed (installed once per process)."""

    def __init__(self):
        self.collections = 0
        self.max_s = 0.0
        self.total_s = 0.0
        self._started: float | None = None
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._started = time.perf_counter()
        elif self._started is not None:
            pause = time.perf_counter() - self._started
            self._started = None
            self.collections += 1
            self.total_s += pause
            self.max_s = max(self.max_s, pause)

    def reset(self) -> None:
        self.collections, self.max_s, self.total_s = 0, 0.0, 0.0

    def counters(self) -> dict[str, float]:
        return {"gc_collections": self.collections, "gc_pause_ms_max": round(self.max_s * 1e3, 3),
                "gc_pause_ms_total": round(self.total_s * 1e3, 1)}


_PAUSES: GcPauses | None = None


def pauses() -> GcPauses:
    """This process's GcPauses, installed on first use."""
    global _PAUSES
    if _PAUSES is None:
        _PAUSES = GcPauses()
    return _PAUSES


_SETTLED = False


def settle() -> None:
    """Setup is done: collect once, then exempt everything alive from later collections (once
    per process: a process is one node, or in tests several over a MemoryBus)."""
    global _SETTLED
    if not _SETTLED:
        _SETTLED = True
        gc.collect()
        gc.freeze()
        pauses().reset()  # the loop's pauses, not setup's
