"""The joint-space PID (``law: joint_pid``): the industrial baseline the paper argues against.

Per active joint ``i``, with ``theta*`` the set-point the controller derives from the desired
pixel through its believed camera and inverse kinematics
(:meth:`pprobot_model.belief.Belief.joint_setpoint`)::

    e_i   = theta*_i - theta_i                       [rad]   (theta: incremental encoders)
    z_i  += e_i dt                                   [rad s] (clamped to limits.joint_integral_clamp_rad_s)
    tau_i = Kp_i e_i + Ki_i z_i - Kd_i theta_dot_i        [N m]   (clipped to limits.torque_limit_nm)

Units: ``joint_gains.kp`` [N m/rad], ``joint_gains.ki`` [N m/(rad s)], ``joint_gains.kd``
[N m s/rad].  The torque limit, the mode machine (waiting, damping with ``-Kd theta_dot`` and the
integral frozen, fault), the velocity estimate and the measurement timing are the visual
PID's (:class:`~pprobot_model.controller_core.ControllerCore`); the measured pixel itself is
not used, only its freshness (the same vision watchdog for both laws).

Redundant actuation: three joints drive two degrees of freedom, so three set-points from a
wrong belief are in general not reachable together; each integral then grows against the
others until the torque limit, loading the mechanism with an internal torque that moves
nothing.  :func:`internal_torque_nm` measures it: the component of ``tau`` along the null
space of the true ``S^T`` (``M Xdd + C Xd + N = S^T tau``: that component produces no motion).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .kinematics import leg_geometry
from .params import ParamSpec
from .rig import Rig

__all__ = ['LAWS', 'JOINT_PARAMS', 'JOINT_DEFAULTS', 'JointPID', 'null_direction', 'internal_torque_nm']

LAWS = ('visual_pid', 'joint_pid')
"""``law``: eq. 44 (the paper) or the joint PID of this module."""

_P = ParamSpec
JOINT_PARAMS: tuple[ParamSpec, ...] = (
    _P('law', 'str', 'control law: visual_pid (eq. 44) or joint_pid (PID on the active joints) [-]',
       choices=LAWS),
    _P('joint_gains.kp', 'float[]', 'joint PID proportional gain per active joint [N m/rad]', 0.0, None, True,
       length=3),
    _P('joint_gains.ki', 'float[]', 'joint PID integral gain per active joint, 0 disables it [N m/(rad s)]', 0.0,
       length=3),
    _P('joint_gains.kd', 'float[]', 'joint PID derivative gain per active joint [N m s/rad]', 0.0, length=3),
    _P('limits.joint_integral_clamp_rad_s', 'float',
       'bound on each component of the joint PID integral, 0 = none [rad s]', 0.0),
)
"""Parameters of the law choice and of the joint PID (controller section)."""

JOINT_DEFAULTS = {
    'law': 'visual_pid',
    # chosen on the paper's rig with an exact belief (config/controller.yaml says how)
    'joint_gains.kp': (3.0, 3.0, 3.0),
    'joint_gains.ki': (1.5, 1.5, 1.5),
    'joint_gains.kd': (0.03, 0.03, 0.03),
    'limits.joint_integral_clamp_rad_s': 0.0,
}
"""Defaults of :data:`JOINT_PARAMS` (config/controller.yaml holds the same values)."""


def _wrap(d: float) -> float:
    if d > math.pi or d <= -math.pi:
        d = math.pi - (math.pi - d) % (2.0 * math.pi)      # into (-pi, pi]
    return d


class JointPID:
    """Stateful joint PID: the integral of the joint errors plus the law (module docstring).

    Parameters
    ----------
    config : pprobot_model.control_law.ControllerConfig
        Its ``joint_kp``, ``joint_ki``, ``joint_kd``, ``joint_integral_clamp_rad_s`` and
        ``torque_limit_nm`` are used.
    """

    def __init__(self, config):
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Zero the integral."""
        self.integral = (0.0, 0.0, 0.0)

    def set_config(self, config) -> None:
        """Swap gains and limits; the integral is kept."""
        self.config = config

    def step(self, theta_ref: Sequence[float], theta: Sequence[float], theta_dot: Sequence[float],
             dt_s: float, integrate: bool = True) -> tuple[float, float, float]:
        """Torques (3,) [N m] for one tick of ``dt_s`` [s].

        Parameters
        ----------
        theta_ref, theta : sequence of 3 float
            Set-point and measured active joint angles [rad].
        theta_dot : sequence of 3 float
            Active joint velocities [rad/s].
        dt_s : float
            Tick length [s], > 0: the integral advances by ``e dt_s`` (forward Euler, before the
            torque is formed, as the visual PID's).
        integrate : bool
            False freezes the integral.

        Raises
        ------
        ValueError
            On non-finite inputs or ``dt_s <= 0``, without changing the state.
        """
        cfg = self.config
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
        e = [_wrap(r - t) for r, t in zip(theta_ref, theta)]
        if not all(math.isfinite(v) for v in e) or not all(math.isfinite(q) for q in theta_dot):
            raise ValueError('non-finite joint error or velocity')
        z = list(self.integral)
        ki = cfg.joint_ki
        if integrate and (ki[0] or ki[1] or ki[2]):
            c = cfg.joint_integral_clamp_rad_s
            for i in range(3):
                z[i] += e[i] * dt_s
                if c > 0.0:
                    z[i] = max(-c, min(c, z[i]))
        kp, kd = cfg.joint_kp, cfg.joint_kd
        m = cfg.torque_limit_nm
        self.integral = (z[0], z[1], z[2])
        return tuple(max(-m, min(m, kp[i] * e[i] + ki[i] * z[i] - kd[i] * theta_dot[i])) for i in range(3))

    def damping(self, theta_dot: Sequence[float]) -> tuple[float, float, float]:
        """Damping-only torques ``-Kd theta_dot`` (3,) [N m]; the integral is untouched."""
        kd, m = self.config.joint_kd, self.config.torque_limit_nm
        return tuple(max(-m, min(m, -kd[i] * theta_dot[i])) for i in range(3))


def null_direction(rig: Rig, X_m: Sequence[float]) -> np.ndarray:
    """Unit vector (3,) spanning the null space of the true ``S^T`` at ``X_m`` [m] (sign: first
    non-zero component positive): joint torques along it move nothing."""
    g = leg_geometry(rig, float(X_m[0]), float(X_m[1]))
    S = np.array([[u[0] / (rig.L * s), u[1] / (rig.L * s)] for u, s in zip(g.up, g.sa)])
    n = np.cross(S[:, 0], S[:, 1])
    n /= np.linalg.norm(n)
    return n if n[np.flatnonzero(np.abs(n) > 1e-12)[0]] > 0 else -n


def internal_torque_nm(rig: Rig, X_m, tau_nm) -> np.ndarray:
    """Internal (motionless) part of the joint torques [N m]: ``|n . tau|``, ``n`` from :func:`null_direction`.

    Parameters
    ----------
    X_m : array_like (2,) or (n, 2)
        True end-effector positions [m].
    tau_nm : array_like (3,) or (n, 3)
        Joint torques applied there [N m].

    Returns
    -------
    float or ndarray (n,) [N m]
    """
    X = np.atleast_2d(np.asarray(X_m, dtype=float))
    tau = np.atleast_2d(np.asarray(tau_nm, dtype=float))
    out = np.array([abs(float(null_direction(rig, x) @ t)) for x, t in zip(X, tau)])
    return float(out[0]) if np.ndim(X_m) == 1 else out
