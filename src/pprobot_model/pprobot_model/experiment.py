"""The offline closed-loop experiment: the rig's timing, much faster than real time.

The offline driver of the one closed-loop core: the plant side is the
:class:`~pprobot_model.rig_clock.RigClock` the plant node steps, the controller side the
:class:`~pprobot_model.controller_core.ControllerCore` the controller node ticks, fed through
the :class:`~pprobot_model.lockstep.LockstepInputs` of the lockstep controller node.  Only the
carrier differs from the lockstep graph: samples go by function call instead of DDS.  Per
control tick ``k`` (simulated time ``SIM_EPOCH_NS + k T``, ``T = timing.control_period_s``):

1. the incremental encoders are sampled (quantised), every ``timing.absolute_period_s`` the
   absolute encoders (theta, alpha; quantised) too, and the camera exposes every
   ``timing.vision_period_s``;
2. the controller gets them, plus the measurement of the exposure ``timing.vision_delay_s``
   earlier and the set-points in force, and computes eq. 44 (zero torque while it waits for
   its first inputs);
3. the plant holds that torque for one period, and the frames whose camera latency
   (``camera_latency_s`` of the plant section) has elapsed are measured: with ``vision:
   projected`` (the default) the true projection plus Gaussian noise of ``vision_noise_px``,
   with ``vision: rendered`` the rendered image measured by the ROS-free tracker, as on the
   graph.

Deterministic for a seed.  The metrics come from the same stamped series a bag of the graph
holds, through the same function as ``pprobot report``
(:func:`~pprobot_model.metrics.metrics_from_stamps`), so a lockstep graph run and
``pprobot experiment --vision rendered`` on the same files give the same metrics.
"""
from __future__ import annotations

import gc
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from .camera import project
from .control_law import CONTROLLER_NODE, ControllerConfig
from .controller_core import CORE_DEFAULTS, CORE_PARAMS, ControllerCore, CoreConfig, WAITING
from .lockstep import SIM_EPOCH_NS, LockstepInputs
from .metrics import metrics_from_stamps
from .params import ParamSpec, merge_params_files, own_section_names, validate_params
from .reference import REFERENCE_NODE, Reference, ReferenceConfig, set_points
from .registry import refuse_unknown
from .rig import RIG_PARAMS, Rig
from .plant_config import PlantConfig
from .rig_clock import RigClock
from .schedule import ABSOLUTE

__all__ = ['EXPERIMENT_PARAMS', 'EXPERIMENT_NODE', 'VISION_MODES', 'ExperimentSetup',
           'ExperimentResult', 'core_config', 'load_experiment', 'run_experiment',
           'experiment_files']

EXPERIMENT_NODE = 'experiment'
PLANT_NODE = 'plant'
TRACKER_NODE = 'tracker'
VISION_MODES = ('projected', 'rendered')
"""How the offline experiment measures an exposure: the true projection plus Gaussian noise,
or the rendered image through the ROS-free tracker (as the graph does)."""

_P = ParamSpec
EXPERIMENT_PARAMS: tuple[ParamSpec, ...] = (
    _P('duration_s', 'float', 'length of the run [s]', 0.0, None, True),
    _P('warmup_s', 'float', 'segments starting before this time are not scored [s]', 0.0),
    _P('seed', 'int', 'seed of the measurement noise [-]', 0),
    _P('vision_noise_px', 'float',
       'standard deviation of the projected vision measurement noise [px]', 0.0, 10.0),
    _P('vision', 'str', 'projected (true projection + noise) or rendered (image + tracker) [-]',
       choices=VISION_MODES),
)
_EXPERIMENT_DEFAULTS = {'duration_s': 20.0, 'warmup_s': 5.0, 'seed': 0, 'vision_noise_px': 0.02,
                        'vision': 'projected'}


@dataclass(frozen=True)
class ExperimentSetup:
    """Everything a run needs, validated.

    ``rig`` is the truth the plant simulates, ``controller`` the law (gains, saturation, limits)
    and the controller's belief of the rig (``controller.belief``); ``controller_section_names``
    the names the controller's own sections set (a ``/**`` override does not reach the
    controller for those, as in rcl: :func:`pprobot_tools.overrides.apply_overrides`);
    ``core_params`` the controller's
    mode-machine parameters (:data:`~pprobot_model.controller_core.CORE_PARAMS`), ``plant``
    the plant node's (camera latency, watchdog, brake), ``tracker_params`` the tracker's
    section (``vision: rendered``).
    """

    rig: Rig
    controller: ControllerConfig
    reference: ReferenceConfig
    duration_s: float
    warmup_s: float
    seed: int
    vision_noise_px: float
    files: tuple = ()
    vision: str = 'projected'
    plant: PlantConfig = PlantConfig()
    core_params: Mapping = None
    tracker_params: Mapping = None
    controller_section_names: frozenset = frozenset()

    def replace(self, **changes) -> 'ExperimentSetup':
        d = dict(self.__dict__)
        d.update(changes)
        return ExperimentSetup(**d)


def experiment_files(path: str | Path, config_dir: str | Path | None = None) -> list[Path]:
    """The parameter files of an experiment, in the order they apply.

    The base files ``rig.yaml``, ``controller.yaml`` and ``reference.yaml`` of ``config_dir``
    (default: the parent of the experiment file's folder, i.e. ``config/`` for
    ``config/experiments/x.yaml``), ``plant.yaml`` and ``vision.yaml`` when there, then the
    experiment file, which overrides them: the same files, in the same order, as the nodes'
    ``--params-file`` arguments (scripts/run_graph.sh).
    """
    path = Path(path)
    base = Path(config_dir) if config_dir is not None else path.resolve().parent.parent
    files = [base / 'rig.yaml', base / 'controller.yaml', base / 'reference.yaml']
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f'{f}: base parameter file of {path} not found (use --config-dir)')
    files += [f for f in (base / 'plant.yaml', base / 'vision.yaml') if f.is_file()]
    return files + [path]


def load_experiment(path: str | Path, config_dir: str | Path | None = None) -> ExperimentSetup:
    """Read an experiment file and its base files; raises ParameterError naming a bad parameter.

    A name in any of the files that no node of the graph declares is refused first, as the nodes
    refuse it (:class:`~pprobot_model.registry.UnknownParameterError`, one line per name).
    The plant's rig (the truth, ``setup.rig``) comes from the files merged for the plant node
    (``/**`` and ``/**/plant``); the controller's configuration, its belief of the rig
    included (``setup.controller.belief``), from the files merged for the controller node
    (``/**`` and ``/**/controller``, its own section ranking above ``/**`` as in rcl), so a
    rig value in the controller's section is a calibration error, as on the graph.
    """
    files = experiment_files(path, config_dir)
    refuse_unknown(files)
    rig = Rig.from_file(*files)
    controller_params = merge_params_files(files, CONTROLLER_NODE)
    controller = ControllerConfig.from_params(controller_params)
    core_names = {s.name for s in CORE_PARAMS}
    core_params = dict(CORE_DEFAULTS)
    core_params.update({k: x for k, x in controller_params.items() if k in core_names})
    reference = ReferenceConfig.from_params(merge_params_files(files, REFERENCE_NODE))
    plant = PlantConfig.from_params(merge_params_files(files, PLANT_NODE))
    tracker_params = {k: x for k, x in merge_params_files(files, TRACKER_NODE).items()
                      if k not in _RIG_NAMES}
    exp = dict(_EXPERIMENT_DEFAULTS)
    # the /** section of rig.yaml reaches every node name, this one too: leave the rig's names out
    exp.update({k: x for k, x in merge_params_files(files, EXPERIMENT_NODE).items() if k not in _RIG_NAMES})
    v = validate_params(EXPERIMENT_PARAMS, exp)
    return ExperimentSetup(rig, controller, reference, v['duration_s'], v['warmup_s'], v['seed'],
                           v['vision_noise_px'], tuple(str(f) for f in files), v['vision'], plant,
                           core_params, tracker_params, own_section_names(files, CONTROLLER_NODE))


_RIG_NAMES = frozenset(s.name for s in RIG_PARAMS)


@dataclass
class ExperimentResult:
    """Time series of a run (one row per control tick unless noted) and its metrics."""

    t_s: np.ndarray             # (n,) end of each tick, where X_m is [s]
    X_m: np.ndarray             # (n, 2) true end-effector position at the end of each tick [m]
    Xi_true_px: np.ndarray      # (n, 2) true image position [px]
    Xi_ref_px: np.ndarray       # (n, 2) reference in force during each tick [px]
    Xi_used_px: np.ndarray      # (n, 2) measurement the controller used (NaN while waiting) [px]
    tau_nm: np.ndarray          # (n, 3) commanded torque of each tick (as motor_torques) [N m]
    integral_px_s: np.ndarray   # (n, 2) integral of f(Y) [px s] (zeros with law: joint_pid)
    t_exposure_s: np.ndarray    # (m,) exposure times of the measured frames [s]
    Xi_meas_px: np.ndarray      # (m, 2) measured image positions (NaN: tracker lost it) [px]
    min_abs_sin_alpha: float    # smallest |sin alpha_i| along the run [-]
    stops: int                  # ticks spent at a mechanical stop
    faults: int                 # absolute-encoder samples giving a near-singular S (zero torque until the next)
    metrics: dict
    modes: dict = None          # ticks per controller mode (waiting, running, damping, fault)
    joint_integral_rad_s: np.ndarray = None   # (n, 3) law: joint_pid: integral of the joint errors [rad s]

    def as_dict(self) -> dict:
        return dict(self.metrics, min_abs_sin_alpha=self.min_abs_sin_alpha, stops=self.stops,
                    faults=self.faults)


def _tracker(setup: ExperimentSetup):
    """The ROS-free tracker of the graph's tracker_node, configured from the vision section."""
    try:
        from pprobot_vision.tracker import MarkerTracker, TrackerConfig
    except ImportError as exc:      # pragma: no cover - pprobot_vision is installed with the model
        raise RuntimeError('vision: rendered needs the pprobot_vision package (its tracker)') from exc
    return MarkerTracker(TrackerConfig.from_params(dict(setup.tracker_params or {})))


def core_config(setup: ExperimentSetup) -> CoreConfig:
    """The controller core's configuration of ``setup``: its law, mode machine and the rig's timing."""
    params = dict(CORE_DEFAULTS)
    params.update(setup.core_params or {})
    v = validate_params(CORE_PARAMS, params)
    rig = setup.rig
    return CoreConfig(setup.controller, rig['timing.control_period_s'], rig['timing.vision_period_s'],
                      v['vision_timeout_frames'], v['joint_state_timeout_s'], v['absolute_timeout_s'],
                      rig['timing.absolute_period_s'], rig['timing.vision_delay_s'])


def _rows(log: list, width: int) -> np.ndarray:
    """A per-tick log of ``width``-tuples as a float array (n, width): the same values as
    ``np.array(log, dtype=float)``, without building an object per row (2-3x faster)."""
    return np.fromiter(itertools.chain.from_iterable(log), dtype=float, count=len(log) * width).reshape(-1, width)


def run_experiment(setup: ExperimentSetup, duration_s: float | None = None,
                   tracker=None) -> ExperimentResult:
    """Run the closed loop offline; see the module docstring for the timing.

    Parameters
    ----------
    setup : ExperimentSetup
    duration_s : float, optional
        Overrides ``setup.duration_s`` [s].
    tracker : object with ``update(image) -> result``, optional
        For ``vision: rendered``: the tracker measuring each image (default: the graph's
        :class:`pprobot_vision.tracker.MarkerTracker` with the vision section's parameters).
    """
    rig = setup.rig
    duration = setup.duration_s if duration_s is None else duration_s
    rendered = setup.vision == 'rendered'
    clock = RigClock(rig, setup.plant, render=rendered)
    schedule = clock.schedule
    if rendered:
        schedule.check_lockstep()
        tracker = tracker if tracker is not None else _tracker(setup)
    core = ControllerCore(core_config(setup))
    inputs = LockstepInputs(core, core.config.schedule(), SIM_EPOCH_NS)
    plant = clock.plant
    T_ns = schedule.period_ns
    n = int(round(duration / schedule.period_s))
    rng = np.random.default_rng(setup.seed)
    noise = setup.vision_noise_px
    refs = set_points(Reference(setup.reference), SIM_EPOCH_NS)
    next_ref = next(refs, None)
    ref_log = []                  # (stamp, Xi*) as reference_px would carry them
    # per-tick logs as Python lists (a numpy row store costs ~1 us each in this loop)
    X, Xi_ref, Xi_used, tau_log, integ = [], [], [], [], []
    nan2 = (math.nan, math.nan)
    exposures, meas = [], []
    min_sin = math.inf
    horizon = SIM_EPOCH_NS + n * T_ns
    joint = setup.controller.law == 'joint_pid'
    law_state = core.joint if joint else core.pid     # whose integral is logged
    # no cyclic garbage collection while the loop runs (it makes no cycles; the collector's
    # passes over the growing logs cost ~15 % of the run), restored as it was after
    gc_enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(n):
            now = SIM_EPOCH_NS + k * T_ns
            # set-points are offered ahead of time, as the lockstep reference node publishes them
            while next_ref is not None and next_ref[0] <= now + T_ns and next_ref[0] < horizon:
                inputs.offer_reference(next_ref[1], next_ref[0])
                ref_log.append(next_ref)
                next_ref = next(refs, None)
            flags = clock.begin_tick()
            inputs.offer_joint_state(plant.incremental_encoders(), now)
            if flags & ABSOLUTE:
                th_abs, al_abs = plant.absolute_encoders()
                inputs.offer_absolute(th_abs, al_abs, now)
                min_sin = min(min_sin, min(abs(math.sin(a)) for a in plant.alpha()))
            _, tau = inputs.step()
            clock.feed(tau)
            clock.end_tick()
            state = plant.state
            X.append((state[0], state[1]))          # state at the end of the tick
            Xi_ref.append(core.Xi_ref_px or nan2)
            Xi_used.append(nan2 if core.mode == WAITING or core.Xi_px is None else core.Xi_px)
            tau_log.append(tau)
            integ.append(law_state.integral)
            frame = clock.pop_released()
            while frame is not None:
                exposure_ns = SIM_EPOCH_NS + frame.exposure_tick * T_ns
                if rendered:
                    result = tracker.update(frame.slot.pixels)
                    xi = (result.x_px, result.y_px) if result.found else None
                else:
                    xi = frame.Xi_px
                    if noise > 0.0:
                        e = rng.normal(0.0, noise, 2)
                        xi = (xi[0] + e[0], xi[1] + e[1])
                inputs.offer_vision(xi, exposure_ns)
                exposures.append(exposure_ns)
                meas.append(nan2 if xi is None else xi)
                clock.recycle(frame)
                frame = clock.pop_released()
    finally:
        if gc_enabled:
            gc.enable()
    X = _rows(X, 2)
    Xi_true = project(rig, X).reshape(-1, 2)
    tick_ns = SIM_EPOCH_NS + np.arange(n, dtype=np.int64) * T_ns
    tau_log = _rows(tau_log, 3)
    meas = _rows(meas, 2)
    exposures = np.array(exposures, dtype=np.int64)
    ref_ns = np.array([r[0] for r in ref_log], dtype=np.int64)
    ref_px = np.array([r[1] for r in ref_log], dtype=float).reshape(-1, 2)
    # ground truth as the plant publishes it: the state at the end of the ticks k the schedule
    # samples (TRUTH), stamped k + 1
    truth = schedule.truth_ticks(n)
    metrics = metrics_from_stamps(SIM_EPOCH_NS, horizon, ref_ns, ref_px, tick_ns[truth] + T_ns,
                                  Xi_true[truth], exposures, meas, tick_ns, tau_log,
                                  warmup_s=setup.warmup_s)
    metrics.pop('analysis_end_s', None)
    t_state = (tick_ns + T_ns - SIM_EPOCH_NS) / 1e9
    Xi_ref, Xi_used = _rows(Xi_ref, 2), _rows(Xi_used, 2)
    integ = _rows(integ, 3 if joint else 2)
    joint_integ = None
    if joint:
        joint_integ, integ = integ, np.zeros((n, 2))
    modes = {m[len('ticks_'):]: v for m, v in core.counters.items() if m.startswith('ticks_')}
    return ExperimentResult(t_state, X, Xi_true, Xi_ref, Xi_used, tau_log, integ,
                            (exposures - SIM_EPOCH_NS) / 1e9, meas, min_sin, plant.stop_count,
                            core.counters['singular_samples'], metrics, modes, joint_integ)
