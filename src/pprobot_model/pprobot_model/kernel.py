"""The compiled kernel: the plant (eq. 24-28, RK4, leg geometry, stops) and the ensemble's tick.

One source for every driver of the plant: :class:`~pprobot_model.dynamics.Dynamics` and
:class:`~pprobot_model.plant.Plant` (so the offline experiment and both modes of the plant
node) call :func:`accel`, :func:`rk4` and :func:`plant_tick` for one run; the ensemble
(:mod:`pprobot_model.ensemble`) calls :func:`tick_runs`, its compiled tick per run (encoders,
velocity, the law, the actuator limits) ending in the same :func:`plant_step`
(:func:`step_runs`: the plant alone, :mod:`pprobot_model.ensemble_dynamics`).

Compiled by numba (``njit``) without ``fastmath``: no reassociation and no fused multiply-add,
so every operation is the IEEE double operation Python's floats do, in the same order;
``math.sqrt`` is exact and ``math.tanh``/``math.atan2`` are the C library's, as in CPython.
The compiled kernel therefore gives the same bits as these functions run as Python (set
``NUMBA_DISABLE_JIT=1`` to run them so; the tests compare both).

``cache=True``: the machine code is kept next to this file (``__pycache__/kernel.*.nbi`` and
``.nbc``, keyed by the hash of this file's source and the CPU: every compiled function is in this
one file, because numba does not see a change in another file a cached function calls).
Compiling it costs 5-15 s of one core, once after a fresh clone or a change of this file:
``scripts/setup.sh`` does it, so that no node or test process pays it.  A process that simulates then pays ``import numba`` (about 0.3 s)
and the first load from the cache (about 0.2 s, numba's code generator starting).  Where this
package's folder is not writable numba uses its user-wide cache (``NUMBA_CACHE_DIR``, default
``~/.cache/numba``); where nothing is, :func:`jit` compiles in every process instead.  This
module is imported only by what simulates the plant (:class:`~pprobot_model.dynamics.Dynamics`),
so the controller, tracker and reference nodes never import numba.

Constants: one float64 row per run, :func:`constants` (indices ``C_*``).  Status codes of
:func:`accel`: 0 ok, :data:`UNREACHABLE` (a leg cannot reach the point: the scalar
``WorkspaceError``), :data:`SINGULAR` (a division by zero: ``ZeroDivisionError``).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ['constants', 'accel', 'rk4', 'geometry', 'plant_step', 'plant_tick', 'step_runs',
           'law_constants', 'tick_runs', 'N_CONSTANTS', 'N_STATE', 'N_LAW', 'SAT_CODES', 'UNREACHABLE',
           'SINGULAR']

C_L, C_IL, C_L2, C_LAM, C_BETA, C_GAM, C_MEE, C_BA, C_BP, C_CA, C_VC, C_MINSIN, C_H, C_SUBSTEPS = range(14)
C_LEG = 14          # leg i: bx, by, sign, n_bar at C_LEG + 4 i
N_CONSTANTS = C_LEG + 12

S_X, S_Y, S_VX, S_VY, S_TH = 0, 1, 2, 3, 4     # plant state row: x, y, vx, vy, theta (3), geometry (12)
S_G = 7
N_STATE = S_G + 12

UNREACHABLE = 1
SINGULAR = 2

_TWO_PI = 2.0 * math.pi
_PI = math.pi

_JIT = dict(cache=True, error_model='numpy', nogil=True)   # never fastmath: bit-identical floats


def jit(fn):
    """``numba.njit`` with :data:`_JIT`: cached machine code, IEEE floats (no fastmath).

    Where numba finds no writable cache location for the function's file (a read-only tree and
    no writable user cache), the function is compiled in every process instead of failing.
    """
    try:
        return njit(**_JIT)(fn)
    except RuntimeError:            # "cannot cache function ...: no locator available"
        return njit(**dict(_JIT, cache=False))(fn)


def constants(rig, mode=None) -> np.ndarray:
    """The kernel's constants of ``rig`` for a working mode (default the rig's), (N_CONSTANTS,).

    Formed with the operations :class:`~pprobot_model.dynamics.Dynamics` always used
    (``1 / L``, ``L * L``, the RK4 step ``timing.control_period_s / timing.substeps_per_tick``).
    """
    p = rig.params
    mode = tuple(rig.mode if mode is None else mode)
    lam, beta, gam = rig.leg_inertia
    L = rig.L
    c = np.zeros(N_CONSTANTS)
    c[:C_LEG] = (L, 1.0 / L, L * L, lam, beta, gam, p['links.end_effector_mass_kg'],
                 p['friction.active_viscous_nms'], p['friction.passive_viscous_nms'],
                 p['friction.active_coulomb_nm'], p['friction.coulomb_smoothing_rad_s'],
                 p['limits.min_abs_sin_alpha'],
                 p['timing.control_period_s'] / p['timing.substeps_per_tick'], p['timing.substeps_per_tick'])
    for i, ((bx, by), sg, nb) in enumerate(zip(rig.base_xy, mode, p['load.active_torque_nm'])):
        c[C_LEG + 4 * i:C_LEG + 4 * i + 4] = (bx, by, float(sg), float(nb))
    return c


@jit
def accel(C, x, y, vx, vy, t0, t1, t2):
    """End-effector acceleration ``(ax, ay, status)`` [m/s^2] under active torques (t0, t1, t2).

    Eq. 28 with the reflected rotor inertia, viscous and smoothed Coulomb friction and the load,
    fused into one scalar loop over the legs (summed in order 1, 2, 3).
    """
    L, iL, lam, beta, gam = C[C_L], C[C_IL], C[C_LAM], C[C_BETA], C[C_GAM]
    b_a, b_p, c_a, v_c = C[C_BA], C[C_BP], C[C_CA], C[C_VC]
    m11 = C[C_MEE]
    m22 = m11
    m12 = 0.0
    fx = 0.0
    fy = 0.0
    L2 = L * L
    for i in range(3):
        o = C_LEG + 4 * i
        bx, by, sign, nb = C[o], C[o + 1], C[o + 2], C[o + 3]
        tau = t0 if i == 0 else (t1 if i == 1 else t2)
        dx = x - bx
        dy = y - by
        xi2 = dx * dx + dy * dy
        h2 = L2 - 0.25 * xi2
        if h2 <= 0.0 or xi2 == 0.0:
            return 0.0, 0.0, UNREACHABLE
        sg = sign * math.sqrt(h2 / xi2)
        px = 0.5 * dx - sg * dy
        py = 0.5 * dy + sg * dx
        utx = px * iL
        uty = py * iL
        upx = (dx - px) * iL
        upy = (dy - py) * iL
        sa = utx * upy - uty * upx
        ca = utx * upx + uty * upy
        if sa == 0.0:
            return 0.0, 0.0, SINGULAR
        k = iL / sa
        s1 = upx * k
        s2 = upy * k
        wx = utx + upx
        wy = uty + upy
        h1 = -wx * k
        h2_ = -wy * k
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
        # applied minus velocity-dependent forces in the leg's joint space
        # (tau - Mbar Wdot Xdot - Cbar theta_dot)
        ta = tau - b_a * theta_dot - nb - (a11 * theta_ddot_v + a12 * alpha_ddot_v - bs * alpha_dot * (theta_dot + psi_dot))
        if c_a != 0.0:
            if v_c == 0.0:
                return 0.0, 0.0, SINGULAR
            ta -= c_a * math.tanh(theta_dot / v_c)
        tp = -b_p * alpha_dot - (a12 * theta_ddot_v + gam * alpha_ddot_v + bs * theta_dot * theta_dot)
        fx += s1 * ta + h1 * tp
        fy += s2 * ta + h2_ * tp
        u1 = a11 * s1 + a12 * h1
        u2 = a12 * s1 + gam * h1
        m11 += s1 * u1 + h1 * u2
        m12 += s2 * u1 + h2_ * u2
        m22 += s2 * (a11 * s2 + a12 * h2_) + h2_ * (a12 * s2 + gam * h2_)
    det = m11 * m22 - m12 * m12
    if det == 0.0:
        return 0.0, 0.0, SINGULAR
    return (m22 * fx - m12 * fy) / det, (m11 * fy - m12 * fx) / det, 0


@jit
def rk4(C, x, y, vx, vy, t0, t1, t2, dt_s):
    """One classical Runge-Kutta step of ``(x, y, vx, vy)`` with the torque held; the new state
    and a status (the first non-zero one of :func:`accel`)."""
    a1x, a1y, st = accel(C, x, y, vx, vy, t0, t1, t2)
    if st:
        return x, y, vx, vy, st
    h = 0.5 * dt_s
    x2, y2, vx2, vy2 = x + h * vx, y + h * vy, vx + h * a1x, vy + h * a1y
    a2x, a2y, st = accel(C, x2, y2, vx2, vy2, t0, t1, t2)
    if st:
        return x, y, vx, vy, st
    x3, y3, vx3, vy3 = x + h * vx2, y + h * vy2, vx + h * a2x, vy + h * a2y
    a3x, a3y, st = accel(C, x3, y3, vx3, vy3, t0, t1, t2)
    if st:
        return x, y, vx, vy, st
    x4, y4, vx4, vy4 = x + dt_s * vx3, y + dt_s * vy3, vx + dt_s * a3x, vy + dt_s * a3y
    a4x, a4y, st = accel(C, x4, y4, vx4, vy4, t0, t1, t2)
    if st:
        return x, y, vx, vy, st
    k = dt_s / 6.0
    return (x + k * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4),
            y + k * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4),
            vx + k * (a1x + 2.0 * a2x + 2.0 * a3x + a4x),
            vy + k * (a1y + 2.0 * a2y + 2.0 * a3y + a4y), 0)


@jit
def _leg(C, i, x, y):
    """Leg ``i``'s ``(ok, cos theta, sin theta, sin alpha, cos alpha)`` at ``(x, y)``."""
    L = C[C_L]
    o = C_LEG + 4 * i
    dx = x - C[o]
    dy = y - C[o + 1]
    xi2 = dx * dx + dy * dy
    h2 = L * L - 0.25 * xi2
    if h2 <= 0.0 or xi2 == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    dist = math.sqrt(xi2)
    s = C[o + 2] * math.sqrt(h2) / dist
    px, py = 0.5 * dx - s * dy, 0.5 * dy + s * dx
    utx, uty = px / L, py / L
    upx, upy = (dx - px) / L, (dy - py) / L
    return True, utx, uty, utx * upy - uty * upx, utx * upx + uty * upy


@jit
def geometry(C, x, y):
    """The leg geometry at ``(x, y)``, as :func:`pprobot_model.kinematics.leg_geometry` computes
    it: ``(status, g)`` with ``g = (utx1, uty1, utx2, uty2, utx3, uty3, sa1, sa2, sa3, ca1, ca2,
    ca3)``; status :data:`UNREACHABLE` (and ``g`` zeros) when a leg cannot reach the point."""
    ok1, ux1, uy1, sa1, ca1 = _leg(C, 0, x, y)
    ok2, ux2, uy2, sa2, ca2 = _leg(C, 1, x, y)
    ok3, ux3, uy3, sa3, ca3 = _leg(C, 2, x, y)
    st = 0 if ok1 and ok2 and ok3 else UNREACHABLE
    return st, (ux1, uy1, ux2, uy2, ux3, uy3, sa1, sa2, sa3, ca1, ca2, ca3)


@jit
def _unwrap(th, u, v):
    """``atan2(v, u)`` moved by whole turns next to the continuous angle ``th`` (Plant's unwrap)."""
    a = math.atan2(v, u)
    d = th - a
    if d > _PI or d < -_PI:
        a += _TWO_PI * round(d / _TWO_PI)
    return a


@jit
def plant_step(C, x, y, vx, vy, t0, t1, t2, h, substeps, th0, th1, th2, g):
    """One control period of the plant with the (saturated) torque held.

    ``substeps`` RK4 steps of ``h``; then the mechanical stop: when the integration failed,
    the state is not finite, a leg cannot reach the new point or some ``|sin alpha_i|`` is under
    ``limits.min_abs_sin_alpha``, the end effector is held at ``(x, y)`` at rest with the
    previous geometry ``g``.  Returns ``(at_stop, x, y, vx, vy, th0, th1, th2, g)``: the new
    state, the continuous active angles unwrapped from ``th*`` and the geometry (as
    :func:`geometry`).
    """
    nx, ny, nvx, nvy = x, y, vx, vy
    st = 0
    for _ in range(substeps):
        nx, ny, nvx, nvy, st = rk4(C, nx, ny, nvx, nvy, t0, t1, t2, h)
        if st:
            break
    stop = st != 0 or not math.isfinite(nx + ny + nvx + nvy)
    if not stop:
        st, gn = geometry(C, nx, ny)
        lim = C[C_MINSIN]
        if st or abs(gn[6]) < lim or abs(gn[7]) < lim or abs(gn[8]) < lim:
            stop = True
        else:
            g = gn
    if stop:
        nx, ny, nvx, nvy = x, y, 0.0, 0.0
    return (stop, nx, ny, nvx, nvy, _unwrap(th0, g[0], g[1]), _unwrap(th1, g[2], g[3]),
            _unwrap(th2, g[4], g[5]), g)


@jit
def plant_tick(C, S, t0, t1, t2):
    """:func:`plant_step` of one plant whose state row ``S`` (N_STATE,) it updates in place
    (x, y, vx, vy, the three continuous active angles, the geometry), with the RK4 step and
    substeps of ``C``.  Returns ``(at_stop, x, y, vx, vy, th0, th1, th2)``.

    The scalar plant's entry point: one array instead of 19 floats makes the call from Python
    cheaper (numba's dispatch costs about 25 ns a scalar argument and much more for a tuple).
    """
    g = (S[7], S[8], S[9], S[10], S[11], S[12], S[13], S[14], S[15], S[16], S[17], S[18])
    stop, x, y, vx, vy, th0, th1, th2, gn = plant_step(C, S[0], S[1], S[2], S[3], t0, t1, t2, C[C_H],
                                                       int(C[C_SUBSTEPS]), S[4], S[5], S[6], g)
    S[0], S[1], S[2], S[3], S[4], S[5], S[6] = x, y, vx, vy, th0, th1, th2
    for r in range(12):
        S[7 + r] = gn[r]
    return stop, x, y, vx, vy, th0, th1, th2


@jit
def step_runs(C, x, y, vx, vy, tau, h, substeps, theta, G):
    """:func:`plant_step` for every run of an ensemble, in place.

    ``C`` (N, N_CONSTANTS); ``x, y, vx, vy`` (N,); ``tau`` (3, N) saturated torques; ``theta``
    (3, N) continuous active angles; ``G`` (12, N) geometry rows as :func:`geometry` orders them.
    Returns a (N,) bool: the runs at a mechanical stop this tick.
    """
    n = x.shape[0]
    stop = np.zeros(n, dtype=np.bool_)
    for j in range(n):
        g = (G[0, j], G[1, j], G[2, j], G[3, j], G[4, j], G[5, j], G[6, j], G[7, j], G[8, j],
             G[9, j], G[10, j], G[11, j])
        s, x[j], y[j], vx[j], vy[j], theta[0, j], theta[1, j], theta[2, j], gn = plant_step(
            C[j], x[j], y[j], vx[j], vy[j], tau[0, j], tau[1, j], tau[2, j], h, substeps,
            theta[0, j], theta[1, j], theta[2, j], g)
        stop[j] = s
        for r in range(12):
            G[r, j] = gn[r]
    return stop


# --- the ensemble's tick: encoders, velocity, the law, the actuator limits, the plant ----------
# In this file, with the plant it calls: numba's cache is keyed on the hash of the file that
# defines a function, not on the files of the functions it calls, so a change of the plant
# above must invalidate the cached ensemble tick too.
#
# tick_runs is one 0.5 ms tick of every active run of pprobot_model.ensemble.run_ensemble
# between its sensor events: the quantised incremental encoders and their backward-difference
# velocity (optional low-pass), the run's law (eq. 44 with its saturation f, integral clamp and
# torque clip, or the joint PID of pprobot_model.joint_law), zero torque while the run has no S or
# no vision sample yet (or, joint PID, no reachable set-point), the actuator limits, then
# plant_step.  The absolute samples (S every 15 ms) and the exposures stay in numpy in the
# ensemble.  Each run's arithmetic is the scalar VelocityEstimator's, VisualPID's, JointPID's and
# Dynamics.saturate's, operation for operation.

(K_KP, K_KI, K_KD, K_HAS_KI, K_SAT, K_EPS, K_RC, K_RS, K_JOINT, K_JKP, K_JKI, K_JKD, K_HAS_JKI,
 K_JCLAMP, K_CLAMP, K_TLIM, K_ALPHA_F, K_FILTERED) = (0, 2, 4, 6, 7, 8, 9, 10, 11, 12, 15, 18, 21,
                                                     22, 23, 24, 25, 26)
N_LAW = 27

SAT_CODES = {'tanh': 0, 'atan': 1}
"""The saturating functions f the kernel knows (:data:`pprobot_model.control_law.SATURATIONS`)."""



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
def _wrap_pi(d):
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
            r0 = _wrap_pi(q0 - last_q[0, j]) / T
            r1 = _wrap_pi(q1 - last_q[1, j]) / T
            r2 = _wrap_pi(q2 - last_q[2, j]) / T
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
            e0 = _wrap_pi(thr[0, i] - q0)
            e1 = _wrap_pi(thr[1, i] - q1)
            e2 = _wrap_pi(thr[2, i] - q2)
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
