"""The offline closed-loop experiment: the rig's timing, much faster than real time.

Per control tick ``k`` (``t = k T``, ``T = timing.control_period_s``):

1. the incremental encoders are sampled (quantised) and the active joint velocities estimated
   by backward difference;
2. every ``timing.absolute_period_s`` the absolute encoders (theta, alpha; quantised) are read
   and S rebuilt from them;
3. every ``timing.vision_period_s`` the camera exposes; the measured pixel position (the true
   projection plus optional Gaussian noise of ``vision_noise_px``) reaches the controller
   ``timing.vision_delay_s`` later;
4. the controller (waiting until its first vision sample) computes eq. 44; the plant holds the
   torque for one period.

Deterministic for a seed.  The same :class:`~pprobot_model.plant.Plant` is stepped by the
real-time plant node.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from .control_law import (CONTROLLER_NODE, ControllerConfig, PseudoInverses, VelocityEstimator,
                          VisualPID, jacobian_from_angles, rotated_error)
from .kinematics import SingularityError
from .metrics import compute_metrics
from .params import ParamSpec, merge_params_files, validate_params
from .plant import Plant
from .reference import REFERENCE_NODE, Reference, ReferenceConfig
from .rig import RIG_PARAMS, Rig

__all__ = ['EXPERIMENT_PARAMS', 'EXPERIMENT_NODE', 'ExperimentSetup', 'ExperimentResult',
           'load_experiment', 'run_experiment', 'experiment_files']

EXPERIMENT_NODE = 'experiment'

_P = ParamSpec
EXPERIMENT_PARAMS: tuple[ParamSpec, ...] = (
    _P('duration_s', 'float', 'length of the run [s]', 0.0, None, True),
    _P('warmup_s', 'float', 'segments starting before this time are not scored [s]', 0.0),
    _P('seed', 'int', 'seed of the measurement noise [-]', 0),
    _P('vision_noise_px', 'float', 'standard deviation of the vision measurement noise [px]', 0.0, 10.0),
)
_EXPERIMENT_DEFAULTS = {'duration_s': 20.0, 'warmup_s': 5.0, 'seed': 0, 'vision_noise_px': 0.02}


@dataclass(frozen=True)
class ExperimentSetup:
    """Everything a run needs, validated."""

    rig: Rig
    controller: ControllerConfig
    reference: ReferenceConfig
    duration_s: float
    warmup_s: float
    seed: int
    vision_noise_px: float
    files: tuple = ()

    def replace(self, **changes) -> 'ExperimentSetup':
        d = dict(self.__dict__)
        d.update(changes)
        return ExperimentSetup(**d)


def experiment_files(path: str | Path, config_dir: str | Path | None = None) -> list[Path]:
    """The parameter files of an experiment, in the order they apply.

    The base files ``rig.yaml``, ``controller.yaml`` and ``reference.yaml`` of ``config_dir``
    (default: the parent of the experiment file's folder, i.e. ``config/`` for
    ``config/experiments/x.yaml``), then the experiment file, which overrides them: the same
    files, in the same order, as the nodes' ``--params-file`` arguments.
    """
    path = Path(path)
    base = Path(config_dir) if config_dir is not None else path.resolve().parent.parent
    files = [base / 'rig.yaml', base / 'controller.yaml', base / 'reference.yaml']
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f'{f}: base parameter file of {path} not found (use --config-dir)')
    return files + [path]


def load_experiment(path: str | Path, config_dir: str | Path | None = None) -> ExperimentSetup:
    """Read an experiment file and its base files; raises ParameterError naming a bad parameter."""
    files = experiment_files(path, config_dir)
    rig = Rig.from_file(*files)
    controller = ControllerConfig.from_params(merge_params_files(files, CONTROLLER_NODE))
    reference = ReferenceConfig.from_params(merge_params_files(files, REFERENCE_NODE))
    exp = dict(_EXPERIMENT_DEFAULTS)
    # the /** section of rig.yaml reaches every node name, this one too: leave the rig's names out
    exp.update({k: x for k, x in merge_params_files(files, EXPERIMENT_NODE).items() if k not in _RIG_NAMES})
    v = validate_params(EXPERIMENT_PARAMS, exp)
    return ExperimentSetup(rig, controller, reference, v['duration_s'], v['warmup_s'], v['seed'],
                           v['vision_noise_px'], tuple(str(f) for f in files))


_RIG_NAMES = frozenset(s.name for s in RIG_PARAMS)


@dataclass
class ExperimentResult:
    """Time series of a run (one row per control tick unless noted) and its metrics."""

    t_s: np.ndarray             # (n,) [s]
    X_m: np.ndarray             # (n, 2) true end-effector position [m]
    Xi_true_px: np.ndarray      # (n, 2) true image position [px]
    Xi_ref_px: np.ndarray       # (n, 2) reference [px]
    Xi_used_px: np.ndarray      # (n, 2) measurement the controller used (NaN while waiting) [px]
    tau_nm: np.ndarray          # (n, 3) applied torque [N m]
    integral_px_s: np.ndarray   # (n, 2) integral of f(Y) [px s]
    t_exposure_s: np.ndarray    # (m,) exposure times of the vision samples [s]
    Xi_meas_px: np.ndarray      # (m, 2) measured image positions [px]
    min_abs_sin_alpha: float    # smallest |sin alpha_i| along the run [-]
    stops: int                  # ticks spent at a mechanical stop
    faults: int                 # absolute-encoder samples giving a near-singular S (zero torque until the next)
    metrics: dict

    def as_dict(self) -> dict:
        return dict(self.metrics, min_abs_sin_alpha=self.min_abs_sin_alpha, stops=self.stops,
                    faults=self.faults)


def run_experiment(setup: ExperimentSetup, duration_s: float | None = None) -> ExperimentResult:
    """Run the closed loop offline; see the module docstring for the timing."""
    rig, cfg = setup.rig, setup.controller
    duration = setup.duration_s if duration_s is None else duration_s
    T = rig['timing.control_period_s']
    n = int(round(duration / T))
    vision_every = max(1, int(round(rig['timing.vision_period_s'] / T)))
    vision_delay = int(round(rig['timing.vision_delay_s'] / T))
    abs_every = max(1, int(round(rig['timing.absolute_period_s'] / T)))
    rng = np.random.default_rng(setup.seed)
    noise = setup.vision_noise_px
    beta = cfg.rotation_rad
    L = cfg.link_length_m

    plant = Plant(rig)
    pid = VisualPID(cfg)
    vel = VelocityEstimator(cfg.filter_cutoff_hz)
    ref = Reference(setup.reference)
    project = _fast_projector(rig)

    t = np.arange(n) * T
    # per-tick logs as Python lists (a numpy row store costs ~1 us each in this loop)
    X, Xi_ref, Xi_used, tau_log, integ = [], [], [], [], []
    nan2 = (math.nan, math.nan)
    exposures, meas = [], []
    pending = []          # (deliver_tick, (x, y))
    latest = None
    S = None
    faults = 0
    min_sin = math.inf
    zero = (0.0, 0.0, 0.0)
    next_change = -math.inf
    xr = None
    for k in range(n):
        tk = k * T
        if tk >= next_change:
            xr = ref.at(tk)
            next_change = ref.next_change_s(tk)
        theta_q = plant.incremental_encoders()
        qdot = vel.update(theta_q, T)
        if k % abs_every == 0:
            th_abs, al_abs = plant.absolute_encoders()
            min_sin = min(min_sin, min(abs(math.sin(a)) for a in plant.alpha()))
            try:
                S = PseudoInverses(jacobian_from_angles(L, th_abs, al_abs), cfg.min_jacobian_conditioning)
            except SingularityError:
                S = None
                faults += 1
        if k % vision_every == 0:
            xi = project(plant.state[0], plant.state[1])
            if noise > 0.0:
                e = rng.normal(0.0, noise, 2)
                xi = (xi[0] + e[0], xi[1] + e[1])
            exposures.append(tk)
            meas.append(xi)
            pending.append((k + vision_delay, xi))
        while pending and pending[0][0] <= k:
            latest = pending.pop(0)[1]
        if latest is not None and S is not None:
            tau = pid.step(rotated_error(xr, latest, beta), qdot, S, T)
            Xi_used.append(latest)
        else:
            tau = zero
            Xi_used.append(nan2)
        info = plant.step(tau)
        state = plant.state
        X.append((state[0], state[1]))          # state at the end of the tick
        Xi_ref.append(xr)
        tau_log.append(info.tau_applied)
        integ.append(pid.integral)
    # positions logged at the end of each tick belong to time t + T
    t_state = t + T
    Xi_true = np.array([project(x, y) for x, y in X]).reshape(-1, 2)
    X, Xi_ref, Xi_used = (np.array(v, dtype=float).reshape(-1, 2) for v in (X, Xi_ref, Xi_used))
    tau_log = np.array(tau_log, dtype=float).reshape(-1, 3)
    integ = np.array(integ, dtype=float).reshape(-1, 2)
    metrics = compute_metrics(t, Xi_ref, t_state, Xi_true, np.array(exposures), np.array(meas).reshape(-1, 2),
                              t, tau_log, warmup_s=setup.warmup_s)
    return ExperimentResult(t_state, X, Xi_true, Xi_ref, Xi_used, tau_log, integ, np.array(exposures),
                            np.array(meas).reshape(-1, 2), min_sin, plant.stop_count, faults, metrics)


def _fast_projector(rig: Rig):
    """Scalar eq. 30 for the hot loop: (x, y) [m] -> (column, row) [px]."""
    k = rig['camera.scale_px_per_m']
    b = rig['camera.rotation_rad']
    c, s = math.cos(b), math.sin(b)
    ox, oy = rig['camera.optical_axis_m']
    cx, cy = rig['camera.image_centre_px']

    def project(x: float, y: float):
        dx, dy = x - ox, y - oy
        return k * (c * dx - s * dy) + cx, k * (s * dx + c * dy) + cy
    return project
