"""Set-point generators of the experiments: the paper's square waves, a step, a constant.

``Reference(config).at(t_s)`` gives the desired image position ``Xi*`` (column, row) [px] at a
time [s] since the reference started.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from .params import ParamSpec, validate_params

__all__ = ['REFERENCE_PARAMS', 'REFERENCE_NODE', 'ReferenceConfig', 'Reference', 'segment_value',
           'set_points']

REFERENCE_NODE = 'reference'

_P = ParamSpec
REFERENCE_PARAMS: tuple[ParamSpec, ...] = (
    _P('kind', 'str', 'reference shape: square, step or constant [-]', choices=('square', 'step', 'constant')),
    _P('centre_px', 'float[]', 'centre (column, row) of the reference [px]', length=2),
    _P('amplitude_px', 'float[]', 'amplitude of the square wave / size of the step per axis [px]', length=2),
    _P('frequency_hz', 'float[]', 'square-wave frequency per axis, 0 holds the axis at centre + amplitude [Hz]', 0.0, 1000.0, length=2),
    _P('step_time_s', 'float', 'time of the step (kind = step) [s]', 0.0),
)


@dataclass(frozen=True)
class ReferenceConfig:
    """Validated reference parameters."""

    kind: str
    centre_px: tuple[float, float]
    amplitude_px: tuple[float, float]
    frequency_hz: tuple[float, float]
    step_time_s: float

    @classmethod
    def from_params(cls, params: Mapping[str, object]) -> 'ReferenceConfig':
        names = {s.name for s in REFERENCE_PARAMS}
        v = validate_params(REFERENCE_PARAMS, {k: p for k, p in params.items() if k in names})
        return cls(v['kind'], v['centre_px'], v['amplitude_px'], v['frequency_hz'], v['step_time_s'])


_TOL = 1e-9


def _half_period_index(f_hz: float, t_s: float) -> int:
    """Index of the half period of a square wave of ``f_hz`` that contains ``t_s``.

    :meth:`Reference.at` and :meth:`Reference.next_change_s` both use it, so a change happens
    exactly at the time ``next_change_s`` announces (a tolerance of 1e-9 half periods absorbs
    the rounding of ``2 f t``).
    """
    return math.floor(2.0 * f_hz * t_s + _TOL)


class Reference:
    """The desired image position as a function of time (pure: no state)."""

    def __init__(self, config: ReferenceConfig):
        self.config = config

    def at(self, t_s: float) -> tuple[float, float]:
        """``Xi*`` (column, row) [px] at ``t_s`` [s]."""
        c = self.config
        if c.kind == 'constant':
            return c.centre_px
        if c.kind == 'step':
            k = 1.0 if t_s >= c.step_time_s else 0.0
            return c.centre_px[0] + k * c.amplitude_px[0], c.centre_px[1] + k * c.amplitude_px[1]
        out = []
        for j in range(2):
            f = c.frequency_hz[j]
            s = (1.0 if _half_period_index(f, t_s) % 2 == 0 else -1.0) if f > 0.0 else 1.0
            out.append(c.centre_px[j] + c.amplitude_px[j] * s)
        return out[0], out[1]

    def next_change_s(self, t_s: float) -> float:
        """Time [s] of the first change strictly after ``t_s`` (``inf`` if none)."""
        c = self.config
        if c.kind == 'constant':
            return math.inf
        if c.kind == 'step':
            return c.step_time_s if t_s < c.step_time_s else math.inf
        best = math.inf
        for f in c.frequency_hz:
            if f > 0.0:
                best = min(best, (_half_period_index(f, t_s) + 1) / (2.0 * f))
        return best


def segment_value(reference: Reference, t_s: float) -> tuple[float, float]:
    """The value ``X_i*`` [px] held from ``t_s`` [s] until the next change.

    Evaluated in the middle of the segment, so a change instant that floating point puts a
    hair early or late never yields the previous segment's value.
    """
    t_next = reference.next_change_s(t_s)
    t_eval = t_s if math.isinf(t_next) else 0.5 * (t_s + t_next)
    x, y = reference.at(t_eval)
    return float(x), float(y)


def set_points(reference: Reference, origin_ns: int = 0, start_s: float = 0.0):
    """The set-points of ``reference`` in order: ``(stamp_ns, (x, y))`` [ns], [px], endless for
    square waves.

    ``stamp_ns = origin_ns + round(t_s * 1e9)`` is the instant the value takes effect: the
    first is the value in force at ``start_s`` [s], stamped ``start_s``, then one per change.
    The lockstep reference node publishes exactly these and the offline experiment feeds
    exactly these, so a change lands on the same tick in both.
    """
    t_s = start_s
    while True:
        yield origin_ns + int(round(t_s * 1e9)), segment_value(reference, t_s)
        t_s = reference.next_change_s(t_s)
        if math.isinf(t_s):
            return
