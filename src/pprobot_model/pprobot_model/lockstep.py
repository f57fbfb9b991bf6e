"""Lockstep: the controller's side of a tick of simulated time, whoever carries the samples.

In lockstep the plant owns simulated time: tick ``k`` starts at ``SIM_EPOCH_NS + k T`` and the
plant steps to ``k + 1`` only once the torque computed from tick ``k``'s samples has arrived.
:class:`LockstepInputs` is the controller's half of that contract, used by both drivers that
run it, so the two are one computation:

- the offline experiment (:func:`pprobot_model.experiment.run_experiment`) offers each sample
  by a function call the moment the plant produces it;
- the lockstep controller node offers each sample the moment it takes it from DDS, in any order
  and with any delay.

Either way a sample reaches :class:`~pprobot_model.controller_core.ControllerCore` at the tick
the rig delivers it and in one fixed order (incremental encoders, absolute encoders, the
vision measurement, the set-points now in force), then the core ticks once with
``dt = T``.  Tick ``k`` is computed only when everything it needs is held
(:meth:`LockstepInputs.missing` names what is not):

- the incremental encoder sample stamped ``k``;
- at an absolute tick (:data:`~pprobot_model.schedule.ABSOLUTE`), the absolute sample stamped
  ``k``;
- at a delivery tick (:data:`~pprobot_model.schedule.DELIVERY`), the tracker's answer for the
  exposure ``delivery_ticks`` earlier: a pixel, or "lost" (no measurement: the core then sees
  no new vision sample, as when the tracker publishes nothing in real time);
- a set-point in force (stamp <= the tick's time).  Set-points are published ahead of time with
  the stamp at which they take effect, so a change lands on the same tick whatever the
  reference node's own delays; one that arrives after its stamp has passed is applied at once
  and counted in ``counters['late_references']``: the run is then no longer the offline one.

While the core is waiting for its first inputs the torque is zero and is still answered (the
plant needs an answer every tick).  A tick that still cannot be computed while a later tick's
encoder sample is held (the plant gave up on it, ``lockstep_timeout_s``) is abandoned
(``counters['abandoned_ticks']``).  That is judged in :meth:`LockstepInputs.ready`, once the
driver has offered everything it took, not as each sample is offered: a driver that takes its
streams one after the other (the node: every queued encoder sample, then every absolute one)
would otherwise give up a tick whose absolute sample is in the same batch, behind the next
tick's encoder sample.
"""
from __future__ import annotations

import bisect
from typing import Sequence

from .controller_core import ControllerCore
from .schedule import ABSOLUTE, DELIVERY, Schedule

__all__ = ['SIM_EPOCH_NS', 'LockstepInputs']

SIM_EPOCH_NS = 1_000_000_000
"""Simulated time of tick 0 in lockstep [ns] (1 s: no stamp is zero, which receivers refuse as
an unset header).  Every node of a lockstep graph and the offline experiment use it."""

_ZERO = (0.0, 0.0, 0.0)
LOST = None
"""The tracker's answer for a frame in which it found no marker."""


class LockstepInputs:
    """Samples held until their tick, and the core ticked once per tick (see the module doc).

    Parameters
    ----------
    core : ControllerCore
    schedule : Schedule
        The rig's schedule (``core.config.schedule()``): absolute and delivery ticks.
    epoch_ns : int
        Simulated time of tick 0 [ns].

    Attributes
    ----------
    next_tick : int or None
        The tick to compute next (None until the first incremental sample).
    last_tick : int or None
        The last tick computed; :attr:`last_tau` its torque [N m].
    counters : dict[str, int]
        ``ticks``, ``abandoned_ticks``, ``late_references``, ``stale_samples`` (a sample for a
        tick already computed), ``vision_lost`` (answers "lost" delivered), ``off_grid_stamps``
        (a stamp that is no tick of the schedule: ignored).
    """

    def __init__(self, core: ControllerCore, schedule: Schedule, epoch_ns: int = SIM_EPOCH_NS):
        self.core = core
        self.schedule = schedule
        self.epoch_ns = int(epoch_ns)
        self.period_ns = schedule.period_ns
        self.T_s = self.period_ns / 1e9
        self.reset()

    def reset(self) -> None:
        """Forget every held sample (the core is not reset)."""
        self._js: dict[int, tuple] = {}
        self._abs: dict[int, tuple] = {}
        self._vision: dict[int, tuple | None] = {}
        self._refs: list[tuple[int, tuple]] = []      # (stamp, Xi*) sorted, not yet fed
        self._ref_in_force = False
        self.next_tick: int | None = None
        self.last_tick: int | None = None
        self.last_tau = _ZERO
        self.counters = dict.fromkeys(('ticks', 'abandoned_ticks', 'late_references',
                                       'stale_samples', 'vision_lost', 'off_grid_stamps'), 0)

    # --- ticks and stamps -----------------------------------------------------------------------
    def stamp_ns(self, k: int) -> int:
        """Simulated time of tick ``k`` [ns]."""
        return self.epoch_ns + k * self.period_ns

    def expected_ns(self) -> int | None:
        """Simulated time of the tick awaited, :attr:`next_tick` [ns] (None before the first
        incremental sample).  Every sample of the run is stamped within a few ticks of it; a
        driver refuses one stamped far from it (a forged stamp on the tick grid would otherwise
        move :attr:`next_tick`)."""
        return None if self.next_tick is None else self.stamp_ns(self.next_tick)

    def tick_of(self, stamp_ns: int) -> int | None:
        """The tick stamped ``stamp_ns``, or None when the stamp is no tick."""
        k, r = divmod(int(stamp_ns) - self.epoch_ns, self.period_ns)
        if r or k < 0:
            self.counters['off_grid_stamps'] += 1
            return None
        return k

    def _done(self, k: int) -> bool:
        if self.last_tick is not None and k <= self.last_tick:
            self.counters['stale_samples'] += 1
            return True
        return False

    # --- samples --------------------------------------------------------------------------------
    def offer_joint_state(self, theta: Sequence[float], stamp_ns: int) -> int | None:
        """An incremental encoder sample (3,) [rad]; returns its tick (None if ignored)."""
        k = self.tick_of(stamp_ns)
        if k is None or self._done(k):
            return None
        self._js[k] = (tuple(theta), int(stamp_ns))
        if self.next_tick is None:          # the first sample sets the tick
            self.next_tick = k
        return k

    def offer_absolute(self, theta: Sequence[float], alpha: Sequence[float], stamp_ns: int) -> None:
        """An absolute encoder sample, theta and alpha (3,) [rad]."""
        k = self.tick_of(stamp_ns)
        if k is not None and not self._done(k):
            self._abs[k] = (tuple(theta), tuple(alpha), int(stamp_ns))

    def offer_vision(self, Xi_px: Sequence[float] | None, exposure_ns: int) -> None:
        """The tracker's answer for the exposure stamped ``exposure_ns``: (2,) [px] or None (lost)."""
        e = self.tick_of(exposure_ns)
        if e is None or self._done(e + self.schedule.delivery_ticks):
            return
        self._vision[e] = (None if Xi_px is None else (float(Xi_px[0]), float(Xi_px[1])),
                           int(exposure_ns))

    def offer_reference(self, Xi_ref_px: Sequence[float], stamp_ns: int) -> None:
        """A set-point (2,) [px] in force from ``stamp_ns`` on."""
        stamp_ns = int(stamp_ns)
        item = (stamp_ns, (float(Xi_ref_px[0]), float(Xi_ref_px[1])))
        if self.last_tick is not None and stamp_ns <= self.stamp_ns(self.last_tick):
            self.counters['late_references'] += 1
        # after any held one of the same stamp: of two, the later one offered wins
        bisect.insort_right(self._refs, item, key=lambda ref: ref[0])

    # --- the tick -------------------------------------------------------------------------------
    def missing(self, k: int | None = None) -> str:
        """What tick ``k`` (default :attr:`next_tick`) still needs, '' when it can be computed."""
        k = self.next_tick if k is None else k
        if k is None or k not in self._js:
            return 'joint_states' + ('' if k is None else f' of tick {k}')
        return self._missing(k, self.schedule.events(k))

    def _missing(self, k: int, flags: int) -> str:
        if flags & ABSOLUTE and k not in self._abs:
            return f'joint_states_absolute of tick {k}'
        if flags & DELIVERY and (k - self.schedule.delivery_ticks) not in self._vision:
            return f'end_effector_px of the exposure at tick {k - self.schedule.delivery_ticks}'
        if not self._ref_in_force and not (self._refs and self._refs[0][0] <= self.stamp_ns(k)):
            return 'reference_px'
        return ''

    def _ready(self, k: int) -> bool:
        return self.missing(k) == ''

    def ready(self) -> bool:
        """True when :attr:`next_tick` can be computed.

        Call it once the samples at hand are offered: while :attr:`next_tick` cannot be computed
        and a later tick's encoder sample is held, the plant went on without its torque, and the
        tick is abandoned for the next one held (module docstring).
        """
        k = self.next_tick
        if k is None:
            return False
        while not self._ready(k):
            later = [j for j in self._js if j > k]
            if not later:
                return False
            j = min(later)
            self.counters['abandoned_ticks'] += j - k
            # what was held for the ticks given up will never be fed
            for held, last in ((self._js, j - 1), (self._abs, j - 1),
                               (self._vision, j - 1 - self.schedule.delivery_ticks)):
                for old in [i for i in held if i <= last]:
                    del held[old]
            self.next_tick = k = j
        return True

    def step(self) -> tuple[int, tuple[float, float, float]]:
        """Compute :attr:`next_tick`: feed its samples to the core, tick it; ``(k, tau)`` [N m].

        The torque is zero while the core waits for its first inputs.  Raises RuntimeError
        when the tick is not ready (:meth:`missing` says why).
        """
        k = self.next_tick
        flags = self.schedule.events(k) if k is not None else 0
        why = self.missing(k) if k is None or k not in self._js else self._missing(k, flags)
        if why:
            raise RuntimeError(f'tick {k} is not ready: waiting for {why}')
        core, now = self.core, self.epoch_ns + k * self.period_ns
        theta, stamp = self._js.pop(k)
        core.joint_state(theta, stamp, now)
        if flags & ABSOLUTE:
            th, al, stamp = self._abs.pop(k)
            core.absolute(th, al, stamp, now)
        if flags & DELIVERY:
            Xi, stamp = self._vision.pop(k - self.schedule.delivery_ticks)
            if Xi is None:
                self.counters['vision_lost'] += 1
            else:
                core.vision(Xi, stamp, now)
        refs = self._refs
        while refs and refs[0][0] <= now:
            stamp, Xi_ref = refs.pop(0)
            core.reference(Xi_ref, stamp, now)
            self._ref_in_force = True
        tau = core.tick(now, self.T_s)
        tau = _ZERO if tau is None else tau
        for held in (self._js, self._abs):        # samples no tick asked for (off-schedule)
            if held and min(held) <= k:
                for old in [j for j in held if j <= k]:
                    del held[old]
        self.last_tick, self.last_tau = k, tau
        self.next_tick = k + 1
        self.counters['ticks'] += 1
        return k, tau
