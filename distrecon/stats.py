"""Percentiles as every report of distrecon spells them: p50 and p99, in milliseconds."""

from __future__ import annotations

import numpy as np


def p50_p99_ms(values, scale: float = 1e3) -> dict[str, float | None]:
    """{"p50_ms", "p99_ms"} of `values` (seconds by default; scale=1 for values already in ms),
    None for no values."""
    v = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float)
    if v.size == 0:
        return {"p50_ms": None, "p99_ms": None}
    p50, p99 = np.percentile(v, [50, 99]) * scale
    return {"p50_ms": float(p50), "p99_ms": float(p99)}
