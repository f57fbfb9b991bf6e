"""The ensemble's compiled tick: encoders, velocity, the law and the plant, run by run.

:func:`tick_runs` is one 0.5 ms tick of every active run of :func:`pprobot_model.ensemble.run_ensemble`
between its sensor events: the quantised incremental encoders and their backward-difference
velocity (optional low-pass), the run's law (eq. 44 with its saturation f, integral clamp and
torque clip, or the joint PID of :mod:`pprobot_model.joint_law`), zero torque while the run
has no S or no vision sample yet (or, joint PID, no reachable set-point), the actuator limits,
then the plant through the scalar plant's own :func:`pprobot_model.kernel.plant_step`.  The
absolute-encoder samples (S rebuilt every 15 ms) and the exposures stay in numpy in the
ensemble: they happen on one tick in 30 and in 10.

Each run's arithmetic is the scalar controller's (:class:`~pprobot_model.control_law.VisualPID`,
:class:`~pprobot_model.joint_law.JointPID`, :class:`~pprobot_model.control_law.VelocityEstimator`)
operation for operation, with ``math``'s functions (numba: the C library's, as CPython), no
fastmath.  Per-run constants are the rows of :func:`law_constants`.
"""
from __future__ import annotations

import math

import numpy as np
from .kernel import jit, plant_step

__all__ = ['law_constants', 'tick_runs', 'N_LAW', 'SAT_CODES']

(K_KP, K_KI, K_KD, K_HAS_KI, K_SAT, K_EPS, K_RC, K_RS, K_JOINT, K_JKP, K_JKI, K_JKD, K_HAS_JKI,
 K_JCLAMP, K_CLAMP, K_TLIM, K_ALPHA_F, K_FILTERED) = (0, 2, 4, 6, 7, 8, 9, 10, 11, 12, 15, 18, 21,
                                                     22, 23, 24, 25, 26)
N_LAW = 27

SAT_CODES = {'tanh': 0, 'atan': 1}
"""The saturating functions f the kernel knows (:data:`pprobot_model.control_law.SATURATIONS`)."""

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def law_constants(configs, control_period_s: float) -> np.ndarray:
    """(N_LAW, N) law constants of N :class:`~pprobot_model.control_law.ControllerConfig`.

    Raises ValueError naming a saturation function the kernel does not know.
    """
    out = np.zeros((N_LAW, len(configs)))
    for j, c in enumerate(configs):
        if c.saturation not in SAT_CODES:
            raise ValueError(f'saturation.function: {c.saturation!r} has no compiled form (known: {sorted(SAT_CODES)})')
        f = c.filter_cutoff_hz
        col = out[:, j]
        col[K_KP:K_KP + 2], col[K_KI:K_KI + 2], col[K_KD:K_KD + 2] = c.kp, c.ki, c.kd
        col[K_HAS_KI] = bool(c.ki[0] or c.ki[1])
        col[K_SAT], col[K_EPS] = SAT_CODES[c.saturation], c.epsilon_px
        col[K_RC], col[K_RS] = math.cos(c.rotation_rad), math.sin(c.rotation_rad)
        col[K_JOINT] = c.law == 'joint_pid'
        col[K_JKP:K_JKP + 3], col[K_JKI:K_JKI + 3], col[K_JKD:K_JKD + 3] = c.joint_kp, c.joint_ki, c.joint_kd
        col[K_HAS_JKI] = bool(c.joint_ki[0] or c.joint_ki[1] or c.joint_ki[2])
        col[K_JCLAMP], col[K_CLAMP], col[K_TLIM] = c.joint_integral_clamp_rad_s, c.integral_clamp_px_s, c.torque_limit_nm
        # the velocity filter's coefficient, as VelocityEstimator.update forms it
        col[K_ALPHA_F] = 1.0 - math.exp(-2.0 * math.pi * f * control_period_s) if f > 0.0 else 0.0
        col[K_FILTERED] = f > 0.0
    return out


@jit
def _clip(v, m):
    """``max(-m, min(m, v))`` as Python evaluates it."""
    v = v if v < m else m
    return v if v > -m else -m


@jit
def _wrap(d):
    if d > _PI or d <= -_PI:
        d = _PI - (_PI - d) % _TWO_PI          # into (-pi, pi]
    return d


@jit
def _f(code, y, eps):
    if code == 0:
        return eps * math.tanh(y / eps)
    return (2.0 * eps / _PI) * math.atan(0.5 * _PI * y / eps)


@jit
def tick_runs(first, T, K, inc_quantum, tau_max, ids, xr, thr, sp_ok, S_ok, latest, Sp, STp,
              theta, last_q, theta_dot, z, zj, C, x, y, vx, vy, G, h, substeps,
              tau_out, seen_out, peak, stops, tail, in_tail, X_row):
    """One tick of every active run, in place; returns the (n,) bool of runs at a stop.

    ``first``: tick 0 (the velocity is zero, the first sample only stored).  ``K`` (N_LAW, n)
    law constants, ``inc_quantum``/``tau_max`` (n,) encoder count [rad] and actuator limit
    [N m]; ``ids`` (n,) each active run's column in ``xr`` (2, N) set-points [px], ``thr``
    (3, N) joint set-points [rad] and ``sp_ok`` (N,); ``S_ok`` (n,), ``latest`` (2, n) the
    vision sample in use [px], ``Sp`` (2, 3, n) and ``STp`` (3, 2, n) the pseudo-inverses;
    state updated: ``theta`` (3, n) is read (the true continuous angles before the step) and
    stepped, ``last_q``, ``theta_dot`` (3, n), ``z`` (2, n), ``zj`` (3, n), the plant's
    ``x, y, vx, vy`` (n,) and ``G`` (12, n) (see :func:`pprobot_model.kernel.step_runs`).  Out:
    ``tau_out`` (3, n) the torques applied (saturated), ``seen_out`` (n,) whether the run had S
    and a vision sample; accumulated: ``peak`` (3, n) the largest |torque| applied, ``stops``
    (n,) the ticks at a stop, ``tail`` (3, n) the sum of the torques applied while ``in_tail``;
    ``X_row`` (2, N) gets the new position of run ``ids[j]`` in column ``ids[j]``.
    """
    n = x.shape[0]
    stop = np.zeros(n, dtype=np.bool_)
    for j in range(n):
        q = inc_quantum[j]
        # incremental encoders, backward difference (VelocityEstimator.update)
        q0 = q * round(theta[0, j] / q)
        q1 = q * round(theta[1, j] / q)
        q2 = q * round(theta[2, j] / q)
        if not first:
            r0 = _wrap(q0 - last_q[0, j]) / T
            r1 = _wrap(q1 - last_q[1, j]) / T
            r2 = _wrap(q2 - last_q[2, j]) / T
            if K[K_FILTERED, j] != 0.0:
                a = K[K_ALPHA_F, j]
                theta_dot[0, j] = theta_dot[0, j] + a * (r0 - theta_dot[0, j])
                theta_dot[1, j] = theta_dot[1, j] + a * (r1 - theta_dot[1, j])
                theta_dot[2, j] = theta_dot[2, j] + a * (r2 - theta_dot[2, j])
            else:
                theta_dot[0, j], theta_dot[1, j], theta_dot[2, j] = r0, r1, r2
        last_q[0, j], last_q[1, j], last_q[2, j] = q0, q1, q2
        td0, td1, td2 = theta_dot[0, j], theta_dot[1, j], theta_dot[2, j]
        i = ids[j]
        seen = S_ok[j] and math.isfinite(latest[0, j])
        joint = K[K_JOINT, j] != 0.0
        ctrl = seen and (not joint or sp_ok[i])
        m = K[K_TLIM, j]
        t0 = t1 = t2 = 0.0
        if ctrl and not joint:
            # eq. 44 (VisualPID.step): Y = R(beta)^T (Xi* - Xi), Xdot = S^+ theta_dot
            ex = xr[0, i] - latest[0, j]
            ey = xr[1, i] - latest[1, j]
            rc, rs = K[K_RC, j], K[K_RS, j]
            y1 = rc * ex + rs * ey
            y2 = -rs * ex + rc * ey
            evx = Sp[0, 0, j] * td0 + Sp[0, 1, j] * td1 + Sp[0, 2, j] * td2
            evy = Sp[1, 0, j] * td0 + Sp[1, 1, j] * td1 + Sp[1, 2, j] * td2
            z1, z2 = z[0, j], z[1, j]
            if K[K_HAS_KI, j] != 0.0:
                code, eps = K[K_SAT, j], K[K_EPS, j]
                z1 += _f(code, y1, eps) * T
                z2 += _f(code, y2, eps) * T
                c = K[K_CLAMP, j]
                if c > 0.0:
                    z1 = _clip(z1, c)
                    z2 = _clip(z2, c)
                z[0, j], z[1, j] = z1, z2
            u1 = K[K_KP, j] * y1 + K[K_KI, j] * z1 - K[K_KD, j] * evx
            u2 = K[K_KP + 1, j] * y2 + K[K_KI + 1, j] * z2 - K[K_KD + 1, j] * evy
            t0 = _clip(STp[0, 0, j] * u1 + STp[0, 1, j] * u2, m)
            t1 = _clip(STp[1, 0, j] * u1 + STp[1, 1, j] * u2, m)
            t2 = _clip(STp[2, 0, j] * u1 + STp[2, 1, j] * u2, m)
        elif ctrl:
            # the joint PID (JointPID.step): e = theta* - theta from the incremental encoders
            e0 = _wrap(thr[0, i] - q0)
            e1 = _wrap(thr[1, i] - q1)
            e2 = _wrap(thr[2, i] - q2)
            w0, w1, w2 = zj[0, j], zj[1, j], zj[2, j]
            if K[K_HAS_JKI, j] != 0.0:
                c = K[K_JCLAMP, j]
                w0 += e0 * T
                w1 += e1 * T
                w2 += e2 * T
                if c > 0.0:
                    w0 = _clip(w0, c)
                    w1 = _clip(w1, c)
                    w2 = _clip(w2, c)
                zj[0, j], zj[1, j], zj[2, j] = w0, w1, w2
            t0 = _clip(K[K_JKP, j] * e0 + K[K_JKI, j] * w0 - K[K_JKD, j] * td0, m)
            t1 = _clip(K[K_JKP + 1, j] * e1 + K[K_JKI + 1, j] * w1 - K[K_JKD + 1, j] * td1, m)
            t2 = _clip(K[K_JKP + 2, j] * e2 + K[K_JKI + 2, j] * w2 - K[K_JKD + 2, j] * td2, m)
        # the actuator limits (Dynamics.saturate): NaN -> 0
        mx = tau_max[j]
        t0 = 0.0 if t0 != t0 else (mx if t0 > mx else (-mx if t0 < -mx else t0))
        t1 = 0.0 if t1 != t1 else (mx if t1 > mx else (-mx if t1 < -mx else t1))
        t2 = 0.0 if t2 != t2 else (mx if t2 > mx else (-mx if t2 < -mx else t2))
        tau_out[0, j], tau_out[1, j], tau_out[2, j] = t0, t1, t2
        seen_out[j] = seen
        peak[0, j] = max(peak[0, j], abs(t0))
        peak[1, j] = max(peak[1, j], abs(t1))
        peak[2, j] = max(peak[2, j], abs(t2))
        g = (G[0, j], G[1, j], G[2, j], G[3, j], G[4, j], G[5, j], G[6, j], G[7, j], G[8, j],
             G[9, j], G[10, j], G[11, j])
        s, x[j], y[j], vx[j], vy[j], theta[0, j], theta[1, j], theta[2, j], gn = plant_step(
            C[j], x[j], y[j], vx[j], vy[j], t0, t1, t2, h, substeps,
            theta[0, j], theta[1, j], theta[2, j], g)
        stop[j] = s
        if s:
            stops[j] += 1
        if in_tail:
            tail[0, j] += t0
            tail[1, j] += t1
            tail[2, j] += t2
        X_row[0, i] = x[j]
        X_row[1, i] = y[j]
        for r in range(12):
            G[r, j] = gn[r]
    return stop
