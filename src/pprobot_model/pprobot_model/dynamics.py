"""Dynamics of the redundant planar parallel robot in end-effector coordinates (eq. 24-28).

Each leg is a two-link open chain in ``(theta_i, alpha_i)`` with inertia ``Mbar_i`` and Coriolis
matrix ``Cbar_i`` of eq. 24.  With ``W = [S; H]`` (eq. 14) the reduced model of eq. 28 is

    M Xddot + C Xdot + N = S^T tau_a,   M = W^T Mbar W,   C = W^T Mbar Wdot + W^T Cbar W,

to which the rig adds the reflected rotor inertia (in ``lambda_i``), viscous and smoothed Coulomb
friction at the active joints, viscous friction at the passive joints, the end-effector pin mass
and the constant load torque ``Nbar`` at the active joints (``N = S^T Nbar``).

Note on the paper's eq. 24: the printed ``Cbar_i21 = beta_i alpha_dot_i sin alpha_i`` is a typo;
the Christoffel symbols give ``beta_i theta_dot_i sin alpha_i`` (with it ``Mdot - 2C`` is skew, as
the tests check).

The hot path (:func:`xddot`) is scalar Python on the trigonometry-free leg geometry of
:mod:`pprobot_model.kinematics`: one evaluation costs a few microseconds.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .kinematics import leg_geometry
from .rig import Rig

__all__ = ['Dynamics', 'mass_matrix', 'coriolis_matrix', 'gravity_load', 'leg_matrices',
           'kinetic_energy']


def leg_matrices(rig: Rig, alpha: float, theta_dot: float, alpha_dot: float):
    """``Mbar_i`` and ``Cbar_i`` of eq. 24 (2x2 each) for one leg [kg m^2, kg m^2/s]."""
    lam, beta, gam = rig.leg_inertia
    c, s = math.cos(alpha), math.sin(alpha)
    Mb = np.array([[lam + 2 * beta * c, gam + beta * c], [gam + beta * c, gam]])
    Cb = np.array([[-beta * alpha_dot * s, -beta * (alpha_dot + theta_dot) * s],
                   [beta * theta_dot * s, 0.0]])
    return Mb, Cb


class Dynamics:
    """Forward dynamics of the rig with precomputed constants.

    ``xddot(x, y, vx, vy, tau)`` returns the end-effector acceleration [m/s^2] and the active
    joint velocities; ``rk4_step`` advances the state ``(x, y, vx, vy)`` by ``dt_s`` with the
    torque held (zero-order hold).
    """

    def __init__(self, rig: Rig, mode: Sequence[int] | None = None):
        p = rig.params
        self.rig = rig
        self.mode = tuple(rig.mode if mode is None else mode)
        self.L = rig.L
        self.lam, self.beta, self.gam = rig.leg_inertia
        self.m_ee = p['links.end_effector_mass_kg']
        self.b_a = p['friction.active_viscous_nms']
        self.b_p = p['friction.passive_viscous_nms']
        self.c_a = p['friction.active_coulomb_nm']
        self.v_c = p['friction.coulomb_smoothing_rad_s']
        self.n_bar = tuple(p['load.active_torque_nm'])
        self.tau_max = p['drive.torque_limit_nm']
        self._inv_L = 1.0 / self.L
        self._legs = tuple((bx, by, float(sg), float(nb))
                           for (bx, by), sg, nb in zip(rig.base_xy, self.mode, self.n_bar))

    def terms(self, x: float, y: float, vx: float, vy: float):
        """M (as m11, m12, m22), the velocity-dependent force ``C Xdot`` and the leg data.

        Returns ``(m11, m12, m22, cx, cy, g, S, theta_dot, alpha_dot)`` with ``S`` the rows of eq. 11
        as tuples and ``g`` the :class:`~pprobot_model.kinematics.LegGeometry`.
        """
        g = leg_geometry(self.rig, x, y, self.mode)
        L = self.L
        lam, beta, gam = self.lam, self.beta, self.gam
        m11 = m22 = self.m_ee
        m12 = 0.0
        cx = cy = 0.0
        S, theta_dot_all, alpha_dot_all = [], [], []
        for i in range(3):
            utx, uty = g.ut[i]
            upx, upy = g.up[i]
            sa, ca = g.sa[i], g.ca[i]
            k = 1.0 / (L * sa)
            s1, s2 = upx * k, upy * k                       # S row (eq. 11)
            h1, h2 = -(utx + upx) * k, -(uty + upy) * k     # H row (eq. 12)
            theta_dot = s1 * vx + s2 * vy
            alpha_dot = h1 * vx + h2 * vy
            psi_dot = theta_dot + alpha_dot
            # Wdot Xdot = (Sdot . Xdot, Hdot . Xdot)
            q = ca * alpha_dot * k / sa
            sdx = psi_dot * (-upy) * k - upx * q
            sdy = psi_dot * upx * k - upy * q
            hdx = -(theta_dot * (-uty) + psi_dot * (-upy)) * k + (utx + upx) * q
            hdy = -(theta_dot * utx + psi_dot * upx) * k + (uty + upy) * q
            theta_ddot_v = sdx * vx + sdy * vy
            alpha_ddot_v = hdx * vx + hdy * vy
            # leg inertia and Coriolis (eq. 24)
            a11 = lam + 2.0 * beta * ca
            a12 = gam + beta * ca
            a22 = gam
            bs = beta * sa
            # generalized velocity force of the leg: Mbar Wdot Xdot + Cbar theta_dot
            f1 = a11 * theta_ddot_v + a12 * alpha_ddot_v - bs * alpha_dot * theta_dot - bs * (alpha_dot + theta_dot) * alpha_dot
            f2 = a12 * theta_ddot_v + a22 * alpha_ddot_v + bs * theta_dot * theta_dot
            # W_i^T (...)
            cx += s1 * f1 + h1 * f2
            cy += s2 * f1 + h2 * f2
            # W_i^T Mbar_i W_i
            m11 += s1 * (a11 * s1 + a12 * h1) + h1 * (a12 * s1 + a22 * h1)
            m12 += s1 * (a11 * s2 + a12 * h2) + h1 * (a12 * s2 + a22 * h2)
            m22 += s2 * (a11 * s2 + a12 * h2) + h2 * (a12 * s2 + a22 * h2)
            S.append((s1, s2, h1, h2))
            theta_dot_all.append(theta_dot)
            alpha_dot_all.append(alpha_dot)
        return m11, m12, m22, cx, cy, g, S, theta_dot_all, alpha_dot_all

    def xddot(self, x: float, y: float, vx: float, vy: float, tau: Sequence[float]):
        """End-effector acceleration (ax, ay) [m/s^2] under active torques ``tau`` (3,) [N m].

        Same model as :meth:`terms` plus friction and load, fused into one scalar loop (the
        integrator's hot path).  The torque is applied as given (see :meth:`saturate`).
        Raises WorkspaceError when a leg cannot reach ``(x, y)``.
        """
        L, iL, lam, beta, gam = self.L, self._inv_L, self.lam, self.beta, self.gam
        b_a, b_p, c_a, v_c = self.b_a, self.b_p, self.c_a, self.v_c
        m11 = m22 = self.m_ee
        m12 = fx = fy = 0.0
        L2 = L * L
        tanh, sqrt = math.tanh, math.sqrt
        i = 0
        for bx, by, sign, nb in self._legs:
            dx = x - bx
            dy = y - by
            xi2 = dx * dx + dy * dy
            h2 = L2 - 0.25 * xi2
            if h2 <= 0.0 or xi2 == 0.0:
                leg_geometry(self.rig, x, y, self.mode)   # raises WorkspaceError with the message
            sg = sign * sqrt(h2 / xi2)
            px, py = 0.5 * dx - sg * dy, 0.5 * dy + sg * dx
            utx, uty = px * iL, py * iL
            upx, upy = (dx - px) * iL, (dy - py) * iL
            sa = utx * upy - uty * upx
            ca = utx * upx + uty * upy
            k = iL / sa
            s1, s2 = upx * k, upy * k
            wx, wy = utx + upx, uty + upy
            h1, h2_ = -wx * k, -wy * k
            theta_dot = s1 * vx + s2 * vy
            alpha_dot = h1 * vx + h2_ * vy
            psi_dot = theta_dot + alpha_dot
            q = ca * alpha_dot * k / sa
            pk = psi_dot * k
            theta_ddot_v = (-pk * upy - upx * q) * vx + (pk * upx - upy * q) * vy
            tk = theta_dot * k
            alpha_ddot_v = (tk * uty + pk * upy + wx * q) * vx + (-tk * utx - pk * upx + wy * q) * vy
            a11 = lam + 2.0 * beta * ca
            a12 = gam + beta * ca
            bs = beta * sa
            # applied minus velocity-dependent forces in the leg's joint space (tau - Mbar Wdot Xdot - Cbar theta_dot)
            ta = tau[i] - b_a * theta_dot - nb - (a11 * theta_ddot_v + a12 * alpha_ddot_v - bs * alpha_dot * (theta_dot + psi_dot))
            if c_a:
                ta -= c_a * tanh(theta_dot / v_c)
            tp = -b_p * alpha_dot - (a12 * theta_ddot_v + gam * alpha_ddot_v + bs * theta_dot * theta_dot)
            fx += s1 * ta + h1 * tp
            fy += s2 * ta + h2_ * tp
            u1, u2 = a11 * s1 + a12 * h1, a12 * s1 + gam * h1
            m11 += s1 * u1 + h1 * u2
            m12 += s2 * u1 + h2_ * u2
            m22 += s2 * (a11 * s2 + a12 * h2_) + h2_ * (a12 * s2 + gam * h2_)
            i += 1
        det = m11 * m22 - m12 * m12
        return (m22 * fx - m12 * fy) / det, (m11 * fy - m12 * fx) / det

    def saturate(self, tau: Sequence[float]) -> tuple[float, float, float]:
        """Actuator torque limits: each component clipped to ±``drive.torque_limit_nm``; NaN -> 0."""
        m = self.tau_max
        t1, t2, t3 = tau
        return (0.0 if t1 != t1 else (m if t1 > m else (-m if t1 < -m else float(t1))),
                0.0 if t2 != t2 else (m if t2 > m else (-m if t2 < -m else float(t2))),
                0.0 if t3 != t3 else (m if t3 > m else (-m if t3 < -m else float(t3))))

    def rk4_step(self, state: Sequence[float], tau: Sequence[float], dt_s: float):
        """One classical Runge-Kutta step of ``(x, y, vx, vy)`` [m, m/s] with ``tau`` held."""
        x, y, vx, vy = state
        f = self.xddot
        a1x, a1y = f(x, y, vx, vy, tau)
        h = 0.5 * dt_s
        x2, y2, vx2, vy2 = x + h * vx, y + h * vy, vx + h * a1x, vy + h * a1y
        a2x, a2y = f(x2, y2, vx2, vy2, tau)
        x3, y3, vx3, vy3 = x + h * vx2, y + h * vy2, vx + h * a2x, vy + h * a2y
        a3x, a3y = f(x3, y3, vx3, vy3, tau)
        x4, y4, vx4, vy4 = x + dt_s * vx3, y + dt_s * vy3, vx + dt_s * a3x, vy + dt_s * a3y
        a4x, a4y = f(x4, y4, vx4, vy4, tau)
        k = dt_s / 6.0
        return (x + k * (vx + 2 * vx2 + 2 * vx3 + vx4),
                y + k * (vy + 2 * vy2 + 2 * vy3 + vy4),
                vx + k * (a1x + 2 * a2x + 2 * a3x + a4x),
                vy + k * (a1y + 2 * a2y + 2 * a3y + a4y))


def mass_matrix(rig: Rig, X, mode: Sequence[int] | None = None) -> np.ndarray:
    """Task-space inertia M = W^T Mbar W (+ pin mass), shape (2, 2) [kg]."""
    m11, m12, m22, *_ = Dynamics(rig, mode).terms(float(X[0]), float(X[1]), 0.0, 0.0)
    return np.array([[m11, m12], [m12, m22]])


def coriolis_matrix(rig: Rig, X, Xdot, mode: Sequence[int] | None = None) -> np.ndarray:
    """C = W^T Mbar Wdot + W^T Cbar W of eq. 28, shape (2, 2) [kg/s], at velocity ``Xdot`` [m/s]."""
    from .kinematics import jacobian_rates, jacobians
    X = np.asarray(X, dtype=float)
    Xdot = np.asarray(Xdot, dtype=float)
    g = leg_geometry(rig, X[0], X[1], mode)
    theta = np.array([math.atan2(u[1], u[0]) for u in g.ut])
    alpha = np.array([math.atan2(s, c) for s, c in zip(g.sa, g.ca)])
    S, H = jacobians(rig, theta, alpha)
    Sd, Hd = jacobian_rates(rig, theta, alpha, Xdot)
    C = np.zeros((2, 2))
    for i in range(3):
        Wi = np.stack([S[i], H[i]])
        Wdi = np.stack([Sd[i], Hd[i]])
        leg_rates = Wi @ Xdot        # (theta_dot_i, alpha_dot_i)
        Mb, Cb = leg_matrices(rig, alpha[i], leg_rates[0], leg_rates[1])
        C += Wi.T @ Mb @ Wdi + Wi.T @ Cb @ Wi
    return C


def gravity_load(rig: Rig, X, mode: Sequence[int] | None = None) -> np.ndarray:
    """N = S^T Nbar (2,) [N]: the constant load torque seen in task space."""
    d = Dynamics(rig, mode)
    *_, S, _, _ = d.terms(float(X[0]), float(X[1]), 0.0, 0.0)
    return np.array([sum(S[i][0] * d.n_bar[i] for i in range(3)), sum(S[i][1] * d.n_bar[i] for i in range(3))])


def kinetic_energy(rig: Rig, X, Xdot, mode: Sequence[int] | None = None) -> float:
    """0.5 Xdot^T M Xdot [J]."""
    M = mass_matrix(rig, X, mode)
    v = np.asarray(Xdot, dtype=float)
    return 0.5 * float(v @ M @ v)
