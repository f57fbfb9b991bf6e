"""N offline closed loops stepped together: the research engine's core.

:func:`run_ensemble` runs N :class:`~pprobot_model.experiment.ExperimentSetup` at once, each
with its own rig, gains, reference, noise and seed, with the offline experiment's timing model
unchanged (see :mod:`pprobot_model.experiment`): per 0.5 ms tick the quantised incremental
encoders and their backward-difference velocity (and optional low-pass), every 15 ms the
absolute encoders and S rebuilt from them (a near-singular S gives zero torque until the next
sample), every 5 ms an exposure delivered 5 ms later with the run's noise drawn exactly as
``run_experiment`` draws it (``np.random.default_rng(seed).normal`` per exposure), zero torque
until the first vision sample, the run's law (``law``: eq. 44 with its saturation, integral
clamp and torque clip, or the joint PID of :mod:`pprobot_model.joint_law` towards the joint
set-points its belief gives each reference, a set-point its believed legs cannot reach giving
zero torque as the core's fault does), then the plant (RK4 substeps, actuator limits,
mechanical stops).  Each run has its own belief (the controller's model of the rig, in its
``ControllerConfig``) and its own truth (its ``Rig``): runs with different calibration errors
share a batch.

The ticks are compiled (:func:`pprobot_model.kernel.ensemble_ticks`: run by run the absolute
sample with S and its pseudo-inverses, the exposure and its delivery on the ticks that have
them, the encoders, velocity, the law and the actuator limits; then the scalar plant's own
:func:`pprobot_model.kernel.plant_runs` for all the runs at once, vectorised); this function
comes back to Python only at set-points, every 1000 ticks (progress) and where a run is
flagged.  Run by run the result equals ``run_experiment`` of the same setup (the tests check
1e-9 px on the trajectory and 1e-9 on every metric; it is equal to the last bit: the compiled
events use the C library's ``sin``, ``cos`` and ``atan2`` as the scalar experiment's
:mod:`math` does).

A run that leaves the workspace (a mechanical stop), meets a near-singular S, or diverges
(non-finite, or an image error above :attr:`EnsembleOptions.max_error_px`) is flagged:
``stable`` false with a ``reason``, its metrics computed over what was simulated until then, and
it is masked out of further stepping.  It never stops the batch.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .ensemble_dynamics import COMMON_TIMING, PlantArrays
from . import kernel
from .kernel import ensemble_ticks, law_constants
from .experiment import ExperimentSetup
from .kinematics import WorkspaceError
from .lockstep import SIM_EPOCH_NS
from .metrics import metrics_from_stamps
from .plant import Plant
from .reference import Reference, set_points
from .schedule import Schedule

__all__ = ['EnsembleOptions', 'EnsembleRun', 'run_ensemble', 'reference_events', 'FLAG_REASONS']

FLAG_REASONS = ('mechanical_stop', 'singular_jacobian', 'diverged', 'non_finite')
"""Why a run was flagged (``EnsembleRun.reason``)."""

_REASON_OF_FLAG = np.full(max(kernel.FLAG_STOP, kernel.FLAG_SINGULAR, kernel.FLAG_DIVERGED, kernel.FLAG_NON_FINITE) + 1,
                          None, dtype=object)
for _code, _reason in ((kernel.FLAG_STOP, 'mechanical_stop'), (kernel.FLAG_SINGULAR, 'singular_jacobian'),
                      (kernel.FLAG_DIVERGED, 'diverged'), (kernel.FLAG_NON_FINITE, 'non_finite')):
    _REASON_OF_FLAG[_code] = _reason
"""FLAG_REASONS by kernel.ensemble_ticks' flag code (0: not flagged)."""


@dataclass(frozen=True)
class EnsembleOptions:
    """What flags a run, and what is recorded.

    Parameters
    ----------
    flag_on_stop : bool
        A tick at a mechanical stop flags the run (``mechanical_stop``).  False: the run goes on
        held at the stop, as the scalar experiment does, and ``stops`` counts the ticks.
    flag_on_singular : bool
        A near-singular S flags the run (``singular_jacobian``).  False: zero torque until the
        next absolute sample, as the scalar experiment does; ``faults`` counts them.
    max_error_px : float
        An exposure whose true image error ``||Xi* - Xi||`` exceeds this flags the run
        (``diverged``) [px]; ``inf`` disables it.
    record : bool
        Keep every run's time series (the fields of ExperimentResult) in ``EnsembleRun.series``;
        otherwise only what the metrics need.
    tail_s : float
        ``EnsembleRun.tail_tau_nm`` is the mean applied torque over the run's last ``tail_s`` [s].
    """

    flag_on_stop: bool = True
    flag_on_singular: bool = True
    max_error_px: float = 200.0
    record: bool = False
    tail_s: float = 0.5

    def __post_init__(self):
        if not self.max_error_px > 0.0:
            raise ValueError(f'max_error_px must be > 0 px, got {self.max_error_px!r}')


@dataclass
class EnsembleRun:
    """One run of an ensemble: its metrics (the keys of ``ExperimentResult.as_dict()``) and flag."""

    index: int                 # position in the setups given to run_ensemble
    metrics: dict              # metrics.json keys + min_abs_sin_alpha, stops, faults
    stable: bool               # not flagged
    reason: str | None         # one of FLAG_REASONS, None when stable
    flagged_at_s: float | None  # end time of the tick that flagged it [s]
    simulated_s: float         # simulated time actually stepped [s]
    series: dict = field(default_factory=dict, repr=False)   # with options.record: t_s, X_m, Xi_true_px, ...
    tail_tau_nm: np.ndarray | None = None   # (3,) mean applied torque over the last options.tail_s [N m] (nan if flagged before)
    final_X_m: np.ndarray | None = None     # (2,) end-effector position at the end of the last simulated tick [m]

    def as_row(self) -> dict:
        """Flat metrics (``per_segment`` left out), ``stable``, ``reason``, and ``tail_tau_nm``
        and ``final_X_m`` as lists (None when the run was flagged before its end)."""
        row = {k: v for k, v in self.metrics.items() if k != 'per_segment'}
        row.update(stable=self.stable, reason=self.reason or '')
        whole = self.tail_tau_nm is not None and bool(np.all(np.isfinite(self.tail_tau_nm)))
        row.update(tail_tau_nm=[float(v) for v in self.tail_tau_nm] if whole else None,
                   final_X_m=[float(v) for v in self.final_X_m] if whole else None)
        return row


def reference_events(setup: ExperimentSetup, n: int, T_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The set-points ``run_experiment`` feeds its controller over ``n`` ticks of ``T_ns`` [ns].

    Returns ``(ticks (e,), values (e, 2) [px], stamps (e,) [ns])``: the set-points of
    :func:`~pprobot_model.reference.set_points` stamped before the run's end, each in force from
    the first tick whose stamp ``SIM_EPOCH_NS + k T_ns`` reaches its own (integer nanoseconds,
    as the lockstep inputs apply them).
    """
    horizon = SIM_EPOCH_NS + n * T_ns
    ticks, values, stamps = [], [], []
    for stamp, value in set_points(Reference(setup.reference), SIM_EPOCH_NS):
        if stamps and stamp >= horizon:
            break
        ticks.append(max(0, -(-(stamp - SIM_EPOCH_NS) // T_ns)))
        values.append(value)
        stamps.append(stamp)
    return (np.array(ticks, dtype=np.int64), np.array(values, dtype=float).reshape(-1, 2),
            np.array(stamps, dtype=np.int64))


def _common(setups: Sequence[ExperimentSetup], name: str):
    v0 = setups[0].rig[name]
    for i, s in enumerate(setups):
        if s.rig[name] != v0:
            raise ValueError(f'{name}: every run of an ensemble needs the same value '
                             f'(run 0 has {v0!r}, run {i} has {s.rig[name]!r})')
    return v0


class _Runs:
    """Per-run controller constants and state of the active runs (run axis last)."""

    def __init__(self, setups: Sequence[ExperimentSetup]):
        cfgs = [s.controller for s in setups]
        self.P = PlantArrays.from_rigs([s.rig for s in setups])
        T = setups[0].rig['timing.control_period_s']
        self.K = law_constants(cfgs, T)                              # (N_LAW, N) the laws' constants
        self.Lc = np.array([c.belief.proximal_m for c in cfgs], dtype=float).T.copy()   # (3, N) believed proximal links
        self.min_cond = np.array([c.min_jacobian_conditioning for c in cfgs], dtype=float)
        self.zj = np.zeros((3, len(setups)))                         # joint PID integral [rad s]
        self.tau_tail = np.zeros((3, len(setups)))
        self.noise = np.array([s.vision_noise_px for s in setups], dtype=float)
        plants = [Plant(s.rig) for s in setups]
        # (N_STATE, N) the plants' states (kernel.plant_runs): x, y, vx, vy, theta (3), geometry (12)
        self.Z = np.ascontiguousarray(np.array([p._S for p in plants], dtype=float).reshape(len(setups), -1).T)
        self.last_q = np.zeros((3, len(setups)))                     # velocity estimator
        self.theta_dot = np.zeros((3, len(setups)))
        self.z = np.zeros((2, len(setups)))                          # integral of f(Y)
        self.S_ok = np.zeros(len(setups), dtype=bool)
        self.Sp = np.zeros((2, 3, len(setups)))                      # S^+ rows
        self.STp = np.zeros((3, 2, len(setups)))                     # (S^T)^+ rows
        self.latest = np.full((2, len(setups)), np.nan)
        self.tau_peak = np.zeros((3, len(setups)))
        self.min_sin = np.full(len(setups), np.inf)
        self.stops = np.zeros(len(setups), dtype=np.int64)
        self.faults = np.zeros(len(setups), dtype=np.int64)
        self.noise_draws = None                                      # (m, 2, N), set by the caller

    _PER_RUN = ('K', 'Lc', 'zj', 'tau_tail', 'min_cond', 'noise', 'Z', 'last_q', 'theta_dot', 'z', 'S_ok', 'Sp',
                'STp', 'latest', 'tau_peak', 'min_sin', 'stops', 'faults', 'noise_draws')

    @property
    def x(self) -> np.ndarray:
        """(N,) end-effector x [m] (a view of Z)."""
        return self.Z[kernel.S_X]

    @property
    def y(self) -> np.ndarray:
        """(N,) end-effector y [m] (a view of Z)."""
        return self.Z[kernel.S_Y]

    @property
    def theta(self) -> np.ndarray:
        """(3, N) continuous active joint angles [rad] (a view of Z)."""
        return self.Z[kernel.S_TH:kernel.S_TH + 3]

    @property
    def G(self) -> np.ndarray:
        """(12, N) leg geometry, :func:`pprobot_model.kernel.geometry_runs`' rows (a view of Z)."""
        return self.Z[kernel.S_G:]

    def keep(self, mask: np.ndarray) -> None:
        """Drop the runs where ``mask`` is false (masked out of further stepping)."""
        for name in self._PER_RUN:      # C order: the layout the compiled tick is cached for
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[..., mask]))
        self.P = self.P.take(mask)


def _joint_setpoint(config, Xi_ref_px) -> tuple[np.ndarray, bool]:
    """The joint set-point (3,) [rad] the core's belief gives a set-point [px], and whether the
    believed legs reach it (ControllerCore: unreachable is a fault, zero torque)."""
    try:
        return np.array(config.belief.joint_setpoint((float(Xi_ref_px[0]), float(Xi_ref_px[1])))), True
    except WorkspaceError:
        return np.full(3, np.nan), False


def run_ensemble(setups: Sequence[ExperimentSetup], duration_s: float | None = None,
                 options: EnsembleOptions = EnsembleOptions(),
                 progress: Callable[[int, int], None] | None = None) -> list[EnsembleRun]:
    """Run N closed loops together; one :class:`EnsembleRun` per setup, in order.

    Parameters
    ----------
    setups : sequence of ExperimentSetup (N >= 1)
        Rigs, gains, references, seeds and noise may all differ; the timing parameters
        (:data:`~pprobot_model.ensemble_dynamics.COMMON_TIMING`) and the duration must not.
    duration_s : float, optional
        Simulated time of every run [s] (default: the setups' common ``duration_s``).
    options : EnsembleOptions
    progress : callable(done_ticks, total_ticks), optional
        Called every 1000 ticks.

    Raises
    ------
    ValueError
        No setups, differing timing or durations (the message names the parameter).
    """
    setups = list(setups)
    if not setups:
        raise ValueError('setups: an ensemble needs at least one run')
    for i, s in enumerate(setups):
        if getattr(s, 'vision', 'projected') != 'projected':
            raise ValueError(f'vision: the ensemble measures the projected image position only; run {i} has '
                             f'{s.vision!r} (use run_experiment)')
    T, vision_period, vision_delay_s, abs_period, substeps = (_common(setups, n) for n in COMMON_TIMING)
    if duration_s is None:
        durations = {s.duration_s for s in setups}
        if len(durations) != 1:
            raise ValueError(f'duration_s: every run of an ensemble needs the same duration, got {sorted(durations)}')
        duration_s = durations.pop()
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f'duration_s must be finite and > 0 s, got {duration_s!r}')
    N = len(setups)
    n = int(round(duration_s / T))
    # the rig's timing in ticks, rounded once by the Schedule the plant and the controller use;
    # the ground truth's period is the plant's own (ExperimentSetup.plant), so it is per run
    schedule_of = functools.lru_cache(maxsize=None)(
        lambda plant: Schedule.from_timing(T, vision_period, abs_period, vision_delay_s, plant))
    common = schedule_of(setups[0].plant)
    vision_every, vision_delay, abs_every = common.vision_every, common.delivery_ticks, common.absolute_every
    n_exp = len(range(0, n, vision_every))

    R = _Runs(setups)
    P_all = R.P                              # every run's constants (R.P loses the retired runs)
    # the scalar loop's noise: one rng.normal(0, sigma, 2) per exposure, the same stream drawn at once
    R.noise_draws = np.zeros((n_exp, 2, N))
    for i, s in enumerate(setups):
        if s.vision_noise_px > 0.0:
            R.noise_draws[:, :, i] = np.random.default_rng(s.seed).normal(0.0, s.vision_noise_px, (n_exp, 2))
    T_ns = int(round(T * 1e9))
    events = [reference_events(s, n, T_ns) for s in setups]
    xr = np.array([ev[1][0] for ev in events]).T.copy()            # (2, N) current set-point
    # joint_pid: the believed joint set-point of every set-point (nan, not ok: unreachable)
    setpoints = [[_joint_setpoint(s.controller, v) for v in ev[1]] if s.controller.law == 'joint_pid'
                 else [(np.full(3, np.nan), True)] * len(ev[1]) for s, ev in zip(setups, events)]
    thr = np.array([sp[0][0] for sp in setpoints]).T.copy()        # (3, N) current joint set-point
    sp_ok = np.array([sp[0][1] for sp in setpoints])
    by_tick: dict[int, list[tuple[int, np.ndarray, np.ndarray, bool]]] = {}
    for i, (ticks, values, _) in enumerate(events):
        for k, v, (th, ok) in zip(ticks[1:], values[1:], setpoints[i][1:]):
            by_tick.setdefault(int(k), []).append((i, v, th, ok))
    tail_from = n - max(1, int(round(options.tail_s / T)))

    ids = np.arange(N)                       # original index of each active run
    X_log = np.full((n, 2, N), np.nan)
    meas_log = np.full((n_exp, 2, N), np.nan)
    if options.record:
        tau_log = np.full((n, 3, N), np.nan)
        used_log = np.full((n, 2, N), np.nan)
        integ_log = np.full((n, 2, N), np.nan)
        jinteg_log = np.full((n, 3, N), np.nan)
    end_tick = np.full(N, n, dtype=np.int64)   # ticks simulated per run
    reason = [None] * N
    final = {}                               # counters of runs that left the active set

    def retire(mask_out: np.ndarray, k: int, why: np.ndarray) -> None:
        nonlocal ids
        for j in np.nonzero(mask_out)[0]:
            i = ids[j]
            end_tick[i] = k + 1
            reason[i] = str(why[j])
            final[i] = (float(R.min_sin[j]), int(R.stops[j]), int(R.faults[j]), R.tau_peak[:, j].copy(),
                        R.tau_tail[:, j].copy())
        keep = ~mask_out
        R.keep(keep)
        ids = ids[keep]

    h_step = T / substeps                    # the scalar plant's RK4 step
    tau_s, seen = np.empty((3, N)), np.empty(N, dtype=bool)   # the tick's torques, and vision seen
    flags = np.zeros(N, dtype=np.int64)
    ev = np.zeros(kernel.N_EVENTS, dtype=np.int64)
    ev[kernel.E_ABS_EVERY], ev[kernel.E_VISION_EVERY], ev[kernel.E_VISION_DELAY] = abs_every, vision_every, vision_delay
    ev[kernel.E_TAIL_FROM] = tail_from
    ev[kernel.E_FLAG_STOP], ev[kernel.E_FLAG_SINGULAR] = options.flag_on_stop, options.flag_on_singular
    # the ticks where Python has something to do (set-points, progress, the end): between two,
    # ensemble_ticks steps every run with its sensor events without coming back here
    is_event = np.zeros(n + 1, dtype=bool)
    is_event[::1000] = True
    is_event[[t for t in by_tick if 0 <= t < n] + [n]] = True
    event_ticks = np.flatnonzero(is_event)
    next_event = event_ticks[np.searchsorted(event_ticks, np.arange(n), side='right')]
    err_state = np.seterr(all='ignore')
    try:
        k = 0
        while k < n:
            if not len(ids):
                break
            if k in by_tick:
                for i, v, th, ok in by_tick[k]:
                    xr[:, i] = v
                    thr[:, i] = th
                    sp_ok[i] = ok
            P = R.P
            ticks = 1 if options.record else int(next_event[k]) - k
            if tau_s.shape[1] != len(ids):
                tau_s, seen, flags = np.empty((3, len(ids))), np.empty(len(ids), dtype=bool), np.zeros(len(ids), dtype=np.int64)
            done = ensemble_ticks(ev, k, ticks, options.max_error_px, T, R.K, P.inc_quantum, P.tau_max, ids, xr, thr,
                                  sp_ok, R.S_ok, R.latest, R.Sp, R.STp, R.Z, R.last_q, R.theta_dot, R.z, R.zj, P.C,
                                  h_step, substeps, tau_s, seen, R.tau_peak, R.stops, R.tau_tail, X_log,
                                  P.abs_quantum, R.Lc, R.min_cond, R.min_sin, R.faults, P.camera, R.noise,
                                  R.noise_draws, meas_log, flags)
            k += done - 1                    # the last tick stepped
            if options.record:
                used_log[k, 0, ids] = np.where(seen, R.latest[0], np.nan)
                used_log[k, 1, ids] = np.where(seen, R.latest[1], np.nan)
                tau_log[k][:, ids] = tau_s
                integ_log[k][:, ids] = R.z
                jinteg_log[k][:, ids] = R.zj
            flagged = flags != 0
            if flagged.any():
                retire(flagged, k, _REASON_OF_FLAG[flags])
            if progress is not None and (k + 1) % 1000 == 0:
                progress(k + 1, n)
            k += 1
    finally:
        np.seterr(**err_state)
    for j, i in enumerate(ids):
        final[i] = (float(R.min_sin[j]), int(R.stops[j]), int(R.faults[j]), R.tau_peak[:, j].copy(),
                    R.tau_tail[:, j].copy())
    if progress is not None:
        progress(n, n)

    # every run's true image positions at once (camera.project, element by element: the same floats)
    u_true, v_true = P_all.project(X_log[:, 0, :], X_log[:, 1, :])          # (n, N) [px]
    # as run_experiment scores it: integer-nanosecond stamps, set-points at their own stamps
    all_tick_ns = SIM_EPOCH_NS + np.arange(n, dtype=np.int64) * T_ns
    all_exp_ns = all_tick_ns[::vision_every]
    runs = []
    for i, s in enumerate(setups):
        ne = int(end_tick[i])
        me = len(range(0, ne, vision_every))
        ticks, values, stamps = events[i]
        Xm = X_log[:ne, :, i]
        Xi_true = np.stack([u_true[:ne, i], v_true[:ne, i]], axis=-1)
        meas = meas_log[:me, :, i]
        min_sin, stops, faults, peak, tail_sum = final[i]
        tick_ns = all_tick_ns[:ne]
        end_ns = SIM_EPOCH_NS + ne * T_ns
        in_run = stamps < end_ns
        in_run[0] = True
        exp_ns = all_exp_ns[:me]
        truth = schedule_of(s.plant).truth_ticks(ne)     # the ticks a bag holds
        metrics = metrics_from_stamps(SIM_EPOCH_NS, end_ns, stamps[in_run], values[in_run],
                                      tick_ns[truth] + T_ns, Xi_true[truth], exp_ns, meas, tick_ns[:1],
                                      peak[None, :], warmup_s=s.warmup_s)
        metrics.pop('analysis_end_s', None)
        metrics.update(min_abs_sin_alpha=min_sin, stops=stops, faults=faults)
        series = {}
        if options.record:
            ref = values[np.searchsorted(ticks, np.arange(ne), side='right') - 1]
            series = dict(t_s=(tick_ns + T_ns - SIM_EPOCH_NS) / 1e9, X_m=Xm.copy(), Xi_true_px=Xi_true, Xi_ref_px=ref,
                          Xi_used_px=used_log[:ne, :, i].copy(), tau_nm=tau_log[:ne, :, i].copy(),
                          integral_px_s=integ_log[:ne, :, i].copy(),
                          joint_integral_rad_s=jinteg_log[:ne, :, i].copy(), t_exposure_s=(exp_ns - SIM_EPOCH_NS) / 1e9,
                          Xi_meas_px=meas.copy())
        flagged = reason[i] is not None
        tail_ticks = n - tail_from
        tail = tail_sum / tail_ticks if ne == n else np.full(3, np.nan)
        runs.append(EnsembleRun(i, metrics, not flagged, reason[i], float(ne * T) if flagged else None,
                                float(ne * T), series, tail, Xm[-1].copy() if ne else np.full(2, np.nan)))
    return runs
