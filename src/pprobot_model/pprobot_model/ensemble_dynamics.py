"""The rig's plant for N runs at once: constants in arrays, the compiled kernel for all runs.

The ensemble's plant is the scalar plant's code: :func:`pprobot_model.kernel.plant_runs` (RK4
of eq. 24-28, actuator torque held, mechanical stop, unwrapped active angles) steps every run's
state row (the scalar :class:`~pprobot_model.plant.Plant`'s layout, ``kernel.N_STATE``), so a
run follows its Plant bit for bit (the encoders are in the compiled tick too:
:func:`pprobot_model.kernel.ensemble_ticks`).

Array conventions: per-run scalars have shape ``(N,)``, per-leg quantities ``(3, N)`` (leg
first, run last), so that taking a subset of the runs is ``a[..., idx]`` everywhere; the
kernel's constants are ``(N_CONSTANTS, N)`` (one column a run) and the geometry ``(12, N)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from .camera import camera_terms, project_xy
from .rig import Rig

__all__ = ['PlantArrays', 'COMMON_TIMING']

COMMON_TIMING = ('timing.control_period_s', 'timing.vision_period_s', 'timing.vision_delay_s',
                 'timing.absolute_period_s', 'timing.substeps_per_tick')
"""Rig parameters every run of one ensemble must share (they set the tick schedule)."""


@dataclass(frozen=True)
class PlantArrays:
    """Per-run plant constants of N rigs, as :class:`~pprobot_model.dynamics.Dynamics` derives them.

    Shapes: ``(N,)`` unless noted; ``(3, N)`` for per-leg values.  Units as in ``config/rig.yaml``.
    """

    L: np.ndarray          # link length [m]
    inv_L: np.ndarray      # 1 / L [1/m]
    L2: np.ndarray         # L * L [m^2]
    bx: np.ndarray         # (3, N) base joint x [m]
    by: np.ndarray         # (3, N) base joint y [m]
    sign: np.ndarray       # (3, N) working-mode branch signs [-]
    lam: np.ndarray        # leg inertia lambda (rotor reflected) [kg m^2]
    lbeta: np.ndarray      # leg inertia beta [kg m^2]
    two_lbeta: np.ndarray  # 2 beta, as the scalar forms it first [kg m^2]
    gam: np.ndarray        # leg inertia gamma [kg m^2]
    m_ee: np.ndarray       # end-effector pin mass [kg]
    b_a: np.ndarray        # active viscous friction [N m s/rad]
    b_p: np.ndarray        # passive viscous friction [N m s/rad]
    c_a: np.ndarray        # active Coulomb friction [N m]
    v_c: np.ndarray        # Coulomb smoothing [rad/s]
    n_bar: np.ndarray      # (3, N) load torque [N m]
    tau_max: np.ndarray    # actuator torque limit [N m]
    min_sin: np.ndarray    # mechanical stop on |sin alpha_i| [-]
    inc_quantum: np.ndarray  # incremental encoder count [rad]
    abs_quantum: np.ndarray  # absolute encoder count [rad]
    camera: np.ndarray     # (7, N) camera.camera_terms of each run: eta*h, cos, sin beta, O, C_i
    C: np.ndarray = None           # (kernel.N_CONSTANTS, N) the kernel's constants, one column a run

    @classmethod
    def from_rigs(cls, rigs: Sequence[Rig]) -> 'PlantArrays':
        """Constants of ``rigs`` (N of them), each computed exactly as the scalar plant does."""
        cols = []
        for rig in rigs:
            p = rig.params
            lam, beta, gam = rig.leg_inertia
            cols.append(dict(
                L=rig.L, inv_L=1.0 / rig.L, L2=rig.L * rig.L,
                bx=[xy[0] for xy in rig.base_xy], by=[xy[1] for xy in rig.base_xy],
                sign=[float(s) for s in rig.mode], lam=lam, lbeta=beta, two_lbeta=2.0 * beta, gam=gam,
                m_ee=p['links.end_effector_mass_kg'], b_a=p['friction.active_viscous_nms'],
                b_p=p['friction.passive_viscous_nms'], c_a=p['friction.active_coulomb_nm'],
                v_c=p['friction.coulomb_smoothing_rad_s'], n_bar=list(p['load.active_torque_nm']),
                tau_max=p['drive.torque_limit_nm'], min_sin=p['limits.min_abs_sin_alpha'],
                inc_quantum=2.0 * math.pi / p['encoders.incremental_counts_per_rev'],
                abs_quantum=2.0 * math.pi / p['encoders.absolute_counts_per_rev'],
                camera=list(camera_terms(rig))))
        out = {}
        for f in fields(cls):
            if f.name == 'C':
                continue
            a = np.array([c[f.name] for c in cols], dtype=float)
            out[f.name] = a.T.copy() if a.ndim == 2 else a
        from . import kernel          # numba: only where runs are stepped (COMMON_TIMING is read without it)
        out['C'] = np.array([kernel.constants(rig) for rig in rigs]).reshape(len(rigs), kernel.N_CONSTANTS).T.copy()
        return cls(**out)

    def take(self, idx) -> 'PlantArrays':
        """The constants of a subset of the runs (``idx`` indexes the run axis)."""
        return PlantArrays(**{f.name: np.ascontiguousarray(getattr(self, f.name)[..., idx]) for f in fields(self)})

    @property
    def uses_coulomb(self) -> bool:
        return bool(np.any(self.c_a != 0.0))

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 30 for every run: ``(x, y)`` (N,) or (..., N) [m] -> (column, row) of the same
        shape [px] (run ``j`` in the last axis's ``j``-th column)."""
        return project_xy(self.camera, x, y)

