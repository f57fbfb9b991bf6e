"""The controller's mode machine and per-tick law, without ROS (eq. 44 with its safeguards).

The node feeds :class:`ControllerCore` with the samples it takes from the wire, each with its
``header.stamp`` and the time it was taken (both in integer nanoseconds of one clock, the
node's ROS clock), then calls :meth:`ControllerCore.tick` once per control period.  Everything
is driven by those arguments, so a test can play any timing tick by tick.

Per tick, with ``now`` the tick's time:

- **waiting** until an incremental encoder sample, an absolute encoder sample, a vision sample
  and a reference have all arrived: :meth:`~ControllerCore.tick` returns ``None`` (publish
  nothing, the plant holds zero torque);
- **fault** when the last incremental encoder sample arrived more than
  ``joint_state_timeout_s`` ago, the last absolute one more than ``absolute_timeout_s`` ago,
  or the latest absolute sample gives a near-singular S
  (``sigma_min/sigma_max < limits.min_jacobian_conditioning``): zero torque, integral frozen;
- **damping** when no new vision sample arrived for more than ``vision_timeout_frames``
  vision periods: ``tau = -(S^T)^+ K_D Xdot``, integral frozen;
- **running** otherwise: the law of ``law``: eq. 44 through
  :class:`pprobot_model.control_law.VisualPID` (``visual_pid``), or the joint PID of
  :class:`pprobot_model.joint_law.JointPID` (``joint_pid``) towards the joint set-point the
  belief gives the reference (:meth:`~pprobot_model.belief.Belief.joint_setpoint`, computed when
  the reference or the configuration changes; a set-point the believed legs cannot reach is a
  fault, ``setpoint_reason`` says why).  Both laws share the modes, the velocity estimate and
  the limits; damping is ``-(S^T)^+ K_D Xdot`` or ``-Kd theta_dot``.

One core, three drivers: the real-time controller node feeds it the samples as they arrive and
ticks it on wall-clock deadlines; the lockstep controller node and the offline experiment
(:func:`pprobot_model.experiment.run_experiment`) feed it through the same
:class:`pprobot_model.lockstep.LockstepInputs`, which hands it every sample at the tick the rig
delivers it and ticks it once per tick of simulated time.

A fault or damping ends as soon as fresh samples arrive.  The active joint velocities come from
the incremental encoder samples by backward difference over their stamps (so delivery jitter
does not distort them), optionally low-passed (``velocity.filter_cutoff_hz``), through
:class:`~pprobot_model.control_law.VelocityEstimator`.  S and its pseudo-inverses are rebuilt
only when an absolute sample arrives (or when the configuration changes the believed link lengths or the conditioning
threshold).  The torque returned is always finite.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from .control_law import (CONTROLLER_PARAMS, ControllerConfig, PseudoInverses,
                                       VelocityEstimator, VisualPID, gram_conditioning,
                                       jacobian_from_angles, rotated_error)
from .joint_law import JointPID
from .kinematics import SingularityError, WorkspaceError
from .params import ParamSpec, validate_params
from .rig import RIG_PARAMS

__all__ = ['WAITING', 'RUNNING', 'DAMPING', 'FAULT', 'MODES', 'CORE_PARAMS', 'CORE_DEFAULTS',
           'TIMING_NAMES', 'TIMING_PARAMS', 'CONFIG_PARAMS', 'CoreConfig', 'ControllerCore']

WAITING = 'waiting'   #: not every input has arrived yet: nothing is published
RUNNING = 'running'   #: eq. 44
DAMPING = 'damping'   #: vision stale: -(S^T)^+ K_D Xdot, integral frozen
FAULT = 'fault'       #: encoders stale or S near-singular: zero torque, integral frozen
MODES = (WAITING, RUNNING, DAMPING, FAULT)

_P = ParamSpec
CORE_PARAMS: tuple[ParamSpec, ...] = (
    _P('vision_timeout_frames', 'int',
       'damping when no new vision sample arrived for more than this many vision periods [frames]',
       1, 1000),
    _P('joint_state_timeout_s', 'float',
       'fault when no incremental encoder sample arrived for longer than this [s]', 0.0, 1.0, True),
    _P('absolute_timeout_s', 'float',
       'fault when no absolute encoder sample arrived for longer than this [s]', 0.0, 10.0, True),
)
"""Parameters of the mode machine (the law's are :data:`~pprobot_model.control_law.CONTROLLER_PARAMS`)."""

CORE_DEFAULTS: dict[str, Any] = {
    'vision_timeout_frames': 3,
    # 20 periods of the 2 kHz stream: far above its delivery jitter (p99 ~1 ms), and the
    # plant's own torque watchdog (20 ms) does not trip before the controller reacts
    'joint_state_timeout_s': 0.01,
    # a little over 3 periods of the 15 ms absolute encoders
    'absolute_timeout_s': 0.05,
}
"""Defaults of :data:`CORE_PARAMS` (used when the parameter files do not set them)."""

TIMING_NAMES = ('timing.control_period_s', 'timing.vision_period_s', 'timing.absolute_period_s',
                'timing.vision_delay_s')
TIMING_PARAMS: tuple[ParamSpec, ...] = tuple(s for s in RIG_PARAMS if s.name in TIMING_NAMES)
"""The rig's timing parameters the controller reads from ``config/rig.yaml`` (section ``/**``)."""

CONFIG_PARAMS: tuple[ParamSpec, ...] = CONTROLLER_PARAMS + CORE_PARAMS + TIMING_PARAMS
"""Every parameter :meth:`CoreConfig.from_params` reads."""

_NS = 1_000_000_000
_TICKS = {m: f'ticks_{m}' for m in MODES}


@dataclass(frozen=True)
class CoreConfig:
    """Validated configuration of :class:`ControllerCore`: the law plus the mode machine.

    Attributes
    ----------
    law : ControllerConfig
        Gains, saturation, limits (eq. 43-44).
    control_period_s : float
        Master clock period T [s] (``timing.control_period_s``).
    vision_period_s : float
        Camera exposure period [s] (``timing.vision_period_s``).
    absolute_period_s, vision_delay_s : float
        Absolute encoder period and exposure-to-controller delay of the rig [s]
        (``timing.absolute_period_s``, ``timing.vision_delay_s``): what the lockstep driver
        waits for at each tick (:meth:`schedule`).
    vision_timeout_frames : int
        Damping after this many vision periods without a new sample [frames].
    joint_state_timeout_s, absolute_timeout_s : float
        Fault after this long without an incremental / absolute encoder sample [s].
    """

    law: ControllerConfig
    control_period_s: float
    vision_period_s: float
    vision_timeout_frames: int
    joint_state_timeout_s: float
    absolute_timeout_s: float
    absolute_period_s: float = 0.015
    vision_delay_s: float = 0.005

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> 'CoreConfig':
        """Build from flat parameters: CONTROLLER_PARAMS, CORE_PARAMS and TIMING_PARAMS.

        Missing CORE_PARAMS take :data:`CORE_DEFAULTS`, a missing ``timing.absolute_period_s``
        / ``timing.vision_delay_s`` the paper's 15 ms / 5 ms; other names are ignored.

        Raises
        ------
        ParameterError
            Naming the first missing or bad parameter.
        """
        law = ControllerConfig.from_params(params)
        own = {s.name for s in CORE_PARAMS + TIMING_PARAMS}
        merged = dict(CORE_DEFAULTS)
        # the two timing values only the lockstep driver reads default to the rig's
        merged.update({'timing.absolute_period_s': 0.015, 'timing.vision_delay_s': 0.005})
        merged.update({k: v for k, v in params.items() if k in own})
        v = validate_params(CORE_PARAMS + TIMING_PARAMS, merged)
        return cls(law, v['timing.control_period_s'], v['timing.vision_period_s'],
                   v['vision_timeout_frames'], v['joint_state_timeout_s'], v['absolute_timeout_s'],
                   v['timing.absolute_period_s'], v['timing.vision_delay_s'])

    def schedule(self):
        """The rig's :class:`~pprobot_model.schedule.Schedule` as the controller knows it (its
        absolute, exposure and delivery ticks)."""
        from .schedule import Schedule
        return Schedule.from_timing(self.control_period_s, self.vision_period_s,
                                    self.absolute_period_s, self.vision_delay_s)

    @property
    def vision_timeout_s(self) -> float:
        """Largest age of the last vision arrival still counted as fresh [s]."""
        return self.vision_timeout_frames * self.vision_period_s


class ControllerCore:
    """Mode machine, velocity estimate, S and the visual PID of one controller.

    Parameters
    ----------
    config : CoreConfig

    Attributes
    ----------
    mode : str
        One of :data:`MODES`.
    transitions : dict[str, int]
        Number of mode changes by ``'<from>_to_<to>'`` (every pair of :data:`MODES` is present).
    theta_dot : tuple of 3 float
        Latest active joint velocity estimate [rad/s].
    P : PseudoInverses or None
        ``S^+`` and ``(S^T)^+`` of the latest absolute sample (None: none yet, or near-singular).
    conditioning : float
        ``sigma_min/sigma_max`` of the latest S (nan before the first absolute sample) [-].
    tau : tuple of 3 float
        Torque of the last tick (zeros in fault, and before the first published one) [N m].
    counters : dict[str, int]
        ``ticks_<mode>`` per mode, ``singular_samples`` (absolute samples giving a
        near-singular S), ``duplicate_stamps`` (incremental samples with the previous stamp,
        ignored), ``stamp_resets`` (incremental stamp went backwards: velocity restarted),
        ``nonfinite_outputs`` (a computed torque was not finite: zero sent, fault).
    """

    _ZERO = (0.0, 0.0, 0.0)

    def __init__(self, config: CoreConfig):
        self.config = config
        self.pid = VisualPID(config.law)
        self.joint = JointPID(config.law)
        self._joint_law = config.law.law == 'joint_pid'
        self.velocity = VelocityEstimator(config.law.filter_cutoff_hz)
        self.reset()

    def reset(self) -> None:
        """Forget every sample, zero the integral and the counters: back to waiting."""
        self.pid.reset()
        self.joint.reset()
        self.velocity.reset()
        self.mode = WAITING
        self.transitions = {f'{a}_to_{b}': 0 for a in MODES for b in MODES if a != b}
        self.counters = {f'ticks_{m}': 0 for m in MODES}
        self.counters.update(singular_samples=0, duplicate_stamps=0, stamp_resets=0,
                             nonfinite_outputs=0)
        self.theta_dot = self._ZERO
        self.P: PseudoInverses | None = None
        self.conditioning = math.nan
        self.singular_reason = ''
        self.tau = self._ZERO
        self.Xi_px: tuple[float, float] | None = None
        self.Xi_ref_px: tuple[float, float] | None = None
        self._angles: tuple | None = None
        self.theta: tuple | None = None          # latest incremental encoder angles [rad]
        self.theta_ref: tuple | None = None      # joint_pid: the believed joint set-point [rad]
        self.setpoint_reason = ''
        self._js_stamp_ns: int | None = None
        # arrival [ns] and stamp [ns] of the latest sample of each input (None: never)
        self.arrival_ns: dict[str, int | None] = dict.fromkeys(('joint_states', 'absolute', 'vision', 'reference'))
        self.stamp_ns: dict[str, int | None] = dict(self.arrival_ns)

    # --- configuration ------------------------------------------------------------------------
    def configure(self, config: CoreConfig) -> None:
        """Swap the configuration between two ticks; the integral and the samples are kept.

        S is rebuilt from the latest absolute sample when L or the conditioning threshold
        changed; the velocity filter takes the new cut-off from the next sample on.
        """
        old = self.config.law
        self.config = config
        self._joint_law = config.law.law == 'joint_pid'
        self.pid.set_config(config.law)
        self.joint.set_config(config.law)
        self.velocity.cutoff_hz = config.law.filter_cutoff_hz
        if self._angles is not None and (old.belief.proximal_m != config.law.belief.proximal_m or
                                         old.min_jacobian_conditioning != config.law.min_jacobian_conditioning):
            self._build_S(*self._angles)
        if self.Xi_ref_px is not None and (old.belief != config.law.belief or old.law != config.law.law):
            self._joint_setpoint()

    # --- samples ------------------------------------------------------------------------------
    def joint_state(self, theta: Sequence[float], stamp_ns: int, now_ns: int) -> None:
        """An incremental encoder sample: ``theta`` (3,) [rad] stamped ``stamp_ns``, taken at ``now_ns``.

        The velocity is the backward difference to the previous sample over the difference of
        their stamps.  A sample with the previous stamp is ignored (counted); a stamp earlier
        than the previous one (a restarted publisher) restarts the estimate.  Values must be
        finite (the node rejects others before).
        """
        last = self._js_stamp_ns
        if last is not None:
            if stamp_ns == last:
                self.counters['duplicate_stamps'] += 1
                return
            if stamp_ns < last:
                self.counters['stamp_resets'] += 1
                self.velocity.reset()
                last = None
        if last is None:
            self.theta_dot = self.velocity.update(theta, 1.0)   # first sample: zeros, dt unused
        else:
            self.theta_dot = self.velocity.update(theta, (stamp_ns - last) / _NS)
        self.theta = theta
        self._js_stamp_ns = stamp_ns
        self.arrival_ns['joint_states'] = now_ns
        self.stamp_ns['joint_states'] = stamp_ns

    def absolute(self, theta: Sequence[float], alpha: Sequence[float], stamp_ns: int,
                 now_ns: int) -> None:
        """An absolute encoder sample, taken at ``now_ns`` [ns]: S is rebuilt from it.

        Parameters
        ----------
        theta, alpha : sequence of 3 float
            Active and passive (elbow) joint angles [rad], stamped ``stamp_ns`` [ns].  A
            near-singular S (``|sin alpha|`` too small) puts the core in fault until the next.
        """
        self._angles = (tuple(float(t) for t in theta), tuple(float(a) for a in alpha))
        self._build_S(*self._angles)
        if self.P is None:
            self.counters['singular_samples'] += 1
        self.arrival_ns['absolute'] = now_ns
        self.stamp_ns['absolute'] = stamp_ns

    def vision(self, Xi_px: Sequence[float], stamp_ns: int, now_ns: int) -> None:
        """A measured image position ``Xi_px`` (column, row) [px] of the frame exposed at
        ``stamp_ns`` [ns], arrived at ``now_ns`` [ns] (its age decides damping)."""
        self.Xi_px = (float(Xi_px[0]), float(Xi_px[1]))
        self.arrival_ns['vision'] = now_ns
        self.stamp_ns['vision'] = stamp_ns

    def reference(self, Xi_ref_px: Sequence[float], stamp_ns: int, now_ns: int) -> None:
        """The desired image position ``Xi_ref_px`` (column, row) [px] in force from ``stamp_ns``
        [ns], arrived at ``now_ns`` [ns]."""
        self.Xi_ref_px = (float(Xi_ref_px[0]), float(Xi_ref_px[1]))
        self.arrival_ns['reference'] = now_ns
        self.stamp_ns['reference'] = stamp_ns
        if self.config.law.law == 'joint_pid':
            self._joint_setpoint()

    def _joint_setpoint(self) -> None:
        """joint_pid: the believed joint angles of the reference (None when unreachable)."""
        if self.config.law.law != 'joint_pid':
            self.theta_ref, self.setpoint_reason = None, ''
            return
        try:
            self.theta_ref = self.config.law.belief.joint_setpoint(self.Xi_ref_px)
            self.setpoint_reason = ''
        except WorkspaceError as exc:
            self.theta_ref, self.setpoint_reason = None, str(exc)

    def _build_S(self, theta, alpha) -> None:
        law = self.config.law
        try:
            S = jacobian_from_angles(law.belief.proximal_m, theta, alpha)
        except (SingularityError, ZeroDivisionError) as exc:
            # ZeroDivisionError: a subnormal sin(alpha) makes L sin(alpha) underflow to 0 inside
            # jacobian_from_angles, which only tests sin(alpha) == 0
            self.P, self.conditioning = None, 0.0
            self.singular_reason = str(exc) if isinstance(exc, SingularityError) else \
                f'sin(alpha) underflows (alpha = {alpha!r}): S is undefined'
            return
        try:
            self.P = PseudoInverses(S, law.min_jacobian_conditioning)
            self.conditioning = self.P.conditioning
            self.singular_reason = ''
        except SingularityError as exc:
            self.P, self.conditioning, self.singular_reason = None, gram_conditioning(S), str(exc)

    # --- the tick -----------------------------------------------------------------------------
    def age_s(self, name: str, now_ns: int) -> float:
        """``now - stamp`` of the latest sample of input ``name`` [s] (nan if none yet)."""
        stamp = self.stamp_ns[name]
        return math.nan if stamp is None else (now_ns - stamp) / _NS

    def _stale(self, name: str, now_ns: int, timeout_s: float) -> bool:
        return (now_ns - self.arrival_ns[name]) > timeout_s * _NS

    def decide_mode(self, now_ns: int) -> str:
        """The mode the inputs call for at ``now_ns`` (no side effect)."""
        arrival = self.arrival_ns
        if arrival['joint_states'] is None or arrival['absolute'] is None or \
                arrival['vision'] is None or arrival['reference'] is None:
            return WAITING
        cfg = self.config
        # _stale, written out (the hot path of every tick)
        if self.P is None or (now_ns - arrival['joint_states']) > cfg.joint_state_timeout_s * _NS or \
                (now_ns - arrival['absolute']) > cfg.absolute_timeout_s * _NS or \
                (self.theta_ref is None and self._joint_law):
            return FAULT
        if (now_ns - arrival['vision']) > cfg.vision_timeout_s * _NS:
            return DAMPING
        return RUNNING

    def tick(self, now_ns: int, dt_s: float) -> tuple[float, float, float] | None:
        """One control tick at ``now_ns``: the torque to publish (3,) [N m], or None (waiting).

        Parameters
        ----------
        now_ns : int
            The tick's time on the samples' clock [ns].
        dt_s : float
            Time since the previous tick [s], > 0 (the period, or a multiple of it after
            skipped ticks): the integral of f(Y) advances by it in running mode.

        Returns
        -------
        tuple of 3 float or None
            ``tau_a`` [N m] of the mode decided at ``now_ns`` (:meth:`decide_mode`): the law's in
            running mode, damping only when vision is stale, zeros in fault; None while waiting
            for the first sample of every input.

        Raises
        ------
        ValueError
            If ``dt_s`` is not positive.
        """
        if not dt_s > 0.0:
            raise ValueError(f'dt_s must be > 0, got {dt_s!r}')
        mode = self.decide_mode(now_ns)
        tau = self._ZERO
        try:
            joint = self._joint_law
            if mode == RUNNING:
                if joint:
                    tau = self.joint.step(self.theta_ref, self.theta, self.theta_dot, dt_s)
                else:
                    Y = rotated_error(self.Xi_ref_px, self.Xi_px, self.config.law.rotation_rad)
                    tau = self.pid.step(Y, self.theta_dot, self.P, dt_s)
            elif mode == DAMPING:
                tau = self.joint.damping(self.theta_dot) if joint else self.pid.damping(self.theta_dot, self.P)
        except ValueError:      # the laws refuse non-finite inputs without changing their state
            tau = (math.nan,) * 3
        if not (math.isfinite(tau[0]) and math.isfinite(tau[1]) and math.isfinite(tau[2])):
            self.counters['nonfinite_outputs'] += 1
            mode, tau = FAULT, self._ZERO
        if mode != self.mode:
            self.transitions[f'{self.mode}_to_{mode}'] += 1
            self.mode = mode
        self.counters[_TICKS[mode]] += 1
        if mode == WAITING:
            return None
        self.tau = tau
        return tau
