"""Proposition 2 (eq. 47-48): the gain conditions of the paper, evaluated over the workspace.

    (47)  lambda_min(K_D) > lambda_max(M) + k_C2,       k_C2 = sqrt(2) eps k_C1 / (eta h)
    (48)  lambda_min(K_P) > lambda_max(K_I) + 2 lambda_max(M) / (eta h)

``lambda_max(M)`` and the Coriolis bound ``k_C1`` (Property 3, ``||C(X, Xdot)|| <= k_C1 ||Xdot||``)
are maxima over a grid of the region: the camera's field of view, restricted to the points every
leg reaches with ``|sin alpha_i| >= limits.min_abs_sin_alpha`` (near a singularity M grows without
bound, so the region must say where the robot is allowed to go).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .camera import unproject
from .control_law import ControllerConfig
from .dynamics import coriolis_matrix, mass_matrix
from .kinematics import in_workspace
from .rig import Rig

__all__ = ['WorkspaceBounds', 'workspace_bounds', 'GainCheck', 'check_gains']


@dataclass(frozen=True)
class WorkspaceBounds:
    """Extremes of the dynamics over the sampled region."""

    lambda_max_M: float          # [kg]
    lambda_min_M: float          # [kg]
    k_C1: float                  # [kg/m]
    points: int                  # grid points inside the region
    X_at_lambda_max: tuple       # [m]
    min_abs_sin_alpha: float     # [-] the region's limit


def workspace_bounds(rig: Rig, grid: int = 41, directions: int = 16,
                     min_abs_sin_alpha: float | None = None) -> WorkspaceBounds:
    """lambda_max(M), lambda_min(M) and k_C1 over the field of view of the camera."""
    limit = rig['limits.min_abs_sin_alpha'] if min_abs_sin_alpha is None else min_abs_sin_alpha
    w, h = rig['camera.width_px'], rig['camera.height_px']
    cols = np.linspace(-0.5, w - 0.5, grid)
    rows = np.linspace(-0.5, h - 0.5, grid)
    # C is linear in Xdot: C(X, v) = v_x C(X, e_x) + v_y C(X, e_y), so two evaluations per point
    # give ||C|| for every sampled direction
    angles = np.linspace(0.0, math.pi, directions, endpoint=False)
    cos_a, sin_a = np.cos(angles)[:, None, None], np.sin(angles)[:, None, None]
    ex, ey = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    lmax, lmin, kc, n, arg = 0.0, math.inf, 0.0, 0, None
    for r in rows:
        for c in cols:
            X = unproject(rig, (c, r))
            if not in_workspace(rig, X, min_abs_sin_alpha=limit):
                continue
            n += 1
            ev = np.linalg.eigvalsh(mass_matrix(rig, X))
            if ev[-1] > lmax:
                lmax, arg = float(ev[-1]), tuple(float(v) for v in X)
            lmin = min(lmin, float(ev[0]))
            Cs = cos_a * coriolis_matrix(rig, X, ex) + sin_a * coriolis_matrix(rig, X, ey)
            kc = max(kc, float(np.max(np.linalg.norm(Cs, ord=2, axis=(1, 2)))))
    if n == 0:
        raise ValueError('no point of the field of view is inside the workspace')
    return WorkspaceBounds(lmax, lmin, kc, n, arg, limit)


@dataclass(frozen=True)
class GainCheck:
    """Both sides of each condition of Proposition 2 and whether it holds."""

    bounds: WorkspaceBounds
    eta_h_px_per_m: float
    m: float
    k_C2: float
    cond47_lhs: float
    cond47_rhs: float
    cond48_lhs: float
    cond48_rhs: float
    notes: list = field(default_factory=list)

    @property
    def cond47_holds(self) -> bool:
        return self.cond47_lhs > self.cond47_rhs

    @property
    def cond48_holds(self) -> bool:
        return self.cond48_lhs > self.cond48_rhs

    def report(self, config: ControllerConfig) -> str:
        """One line with both conditions, their numbers and verdicts, for the gains of ``config``
        (what the controller node logs at start and says in /diagnostics)."""
        b = self.bounds
        verdict = lambda ok: 'holds' if ok else 'FAILS'   # noqa: E731
        text = (f'Proposition 2 for K_P = {config.kp}, K_I = {config.ki}, K_D = {config.kd} over '
                f'{b.points} points of the field of view (|sin alpha| >= {b.min_abs_sin_alpha:g}): '
                f'eq. 47 lambda_min(K_D) = {self.cond47_lhs:.4g} > lambda_max(M) + k_C2 = '
                f'{b.lambda_max_M:.4g} + {self.k_C2:.4g} = {self.cond47_rhs:.4g} kg: '
                f'{verdict(self.cond47_holds)}; eq. 48 lambda_min(K_P) = {self.cond48_lhs:.4g} > '
                f'lambda_max(K_I) + 2 lambda_max(M)/(eta h) = {max(config.ki):.4g} + '
                f'{self.cond48_rhs - max(config.ki):.4g} = {self.cond48_rhs:.4g}: '
                f'{verdict(self.cond48_holds)}')
        if self.notes:
            text += ' (' + ' '.join(self.notes) + ')'
        return text

    def as_dict(self) -> dict:
        return {
            'lambda_max_M_kg': self.bounds.lambda_max_M, 'lambda_min_M_kg': self.bounds.lambda_min_M,
            'X_at_lambda_max_m': list(self.bounds.X_at_lambda_max), 'k_C1_kg_per_m': self.bounds.k_C1,
            'k_C2': self.k_C2, 'eta_h_px_per_m': self.eta_h_px_per_m, 'class_F_m': self.m,
            'region_points': self.bounds.points, 'region_min_abs_sin_alpha': self.bounds.min_abs_sin_alpha,
            'eq47': {'lhs_lambda_min_KD': self.cond47_lhs, 'rhs_lambda_max_M_plus_kC2': self.cond47_rhs,
                     'holds': self.cond47_holds},
            'eq48': {'lhs_lambda_min_KP': self.cond48_lhs,
                     'rhs_lambda_max_KI_plus_2_lambda_max_M_over_eta_h': self.cond48_rhs,
                     'holds': self.cond48_holds},
            'notes': list(self.notes),
        }


def check_gains(rig: Rig, config: ControllerConfig, bounds: WorkspaceBounds | None = None) -> GainCheck:
    """Evaluate eq. 47-48 for the controller's gains on the rig.

    ``eta h`` is taken from the rig's camera (the checker may know the camera; the controller
    does not need it).  ``m`` is the class-F margin of the configured saturating function.
    """
    from .control_law import class_f_margin, saturation

    b = bounds if bounds is not None else workspace_bounds(rig)
    eps = config.epsilon_px
    f = saturation(config.saturation)
    m = class_f_margin(lambda x: f(x, eps), eps)
    eta_h = rig['camera.scale_px_per_m']
    k_c2 = math.sqrt(2.0) * eps * b.k_C1 / eta_h
    notes = []
    viscous = rig['friction.active_viscous_nms']
    if viscous > 0:
        notes.append('eq. 47 ignores the joint viscous friction of the rig '
                     f'({viscous:g} N m s/rad per active joint), which supplies most of the damping '
                     'that K_D does not.')
    return GainCheck(b, eta_h, m, k_c2, min(config.kd), b.lambda_max_M + k_c2,
                     min(config.kp), max(config.ki) + 2.0 * b.lambda_max_M / eta_h, notes)

