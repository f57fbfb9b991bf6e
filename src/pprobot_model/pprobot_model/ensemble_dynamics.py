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
    base: np.ndarray = None        # (2, 3, N) (bx, by) stacked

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
            if f.name in ('sum_start', 'base'):
                continue
            a = np.array([c[f.name] for c in cols], dtype=float)
            out[f.name] = a.T.copy() if a.ndim == 2 else a
        z = np.zeros_like(out['m_ee'])
        out['sum_start'] = np.stack([z, z, out['m_ee'], z, out['m_ee']])
        out['base'] = np.stack([out['bx'], out['by']])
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


_FLIP = np.array([-1.0, 1.0])[:, None, None]     # (a, b) -> (-a, b): perp(d) = _FLIP * d[::-1]
_FLOP = np.array([1.0, -1.0])[:, None, None]     # (a, b) -> (a, -b)


def xddot(P: PlantArrays, pos, vel, tau, coulomb: bool):
    """End-effector accelerations of N runs (eq. 28 with friction and load).

    The scalar :meth:`~pprobot_model.dynamics.Dynamics.xddot` with x/y pairs stacked: every
    element gets the scalar's operations in its order (``a - b`` written as ``a + (-b)`` and
    ``(-a) b`` as ``-(a b)``, which IEEE arithmetic makes the same numbers).

    Parameters
    ----------
    P : PlantArrays
    pos, vel : (2, N) end-effector position and velocity [m, m/s]
    tau : (3, N) applied active torques [N m]
    coulomb : bool
        Include the smoothed Coulomb term (false when every run has zero Coulomb friction).

    Returns
    -------
    (2, N) accelerations [m/s^2], NaN where some leg cannot reach the position (where the
    scalar raises WorkspaceError).
    """
    D = pos[:, None, :] - P.base                      # (2, 3, N): X - A_i
    xi2 = D[0] * D[0] + D[1] * D[1]
    h2 = P.L2 - 0.25 * xi2
    # where the scalar raises WorkspaceError (h2 <= 0, or xi2 = 0) this gives NaN, which reaches
    # the accelerations and so the state: the caller's finiteness test catches it
    h2 = np.where(h2 > 0.0, h2, np.nan)
    sg = P.sign * np.sqrt(h2 / xi2)
    Pe = 0.5 * D + sg * (_FLIP * D[::-1])             # elbow P_i - A_i: (0.5 dx - sg dy, 0.5 dy + sg dx)
    iL = P.inv_L
    ut = Pe * iL
    up = (D - Pe) * iL
    utx, uty, upx, upy = ut[0], ut[1], up[0], up[1]
    sa = utx * upy - uty * upx
    ca = utx * upx + uty * upy
    k = iL / sa
    Srow = up * k                                     # (s1, s2), eq. 11
    w = ut + up
    Hrow = -w * k                                     # (h1, h2), eq. 12
    V = vel[:, None, :]
    SV, HV = Srow * V, Hrow * V
    theta_dot = SV[0] + SV[1]
    alpha_dot = HV[0] + HV[1]
    psi_dot = theta_dot + alpha_dot
    q = ca * alpha_dot * k / sa
    pk = psi_dot * k
    Z = pk * up[::-1]                                 # (pk upy, pk upx)
    G = Z * _FLIP - up * q                            # (-pk upy - upx q, pk upx - upy q)
    GV = G * V
    theta_ddot_v = GV[0] + GV[1]
    tk = theta_dot * k
    Hh = (tk * ut[::-1]) * _FLOP + Z * _FLOP + w * q  # (tk uty + pk upy + wx q, -tk utx - pk upx + wy q)
    HhV = Hh * V
    alpha_ddot_v = HhV[0] + HhV[1]
    gam = P.gam
    a11 = P.lam + P.two_lbeta * ca
    a12 = gam + P.lbeta * ca
    bs = P.lbeta * sa
    ta = tau - P.b_a * theta_dot - P.n_bar - (a11 * theta_ddot_v + a12 * alpha_ddot_v - bs * alpha_dot * (theta_dot + psi_dot))
    if coulomb:
        ta = ta - P.c_a * np.tanh(theta_dot / P.v_c)
    tp = -P.b_p * alpha_dot - (a12 * theta_ddot_v + gam * alpha_ddot_v + bs * theta_dot * theta_dot)
    s1, s2, h1, h2_ = Srow[0], Srow[1], Hrow[0], Hrow[1]
    u1, u2 = a11 * s1 + a12 * h1, a12 * s1 + gam * h1
    F = Srow * ta + Hrow * tp                         # (fx, fy) per leg
    legs = np.stack([F[0], F[1], s1 * u1 + h1 * u2, s2 * u1 + h2_ * u2,
                     s2 * (a11 * s2 + a12 * h2_) + h2_ * (a12 * s2 + gam * h2_)])
    # summed over the legs in the scalar's order, from (0, 0, m_ee, 0, m_ee)
    sums = P.sum_start + legs[:, 0] + legs[:, 1] + legs[:, 2]
    m11, m12, m22 = sums[2], sums[3], sums[4]
    det = m11 * m22 - m12 * m12
    # (m22 fx - m12 fy, m11 fy - m12 fx) / det
    return (sums[[4, 2]] * sums[0:2] - m12 * sums[1::-1]) / det


def rk4_substeps(P: PlantArrays, pos, vel, tau, dt_s: float, substeps: int, coulomb: bool):
    """``substeps`` classical RK4 steps of ``dt_s / substeps`` each, torque ``tau`` (3, N) held.

    ``pos``, ``vel`` (2, N) [m, m/s].  Returns the new ``(pos, vel)`` and a (N,) bool that is
    true where the integration failed (an evaluation outside the reachable workspace, or a
    non-finite result: the scalar plant's failed integration).
    """
    h_step = dt_s / substeps
    h = 0.5 * h_step
    k = h_step / 6.0
    for _ in range(substeps):
        a1 = xddot(P, pos, vel, tau, coulomb)
        p2, v2 = pos + h * vel, vel + h * a1
        a2 = xddot(P, p2, v2, tau, coulomb)
        p3, v3 = pos + h * v2, vel + h * a2
        a3 = xddot(P, p3, v3, tau, coulomb)
        p4, v4 = pos + h_step * v3, vel + h_step * a3
        a4 = xddot(P, p4, v4, tau, coulomb)
        pos, vel = (pos + k * (vel + 2 * v2 + 2 * v3 + v4),
                    vel + k * (a1 + 2 * a2 + 2 * a3 + a4))
    failed = ~np.isfinite(pos[0] + pos[1] + vel[0] + vel[1])
    return pos, vel, failed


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
