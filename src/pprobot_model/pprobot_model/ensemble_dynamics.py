"""The rig's plant for N runs at once: the dynamics of eq. 24-28, RK4, stops and encoders in arrays.

A vectorised twin of :class:`~pprobot_model.plant.Plant` and
:class:`~pprobot_model.dynamics.Dynamics`: the same formulas in the same floating-point order
(per leg, then the legs summed in order 1, 2, 3), so a run of the ensemble follows the scalar
plant to the last bits, except where numpy's transcendental functions (``tanh``, ``arctan2``)
round differently from :mod:`math` by an ulp.

Array conventions: per-run scalars have shape ``(N,)``, per-leg quantities ``(3, N)`` (leg
first, run last), so that taking a subset of the runs is ``a[..., idx]`` everywhere.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from .kinematics import leg_geometry
from .plant import Plant
from .rig import Rig

__all__ = ['PlantArrays', 'LegArrays', 'xddot', 'rk4_substeps', 'leg_geometry_arrays',
           'unwrap_theta', 'quantise_array', 'wrap_array', 'COMMON_TIMING']

_TWO_PI = 2.0 * math.pi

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
    cam_k: np.ndarray      # eta*h [px/m]
    cam_c: np.ndarray      # cos(camera beta) [-]
    cam_s: np.ndarray      # sin(camera beta) [-]
    cam_ox: np.ndarray     # optical axis O [m]
    cam_oy: np.ndarray
    cam_cx: np.ndarray     # image centre [px]
    cam_cy: np.ndarray
    sum_start: np.ndarray = None   # (5, N) (0, 0, m_ee, 0, m_ee): where xddot's sums over the legs start

    @classmethod
    def from_rigs(cls, rigs: Sequence[Rig]) -> 'PlantArrays':
        """Constants of ``rigs`` (N of them), each computed exactly as the scalar plant does."""
        cols = []
        for rig in rigs:
            p = rig.params
            lam, beta, gam = rig.leg_inertia
            b = rig['camera.rotation_rad']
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
                cam_k=p['camera.scale_px_per_m'], cam_c=math.cos(b), cam_s=math.sin(b),
                cam_ox=p['camera.optical_axis_m'][0], cam_oy=p['camera.optical_axis_m'][1],
                cam_cx=p['camera.image_centre_px'][0], cam_cy=p['camera.image_centre_px'][1]))
        out = {}
        for f in fields(cls):
            if f.name == 'sum_start':
                continue
            a = np.array([c[f.name] for c in cols], dtype=float)
            out[f.name] = a.T.copy() if a.ndim == 2 else a
        z = np.zeros_like(out['m_ee'])
        out['sum_start'] = np.stack([z, z, out['m_ee'], z, out['m_ee']])
        return cls(**out)

    def take(self, idx) -> 'PlantArrays':
        """The constants of a subset of the runs (``idx`` indexes the run axis)."""
        return PlantArrays(**{f.name: getattr(self, f.name)[..., idx] for f in fields(self)})

    @property
    def uses_coulomb(self) -> bool:
        return bool(np.any(self.c_a != 0.0))

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 30 for every run: ``(x, y)`` (N,) [m] -> (column, row) (N,) [px]."""
        dx, dy = x - self.cam_ox, y - self.cam_oy
        return (self.cam_k * (self.cam_c * dx - self.cam_s * dy) + self.cam_cx,
                self.cam_k * (self.cam_s * dx + self.cam_c * dy) + self.cam_cy)


@dataclass(frozen=True)
class LegArrays:
    """Leg unit vectors of N runs, as :class:`~pprobot_model.kinematics.LegGeometry`; each (3, N)."""

    utx: np.ndarray
    uty: np.ndarray
    sa: np.ndarray
    ca: np.ndarray

    @classmethod
    def from_plants(cls, plants: Sequence[Plant]) -> 'LegArrays':
        """Geometry at the plants' current positions (via the scalar :func:`leg_geometry`)."""
        gs = [leg_geometry(p.rig, p.state[0], p.state[1]) for p in plants]
        return cls(np.array([[u[0] for u in g.ut] for g in gs]).T.copy(),
                   np.array([[u[1] for u in g.ut] for g in gs]).T.copy(),
                   np.array([g.sa for g in gs]).T.copy(), np.array([g.ca for g in gs]).T.copy())

    def take(self, idx) -> 'LegArrays':
        return LegArrays(self.utx[:, idx], self.uty[:, idx], self.sa[:, idx], self.ca[:, idx])

    def where(self, mask: np.ndarray, other: 'LegArrays') -> 'LegArrays':
        """``self`` where ``mask`` (N,) is true, ``other`` elsewhere."""
        return LegArrays(*(np.where(mask, a, b) for a, b in
                           zip((self.utx, self.uty, self.sa, self.ca), (other.utx, other.uty, other.sa, other.ca))))


def xddot(P: PlantArrays, x, y, vx, vy, tau, coulomb: bool):
    """End-effector accelerations of N runs (eq. 28 with friction and load).

    Parameters
    ----------
    P : PlantArrays
    x, y, vx, vy : (N,) [m, m/s]
    tau : (3, N) applied active torques [N m]
    coulomb : bool
        Include the smoothed Coulomb term (false when every run has zero Coulomb friction).

    Returns
    -------
    ax, ay : (N,) [m/s^2], NaN where some leg cannot reach ``(x, y)`` (where the scalar
        raises WorkspaceError).
    """
    dx = x - P.bx
    dy = y - P.by
    xi2 = dx * dx + dy * dy
    h2 = P.L2 - 0.25 * xi2
    # where the scalar raises WorkspaceError (h2 <= 0, or xi2 = 0) this gives NaN, which reaches
    # the accelerations and so the state: the caller's finiteness test catches it
    h2 = np.where(h2 > 0.0, h2, np.nan)
    sg = P.sign * np.sqrt(h2 / xi2)
    px, py = 0.5 * dx - sg * dy, 0.5 * dy + sg * dx
    iL = P.inv_L
    utx, uty = px * iL, py * iL
    upx, upy = (dx - px) * iL, (dy - py) * iL
    sa = utx * upy - uty * upx
    ca = utx * upx + uty * upy
    k = iL / sa
    s1, s2 = upx * k, upy * k
    wx, wy = utx + upx, uty + upy
    h1, h2_ = -wx * k, -wy * k
    td = s1 * vx + s2 * vy
    ad = h1 * vx + h2_ * vy
    pd = td + ad
    q = ca * ad * k / sa
    pk = pd * k
    tdd_v = (-pk * upy - upx * q) * vx + (pk * upx - upy * q) * vy
    tk = td * k
    add_v = (tk * uty + pk * upy + wx * q) * vx + (-tk * utx - pk * upx + wy * q) * vy
    gam = P.gam
    a11 = P.lam + P.two_lbeta * ca
    a12 = gam + P.lbeta * ca
    bs = P.lbeta * sa
    ta = tau - P.b_a * td - P.n_bar - (a11 * tdd_v + a12 * add_v - bs * ad * (td + pd))
    if coulomb:
        ta = ta - P.c_a * np.tanh(td / P.v_c)
    tp = -P.b_p * ad - (a12 * tdd_v + gam * add_v + bs * td * td)
    u1, u2 = a11 * s1 + a12 * h1, a12 * s1 + gam * h1
    # per leg: fx, fy, m11, m12, m22 terms, then summed over the legs in the scalar's order
    # (m11 and m22 start from m_ee, fx, fy and m12 from 0)
    legs = np.stack([s1 * ta + h1 * tp, s2 * ta + h2_ * tp, s1 * u1 + h1 * u2, s2 * u1 + h2_ * u2,
                     s2 * (a11 * s2 + a12 * h2_) + h2_ * (a12 * s2 + gam * h2_)])
    fx, fy, m11, m12, m22 = P.sum_start + legs[:, 0] + legs[:, 1] + legs[:, 2]
    det = m11 * m22 - m12 * m12
    return (m22 * fx - m12 * fy) / det, (m11 * fy - m12 * fx) / det


def rk4_substeps(P: PlantArrays, state, tau, dt_s: float, substeps: int, coulomb: bool):
    """``substeps`` classical RK4 steps of ``dt_s / substeps`` each, torque ``tau`` (3, N) held.

    ``state`` is ``(x, y, vx, vy)``, each (N,) [m, m/s].  Returns the new state and a (N,) bool
    that is true where the integration failed (an evaluation outside the reachable workspace,
    or a non-finite result: the scalar plant's failed integration).
    """
    h_step = dt_s / substeps
    x, y, vx, vy = state
    for _ in range(substeps):
        a1x, a1y = xddot(P, x, y, vx, vy, tau, coulomb)
        h = 0.5 * h_step
        x2, y2, vx2, vy2 = x + h * vx, y + h * vy, vx + h * a1x, vy + h * a1y
        a2x, a2y = xddot(P, x2, y2, vx2, vy2, tau, coulomb)
        x3, y3, vx3, vy3 = x + h * vx2, y + h * vy2, vx + h * a2x, vy + h * a2y
        a3x, a3y = xddot(P, x3, y3, vx3, vy3, tau, coulomb)
        x4, y4, vx4, vy4 = x + h_step * vx3, y + h_step * vy3, vx + h_step * a3x, vy + h_step * a3y
        a4x, a4y = xddot(P, x4, y4, vx4, vy4, tau, coulomb)
        k = h_step / 6.0
        x, y, vx, vy = (x + k * (vx + 2 * vx2 + 2 * vx3 + vx4),
                        y + k * (vy + 2 * vy2 + 2 * vy3 + vy4),
                        vx + k * (a1x + 2 * a2x + 2 * a3x + a4x),
                        vy + k * (a1y + 2 * a2y + 2 * a3y + a4y))
    failed = ~np.isfinite(x + y + vx + vy)
    return (x, y, vx, vy), failed


def leg_geometry_arrays(P: PlantArrays, x, y) -> tuple[LegArrays, np.ndarray]:
    """:func:`~pprobot_model.kinematics.leg_geometry` for N runs at ``(x, y)`` (N,) [m].

    Returns the geometry and a (N,) bool, true past a mechanical stop (a leg cannot reach, or
    some ``|sin alpha_i| < limits.min_abs_sin_alpha``): the scalar plant's ``_geometry`` None.
    """
    dx = x - P.bx
    dy = y - P.by
    xi2 = dx * dx + dy * dy
    h2 = P.L2 - 0.25 * xi2
    unreachable = ((h2 <= 0.0) | (xi2 == 0.0)).any(axis=0)
    dist = np.sqrt(xi2)
    s = P.sign * np.sqrt(h2) / dist
    px, py = 0.5 * dx - s * dy, 0.5 * dy + s * dx
    L = P.L
    utx, uty = px / L, py / L
    upx, upy = (dx - px) / L, (dy - py) / L
    sa = utx * upy - uty * upx
    ca = utx * upx + uty * upy
    past = unreachable | (np.abs(sa) < P.min_sin).any(axis=0) | ~np.isfinite(sa).all(axis=0)
    return LegArrays(utx, uty, sa, ca), past


def unwrap_theta(theta: np.ndarray, g: LegArrays) -> np.ndarray:
    """Continuous active angles (3, N) [rad] after a step to geometry ``g`` (Plant.step's unwrap)."""
    a = np.arctan2(g.uty, g.utx)
    d = theta - a
    jump = (d > math.pi) | (d < -math.pi)
    return np.where(jump, a + _TWO_PI * np.round(d / _TWO_PI), a)


def quantise_array(value: np.ndarray, quantum: np.ndarray) -> np.ndarray:
    """:func:`~pprobot_model.plant.quantise` with the count ``quantum`` [rad] given per run."""
    return quantum * np.round(value / quantum)


def wrap_array(a: np.ndarray) -> np.ndarray:
    """Wrap to (-pi, pi] exactly as the plant's absolute encoders do (fmod, then shift)."""
    w = np.fmod(a + math.pi, 2.0 * math.pi)
    w = np.where(w <= 0.0, w + 2.0 * math.pi, w)
    return w - math.pi
