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

The hot path (:meth:`Dynamics.xddot`, :meth:`Dynamics.rk4_step`) is the compiled scalar
kernel of :mod:`pprobot_model.kernel` (the same IEEE operations as Python floats, in the same
order); :meth:`Dynamics.terms` and the matrix functions here are the readable Python forms the
tests check it against.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .kinematics import WorkspaceError, leg_geometry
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
        from . import kernel        # numba: imported by what simulates the plant only
        self._kernel = kernel
        self.constants = kernel.constants(rig, self.mode)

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

        Same model as :meth:`terms` plus friction and load, fused into one scalar loop: the
        compiled :func:`pprobot_model.kernel.accel`, the integrator's hot path.  The torque is
        applied as given (see :meth:`saturate`).  Raises WorkspaceError when a leg cannot reach
        ``(x, y)``, ZeroDivisionError at a singular point.
        """
        ax, ay, status = self._kernel.accel(self.constants, float(x), float(y), float(vx), float(vy),
                                            float(tau[0]), float(tau[1]), float(tau[2]))
        if status:
            self._raise(status, x, y)
        return ax, ay

    def _raise(self, status: int, x: float, y: float):
        if status == self._kernel.UNREACHABLE:
            leg_geometry(self.rig, x, y, self.mode)   # raises WorkspaceError with the message
            raise WorkspaceError(f'an RK4 stage from X = ({x:.6g}, {y:.6g}) m leaves the workspace')
        raise ZeroDivisionError(f'singular configuration at X = ({x:.6g}, {y:.6g}) m')

    def saturate(self, tau: Sequence[float]) -> tuple[float, float, float]:
        """Actuator torque limits: each component clipped to ±``drive.torque_limit_nm``; NaN -> 0."""
        m = self.tau_max
        t1, t2, t3 = tau
        return (0.0 if t1 != t1 else (m if t1 > m else (-m if t1 < -m else float(t1))),
                0.0 if t2 != t2 else (m if t2 > m else (-m if t2 < -m else float(t2))),
                0.0 if t3 != t3 else (m if t3 > m else (-m if t3 < -m else float(t3))))

    def rk4_step(self, state: Sequence[float], tau: Sequence[float], dt_s: float):
        """One classical Runge-Kutta step of ``(x, y, vx, vy)`` [m, m/s] with ``tau`` held
        (:func:`pprobot_model.kernel.rk4`); raises as :meth:`xddot` does."""
        x, y, vx, vy = state
        *s, status = self._kernel.rk4(self.constants, float(x), float(y), float(vx), float(vy),
                                      float(tau[0]), float(tau[1]), float(tau[2]), float(dt_s))
        if status:
            # where the failing evaluation was does not matter to the caller: name the start
            self._raise(status, x, y)
        return tuple(s)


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
