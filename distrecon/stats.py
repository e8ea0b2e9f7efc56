"""Percentiles as every report of distrecon spells them: p50 and p99, in milliseconds."""

from __future__ import annotations

import numpy as np


def p50_p99_ms(values, scale: float = 1e3) -> dict[str, float | None]:
    """{"p50_ms", "p99_ms"} of `values` (seconds by default; scale=1 for values already in ms),
    None for no values."""
    v = (np.asarray(values, dtype=float) if isinstance(values, np.ndarray)
         else np.fromiter(values, dtype=float, count=len(values)) if hasattr(values, "__len__")
         else np.fromiter(values, dtype=float))
    if v.size == 0:
        return {"p50_ms": None, "p99_ms": None}
    p50, p99 = np.percentile(v, [50, 99]) * scale
    return {"p50_ms": float(p50), "p99_ms": float(p99)}


class RollingWindows:
    """The last `window` samples of each of `n` series, in one (n, window) array: medians and
    maxima for the whole team in one vectorised call (a per-robot np.median costs tens of us
    each: at N = 100 it was most of a coordinator tick)."""

    def __init__(self, n: int, window: int):
        self._buf = np.full((n, window), np.nan)
        self._count = np.zeros(n, dtype=np.int64)
        self._medians: np.ndarray | None = None  # (n,) of the samples as they are (None: pushed since)
        self._maxima: np.ndarray | None = None

    def push(self, i: int, value: float) -> None:
        self._buf[i, self._count[i] % self._buf.shape[1]] = value
        self._count[i] += 1
        self._medians = self._maxima = None

    def push_many(self, idx: np.ndarray, values: np.ndarray) -> None:
        """One sample for each series in idx (distinct indices), values (len(idx),)."""
        idx = np.asarray(idx, dtype=np.int64)
        if len(idx):
            self._buf[idx, self._count[idx] % self._buf.shape[1]] = values
            self._count[idx] += 1
            self._medians = self._maxima = None

    def has(self) -> np.ndarray:
        """(n,) bool: the series with at least one sample."""
        return self._count > 0

    def median(self, fallback: np.ndarray) -> np.ndarray:
        """(n,) the median of each series' window; fallback[i] where series i has no sample.
        Computed once per change of the samples (a tick asks several times)."""
        if self._medians is None:
            w = self._buf.shape[1]
            if self._count.min() >= w:  # every window full (the steady state): one index for all rows
                ordered = np.sort(self._buf, axis=1)
                self._medians = 0.5 * (ordered[:, (w - 1) // 2] + ordered[:, w // 2])
            else:
                self._medians = np.full(len(self._count), np.nan)
                has = self.has()
                if has.any():  # nan (no sample yet) sorts last: the median of the first c of each sorted row
                    ordered = np.sort(self._buf[has], axis=1)
                    c = np.minimum(self._count[has], w)
                    rows = np.arange(len(c))
                    self._medians[has] = 0.5 * (ordered[rows, (c - 1) // 2] + ordered[rows, c // 2])
        return self._or_fallback(self._medians, fallback)

    def maximum(self, fallback: np.ndarray) -> np.ndarray:
        """(n,) the largest sample of each series' window; fallback[i] where series i has none."""
        if self._maxima is None:
            self._maxima = np.full(len(self._count), np.nan)
            has = self.has()
            if has.any():
                self._maxima[has] = np.fmax.reduce(self._buf[has], axis=1)  # skips nan, as nanmax at a third of the cost
        return self._or_fallback(self._maxima, fallback)

    def _or_fallback(self, values: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        """A copy of values (kept for later calls), fallback where a series has no sample."""
        if self._count.min() > 0:  # every series has samples: the fallback is not needed
            return values.copy()
        return np.where(self.has(), values, np.asarray(fallback, dtype=float))

    def clear(self) -> None:
        self._buf[:] = np.nan
        self._count[:] = 0
        self._medians = self._maxima = None
