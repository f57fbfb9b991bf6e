"""Kinematics of the redundant planar 3-RRR parallel robot (eq. 4-14).

Vocabulary: ``theta`` (3,) active joint angles [rad], ``alpha`` (3,) passive (elbow) angles
relative to link a_i [rad], ``psi = theta + alpha`` absolute angle of link b_i, ``X`` (2,)
end-effector position [m].  A working mode is three branch signs ``sigma_i`` for the ± of eq. 8;
``sigma_i = +1`` gives ``alpha_i < 0``.

The leg geometry is computed without trigonometry: the elbow ``P_i`` lies on the perpendicular
bisector of ``A_i X`` at distance ``h = sqrt(L^2 - |X - A_i|^2 / 4)``, which is what the
dynamics evaluate thousands of times per simulated second.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from .rig import Rig

__all__ = ['WorkspaceError', 'SingularityError', 'LegGeometry', 'leg_geometry', 'ik', 'fk',
           'passive_angles', 'jacobians', 'jacobian_rates', 'singularity_measure', 'in_workspace',
           'wrap_angle']


class WorkspaceError(ValueError):
    """The end-effector position is outside the workspace of the requested working mode."""


class SingularityError(ValueError):
    """A configuration is singular (a Jacobian loses rank): it is detected, never divided by."""


def wrap_angle(a):
    """Wrap angle(s) [rad] to (-pi, pi]."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    w = np.where(w == -math.pi, math.pi, w)
    return float(w) if np.ndim(w) == 0 else w


class LegGeometry(NamedTuple):
    """Unit vectors and elbow angle of the three legs at one end-effector position.

    ``ut[i] = (cos theta_i, sin theta_i)``, ``up[i] = (cos psi_i, sin psi_i)``, ``sa[i] = sin alpha_i``,
    ``ca[i] = cos alpha_i`` (tuples of Python floats, for speed).
    """

    ut: tuple
    up: tuple
    sa: tuple
    ca: tuple


def leg_geometry(rig: Rig, x: float, y: float, mode: Sequence[int] | None = None) -> LegGeometry:
    """Leg unit vectors at ``X = (x, y)`` [m] for a working mode; raises WorkspaceError outside."""
    L = rig.L
    mode = rig.mode if mode is None else mode
    base = rig.base_xy
    ut, up, sa, ca = [], [], [], []
    for i in range(3):
        dx = x - base[i][0]
        dy = y - base[i][1]
        xi2 = dx * dx + dy * dy
        h2 = L * L - 0.25 * xi2
        if h2 <= 0.0 or xi2 == 0.0:
            raise WorkspaceError(f'X = ({x:.6g}, {y:.6g}) m is outside the workspace: leg {i + 1} '
                                 f'cannot reach it (|X - A_{i + 1}| = {math.sqrt(xi2):.6g} m, 2L = {2 * L:g} m)')
        dist = math.sqrt(xi2)
        s = mode[i] * math.sqrt(h2) / dist        # perpendicular offset, scaled by |D|
        # P - A = D/2 + s * perp(D),  perp(a, b) = (-b, a)
        px, py = 0.5 * dx - s * dy, 0.5 * dy + s * dx
        utx, uty = px / L, py / L
        upx, upy = (dx - px) / L, (dy - py) / L
        ut.append((utx, uty))
        up.append((upx, upy))
        sa.append(utx * upy - uty * upx)          # sin(psi - theta)
        ca.append(utx * upx + uty * upy)
    return LegGeometry(tuple(ut), tuple(up), tuple(sa), tuple(ca))


def ik(rig: Rig, X, mode: Sequence[int] | None = None) -> np.ndarray:
    """Active joint angles of eq. 8 for a working mode.

    Parameters
    ----------
    X : array_like (2,)
        End-effector position [m].
    mode : sequence of three +1/-1, optional
        Branch signs of eq. 8 (default: the rig's working mode).

    Returns
    -------
    theta : ndarray (3,) [rad], wrapped to (-pi, pi].

    Raises
    ------
    WorkspaceError
        When a leg cannot reach ``X``; the message names the point.
    """
    x, y = float(X[0]), float(X[1])
    g = leg_geometry(rig, x, y, mode)
    return np.array([math.atan2(u[1], u[0]) for u in g.ut])


def fk(rig: Rig, theta) -> np.ndarray:
    """End-effector position of eq. 4-6: the circumcentre of the elbows ``P_i`` [m].

    Raises SingularityError when the elbows are collinear (the circumcentre is undefined).
    """
    theta = np.asarray(theta, dtype=float)
    P = rig.base + rig.L * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    (x1, y1), (x2, y2), (x3, y3) = P
    den = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
    n1, n2, n3 = x1 * x1 + y1 * y1, x2 * x2 + y2 * y2, x3 * x3 + y3 * y3
    scale = max(abs(x1) + abs(y1), abs(x2) + abs(y2), abs(x3) + abs(y3)) ** 2
    if abs(den) <= 1e-12 * scale:
        raise SingularityError(f'elbows are collinear for theta = {theta.tolist()}: no forward kinematics')
    x = (n1 * (y2 - y3) + n2 * (y3 - y1) + n3 * (y1 - y2)) / den
    y = (n1 * (x3 - x2) + n2 * (x1 - x3) + n3 * (x2 - x1)) / den
    return np.array([x, y])


def passive_angles(rig: Rig, theta, X) -> np.ndarray:
    """Passive angles of eq. 10 with atan2, wrapped to (-pi, pi] [rad], shape (3,)."""
    theta = np.asarray(theta, dtype=float)
    X = np.asarray(X, dtype=float)
    d = X - rig.base - rig.L * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - theta)


def jacobians(rig: Rig, theta, alpha) -> tuple[np.ndarray, np.ndarray]:
    """S and H of eq. 11-13: ``theta_dot = S Xdot``, ``alpha_dot = H Xdot``, each (3, 2) [1/m].

    Raises SingularityError when some ``sin alpha_i`` is zero.
    """
    theta = np.asarray(theta, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    psi = theta + alpha
    s = np.sin(alpha)
    if np.any(np.abs(s) < 1e-12):
        raise SingularityError(f'sin(alpha) = 0 for alpha = {alpha.tolist()}: S and H are undefined')
    L = rig.L
    S = np.stack([np.cos(psi), np.sin(psi)], axis=1) / (L * s)[:, None]
    d = L * np.stack([np.cos(theta) + np.cos(psi), np.sin(theta) + np.sin(psi)], axis=1)
    H = -d / (L * L * s)[:, None]
    return S, H


def jacobian_rates(rig: Rig, theta, alpha, Xdot) -> tuple[np.ndarray, np.ndarray]:
    """Time derivatives Sdot, Hdot (3, 2) along a motion with end-effector velocity ``Xdot`` [m/s]."""
    S, H = jacobians(rig, theta, alpha)
    Xdot = np.asarray(Xdot, dtype=float)
    theta = np.asarray(theta, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    psi = theta + alpha
    theta_dot, alpha_dot = S @ Xdot, H @ Xdot
    psi_dot = theta_dot + alpha_dot
    L, s, c = rig.L, np.sin(alpha), np.cos(alpha)
    up, ut = np.stack([np.cos(psi), np.sin(psi)], 1), np.stack([np.cos(theta), np.sin(theta)], 1)
    perp_up, perp_ut = np.stack([-up[:, 1], up[:, 0]], 1), np.stack([-ut[:, 1], ut[:, 0]], 1)
    Sd = (psi_dot[:, None] * perp_up) / (L * s)[:, None] - up * (c * alpha_dot / (L * s * s))[:, None]
    Hd = -(theta_dot[:, None] * perp_ut + psi_dot[:, None] * perp_up) / (L * s)[:, None] \
        + (ut + up) * (c * alpha_dot / (L * s * s))[:, None]
    return Sd, Hd


def singularity_measure(rig: Rig, theta, alpha) -> float:
    """Smallest ``|sin alpha_i|`` [-]: 0 at a leg singularity (S loses a row), 1 at best."""
    return float(np.min(np.abs(np.sin(np.asarray(alpha, dtype=float)))))


def in_workspace(rig: Rig, X, mode: Sequence[int] | None = None, min_abs_sin_alpha: float | None = None) -> bool:
    """True when every leg reaches ``X`` with ``|sin alpha_i| >= min_abs_sin_alpha``."""
    limit = rig['limits.min_abs_sin_alpha'] if min_abs_sin_alpha is None else min_abs_sin_alpha
    try:
        g = leg_geometry(rig, float(X[0]), float(X[1]), mode)
    except WorkspaceError:
        return False
    return min(abs(v) for v in g.sa) >= limit
