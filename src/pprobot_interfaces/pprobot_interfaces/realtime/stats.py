"""Loop statistics of the real-time nodes and the benchmarks.

:class:`LoopStats` keeps the last ``capacity`` samples of a duration (a loop period, a compute
time, a latency) in a ring buffer and reports count, mean, percentiles and maximum, so every node
reports its timing the same way in ``/diagnostics``.
"""
from __future__ import annotations

import array
import math

import numpy as np

__all__ = ['LoopStats', 'percentile']


def percentile(sorted_values, q: float) -> float:
    """Linear-interpolated ``q``-th percentile (0..100) of an already sorted sequence."""
    n = len(sorted_values)
    if n == 0:
        return math.nan
    pos = (n - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, n - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


class LoopStats:
    """Ring buffer of duration samples [s] with percentile summaries.

    ``add`` costs a few hundred nanoseconds (an array store), cheap enough for a 2 kHz loop;
    ``summary`` sorts a copy and is meant for the 1 Hz diagnostics.
    """

    def __init__(self, capacity: int = 4000):
        if capacity < 1:
            raise ValueError('capacity must be >= 1')
        self.capacity = capacity
        self._buf = array.array('d', bytes(8 * capacity))
        self._next = 0
        self._filled = 0
        self.total_count = 0
        self.max_s = 0.0

    def reset(self) -> None:
        self._next = self._filled = self.total_count = 0
        self.max_s = 0.0

    def add(self, value_s: float) -> None:
        self._buf[self._next] = value_s
        self._next = (self._next + 1) % self.capacity
        if self._filled < self.capacity:
            self._filled += 1
        self.total_count += 1
        if value_s > self.max_s:
            self.max_s = value_s

    def values(self) -> list[float]:
        """The retained samples, oldest first."""
        if self._filled < self.capacity:
            return list(self._buf[:self._filled])
        return list(self._buf[self._next:]) + list(self._buf[:self._next])

    def summary(self, percentiles=(50.0, 99.0)) -> dict[str, float]:
        """``{'count', 'mean_s', 'p50_s', 'p99_s', ..., 'max_s'}`` over the retained window.

        Percentiles interpolate linearly (:func:`percentile`).
        """
        n = self._filled
        out = {'count': float(n)}
        if n == 0:
            out.update({'mean_s': math.nan, 'max_s': math.nan})
            out.update({f'p{q:g}_s'.replace('.', '_'): math.nan for q in percentiles})
            return out
        vals = np.sort(np.frombuffer(self._buf, dtype=np.float64, count=n))
        out['mean_s'] = float(vals.mean())
        out['max_s'] = float(vals[-1])
        for q in percentiles:
            out[f'p{q:g}_s'.replace('.', '_')] = float(percentile(vals, q))
        return out
