"""Which event happens on which tick of the master clock: the rig's timing model in whole ticks.

:class:`Schedule` turns the rig's periods (control, vision, absolute encoders, vision delay) and
the plant's camera latency into tick counts, rounded once, and says with bit flags what tick
``k`` holds (:meth:`Schedule.flags`): the same schedule for the plant (RigClock), the controller
(the lockstep gate) and the offline experiment.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .params import ParameterError
from .plant_config import PlantConfig

if TYPE_CHECKING:
    from .rig import Rig

__all__ = ['Schedule', 'ABSOLUTE', 'EXPOSURE', 'RENDER', 'RELEASE', 'DIAGNOSTICS', 'DELIVERY', 'TRUTH']

ABSOLUTE = 1      #: the absolute encoders are sampled this tick
EXPOSURE = 2      #: the camera exposes this tick
RENDER = 4        #: a frame is rendered at the end of this tick
RELEASE = 8       #: a frame is released at the end of this tick
DIAGNOSTICS = 16  #: a diagnostics period starts this tick
DELIVERY = 32     #: the measurement of an earlier exposure reaches the controller this tick
TRUTH = 64        #: ground truth is sampled at the end of this tick (stamped ``(k + 1) T``)


def _ticks(duration_s: float, period_s: float) -> int:
    return int(round(duration_s / period_s))


@dataclass(frozen=True)
class Schedule:
    """Which event happens on which tick, in whole ticks of the master clock.

    Attributes
    ----------
    period_s, period_ns : float, int
        Master clock period ``T`` [s], [ns].
    vision_every, absolute_every, diagnostics_every : int
        Periods of the exposures, the absolute encoders and the diagnostics [ticks]
        (each at least 1, rounded as the offline experiment rounds them).
    latency_ticks : int
        Exposure to release of an image [ticks] (``camera_latency_s`` rounded).
    render_delay_ticks : int
        Exposure to render [ticks]: 1, or 0 when the latency is under one tick.
    watchdog_ticks : float
        The watchdog fires when the last valid command is older than this [ticks].
    delivery_ticks : int
        Exposure to the measurement reaching the controller [ticks] (``timing.vision_delay_s``
        rounded): the controller uses the pixel of the exposure at tick ``k`` from tick
        ``k + delivery_ticks`` on (:data:`DELIVERY`).
    truth_every : int
        Period of the ground truth [ticks] (``ground_truth_period_s`` rounded, at least 1): it
        is sampled at the end of the ticks ``k`` with ``(k + 1) % truth_every == 0``, so its
        stamps ``(k + 1) T`` are multiples of its period (:data:`TRUTH`).
    """

    period_s: float
    period_ns: int
    vision_every: int
    absolute_every: int
    diagnostics_every: int
    latency_ticks: int
    render_delay_ticks: int
    watchdog_ticks: float
    delivery_ticks: int = 0
    truth_every: int = 1
    _table: tuple = field(default=(), init=False, repr=False, compare=False)
    _steady: int = field(default=0, init=False, repr=False, compare=False)

    _MAX_TABLE = 1 << 16

    def __post_init__(self):
        # the flags repeat with the least common multiple of the periods once every delay has
        # passed: a table of one cycle makes events() one lookup in the loops' hot path
        cycle = math.lcm(self.vision_every, self.absolute_every, self.diagnostics_every,
                         self.truth_every)
        start = max(self.render_delay_ticks, self.latency_ticks, self.delivery_ticks, 0)
        object.__setattr__(self, '_steady', start)
        if cycle <= self._MAX_TABLE:
            table = [0] * cycle
            for k in range(start, start + cycle):
                table[k % cycle] = self._events(k)
            object.__setattr__(self, '_table', tuple(table))

    @classmethod
    def from_rig(cls, rig: Rig, config: PlantConfig | None = None) -> 'Schedule':
        """The schedule of ``rig``'s timing parameters and the plant's ``config``."""
        return cls.from_timing(rig['timing.control_period_s'], rig['timing.vision_period_s'],
                               rig['timing.absolute_period_s'], rig['timing.vision_delay_s'],
                               config)

    @classmethod
    def from_timing(cls, control_period_s: float, vision_period_s: float,
                    absolute_period_s: float, vision_delay_s: float,
                    config: PlantConfig | None = None) -> 'Schedule':
        """The schedule of the rig's four timing parameters [s] (the controller knows only these)
        and the plant's ``config`` (default :class:`PlantConfig`)."""
        config = config or PlantConfig()
        T = control_period_s
        latency = _ticks(config.camera_latency_s, T)
        return cls(
            period_s=T, period_ns=int(round(T * 1e9)),
            vision_every=max(1, _ticks(vision_period_s, T)),
            absolute_every=max(1, _ticks(absolute_period_s, T)),
            diagnostics_every=max(1, _ticks(config.diagnostics_period_s, T)),
            latency_ticks=latency, render_delay_ticks=min(1, latency),
            watchdog_ticks=round(config.watchdog_timeout_s / T, 6),
            delivery_ticks=_ticks(vision_delay_s, T),
            truth_every=max(1, _ticks(config.ground_truth_period_s, T)))

    def check_lockstep(self) -> None:
        """Raise :class:`ParameterError` when an image would be published after the controller
        needs its pixel (lockstep cannot then hold the rig's timing)."""
        if self.latency_ticks > self.delivery_ticks:
            raise ParameterError('camera_latency_s', f'{self.latency_ticks} ticks is more than '
                                 f'timing.vision_delay_s ({self.delivery_ticks} ticks): the image '
                                 'would reach the tracker after its pixel is due')

    def events(self, k: int) -> int:
        """Event flags (:data:`ABSOLUTE`, :data:`EXPOSURE`, ...) of tick ``k`` >= 0."""
        table = self._table
        if table and k >= self._steady:
            return table[k % len(table)]
        return self._events(k)

    def _events(self, k: int) -> int:
        flags = 0
        if k % self.absolute_every == 0:
            flags |= ABSOLUTE
        phase = k % self.vision_every
        if phase == 0:
            flags |= EXPOSURE
        if k >= self.render_delay_ticks and (k - self.render_delay_ticks) % self.vision_every == 0:
            flags |= RENDER
        if k >= self.latency_ticks and (k - self.latency_ticks) % self.vision_every == 0:
            flags |= RELEASE
        if k % self.diagnostics_every == 0:
            flags |= DIAGNOSTICS
        if k >= self.delivery_ticks and (k - self.delivery_ticks) % self.vision_every == 0:
            flags |= DELIVERY
        if (k + 1) % self.truth_every == 0:
            flags |= TRUTH
        return flags

    def truth_ticks(self, n: int):
        """The ticks in ``[0, n)`` whose end state is sampled as ground truth (:data:`TRUTH`),
        ascending (a numpy int64 array): what the offline runs score, as a bag would hold it.
        A run of ``n >= 1`` ticks shorter than one period (an ensemble run flagged early) has
        none: it is scored on its last tick's state."""
        ticks = np.arange(self.truth_every - 1, n, self.truth_every, dtype=np.int64)
        if not len(ticks) and n >= 1:
            ticks = np.array([n - 1], dtype=np.int64)
        return ticks

    def is_quiet(self, k: int) -> bool:
        """True when tick ``k`` samples no absolute encoder and exposes, renders or releases no
        frame: where the node does its slow housekeeping (diagnostics), one chunk per tick."""
        return self.events(k) & (ABSOLUTE | EXPOSURE | RENDER | RELEASE) == 0

    def has_quiet_ticks(self) -> bool:
        """False when every tick has a sensor event (e.g. a camera every tick): the housekeeping
        then runs on any tick."""
        return any(self.is_quiet(k) for k in range(min(self.vision_every * self.absolute_every,
                                                       100_000)))

    def slots_needed(self) -> int:
        """Largest number of frames exposed but not yet released, plus one."""
        return self.latency_ticks // self.vision_every + 2
