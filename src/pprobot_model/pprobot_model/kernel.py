"""The compiled kernel: the plant (eq. 24-28, RK4, leg geometry, stops) and the ensemble's tick.

One source for every driver of the plant: :func:`plant_runs` steps ``n`` plants, runs as
columns.  :class:`~pprobot_model.plant.Plant` (so the offline experiment and both modes of the
plant node) calls it through :func:`plant_tick` with one run, and
:class:`~pprobot_model.dynamics.Dynamics` uses :func:`accel` and :func:`rk4`; the ensemble
(:mod:`pprobot_model.ensemble`) calls :func:`ensemble_ticks`, its compiled ticks (per run the
absolute samples and S, the exposures and deliveries, the encoders, velocity, the law, the
actuator limits; then :func:`plant_runs` for all of them; :func:`tick_runs`: the same tick with
its sensor inputs held; :func:`step_runs`: the plant alone).  Eq. 28 is written
once, per leg (``_leg_frame``, ``_leg_rate``, ``_leg_terms``, ``_sum_legs``, inlined where they
are used): from :data:`VECTOR_MIN_RUNS` runs on, :func:`plant_runs` evaluates it in passes over
the runs that the compiler vectorises (AVX2: four runs an instruction, AVX-512 eight;
:func:`accel_runs`, :func:`rk4_runs`), below that run by run in one pass each (``_accel_one``,
``_rk4_one``); the floats are the same.  :func:`marker_cover` is the camera's marker patch and :func:`compose_image`
its image, composed in one pass.

Compiled by numba (``njit``) without ``fastmath``: no reassociation and no fused multiply-add
but the explicit ones of :func:`_tanh`, so every operation is the IEEE double operation Python's
floats do, in the same order; ``math.sqrt`` is exact and ``math.atan2`` (and the law's
``math.tanh``) are the C library's, as in CPython.  The plant's ``tanh`` (the smoothed Coulomb
friction, twelve a tick) is :func:`_tanh`: the operations of fdlibm's ``tanh`` over its
``expm1``, as glibc (2.36, x86-64 with FMA) compiles them, written without branches so that the
passes over the runs vectorise it (2.6x cheaper than the C library's, called run by run); on
such a machine it gives the C library's bits (tests/model/test_kernel.py compares 4e6 inputs),
elsewhere the same floats as here.  The compiled kernel therefore gives the same bits as these
functions run as Python (set ``NUMBA_DISABLE_JIT=1`` to run them so; the tests compare both).

``cache=True``: the machine code is kept next to this file (``__pycache__/kernel.*.nbi`` and
``.nbc``, keyed by the hash of this file's source and the CPU: every compiled function is in this
one file, because numba does not see a change in another file a cached function calls).
Compiling it costs about 25 s of one core (the vectorised passes), once after a fresh clone or
a change of this file: ``scripts/setup.sh`` does it, so that no node or test process pays it.
A process that simulates then pays ``import numba`` (about 0.6 s) and the first load from the
cache (about 0.5 s, numba's code generator starting; 2026-12-20).  Where this package's folder
is not writable numba uses its user-wide cache (``NUMBA_CACHE_DIR``, default
``~/.cache/numba``); where nothing is, :func:`jit` compiles in every process instead.  This
module is imported only by what simulates the plant (:class:`~pprobot_model.dynamics.Dynamics`),
so the controller, tracker and reference nodes never import numba.

Constants: one float64 column per run, :func:`constants` (indices ``C_*``).  Status codes of
:func:`accel`: 0 ok, :data:`UNREACHABLE` (a leg cannot reach the point: the scalar
``WorkspaceError``), :data:`SINGULAR` (a division by zero: ``ZeroDivisionError``).
"""
from __future__ import annotations

import math
import struct
from fractions import Fraction

import numpy as np
from numba import config, njit, types
from numba.extending import intrinsic

__all__ = ['constants', 'accel_runs', 'rk4_runs', 'geometry_runs', 'plant_runs', 'accel', 'rk4', 'geometry',
           'plant_tick', 'marker_cover', 'compose_image', 'step_runs', 'law_constants', 'tick_runs', 'ensemble_ticks', 'N_CONSTANTS', 'N_STATE',
           'N_LAW', 'N_EVENTS', 'SAT_CODES', 'UNREACHABLE', 'SINGULAR', 'FLAG_STOP', 'FLAG_SINGULAR',
           'FLAG_DIVERGED', 'FLAG_NON_FINITE']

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


# --- the plant, every run at once ------------------------------------------------------------
# Runs are columns: C (N_CONSTANTS, n), the state Z (N_STATE, n), torques (3, n).  Each pass is a
# loop over the runs whose body is straight-line arithmetic with selects instead of branches, so
# the compiler vectorises it (AVX2: four runs an instruction, AVX-512 eight) without changing a
# bit: IEEE division and square root are exact in every lane, nothing is reassociated.  The C library's
# atan2 is called run by run in a pass of its own (the tanh is _tanh, vectorised with the rest).  No short-circuit ``and``/``or`` in
# a pass or in what it inlines (``&``/``|`` instead): the branch it makes stops the vectoriser
# (the floats stay the same, the ensemble gets twice slower; tests/model/test_kernel.py checks).
# Nor a pass that writes many rows: the compiler checks at run time that its output rows do not
# overlap its inputs and gives up past a few of them (geometry_runs is a pass a leg, the state's
# update after a step a pass a row, for that).
# Every quantity a failed run (a leg that cannot reach, a zero divisor) would divide by is
# replaced by 1.0 first, so no lane raises when these functions run as Python
# (NUMBA_DISABLE_JIT=1); the status says the result is not to be used.


def _inline(fn):
    """:func:`jit`, inlined into its callers (their loops stay straight-line, vectorisable)."""
    try:
        return njit(inline='always', **_JIT)(fn)
    except RuntimeError:            # no cache locator (see jit)
        return njit(inline='always', **dict(_JIT, cache=False))(fn)


@_inline
def _leg_frame(C, o, j, x, y):
    """Leg at ``C[o:o+4, j]`` with the end effector at ``(x, y)``: ``(reaches, utx, uty, upx,
    upy, sa, k)``, the unit vectors of its links (times 1/L as multiplications), sin alpha and
    ``k = 1 / (L sin alpha)`` (1/L where sin alpha is 0: the status says so)."""
    L = C[C_L, j]
    iL = C[C_IL, j]
    dx = x - C[o, j]
    dy = y - C[o + 1, j]
    xi2 = dx * dx + dy * dy
    h2 = L * L - 0.25 * xi2
    ok = not ((h2 <= 0.0) | (xi2 == 0.0))     # no short-circuit: the passes stay branch-free
    sg = C[o + 2, j] * math.sqrt((h2 if ok else 1.0) / (xi2 if ok else 1.0))
    px = 0.5 * dx - sg * dy
    py = 0.5 * dy + sg * dx
    utx = px * iL
    uty = py * iL
    upx = (dx - px) * iL
    upy = (dy - py) * iL
    sa = utx * upy - uty * upx
    return ok, utx, uty, upx, upy, sa, iL / (sa if sa != 0.0 else 1.0)


@_inline
def _leg_rate(C, o, j, x, y, vx, vy):
    """Leg at ``C[o:o+4, j]``: ``theta_dot / v_c`` at the state, the argument of the Coulomb tanh."""
    _, _, _, upx, upy, _, k = _leg_frame(C, o, j, x, y)
    v_c = C[C_VC, j]
    return ((upx * k) * vx + (upy * k) * vy) / (v_c if v_c != 0.0 else 1.0)


@_inline
def _leg_terms(C, o, j, x, y, vx, vy, tau, coulomb):
    """Leg at ``C[o:o+4, j]`` under its torque ``tau``: its terms of eq. 28 and its status.

    ``(fx, fy, m11, m12, m22, unreachable, singular)``: the leg's share of the task-space force
    and mass matrix; ``coulomb`` is ``tanh(theta_dot / v_c)``.
    """
    lam = C[C_LAM, j]
    beta = C[C_BETA, j]
    gam = C[C_GAM, j]
    c_a = C[C_CA, j]
    ok, utx, uty, upx, upy, sa, k = _leg_frame(C, o, j, x, y)
    ca = utx * upx + uty * upy
    sa_ = sa if sa != 0.0 else 1.0
    s1 = upx * k
    s2 = upy * k
    wx = utx + upx
    wy = uty + upy
    h1 = -wx * k
    h2_ = -wy * k
    theta_dot = s1 * vx + s2 * vy
    alpha_dot = h1 * vx + h2_ * vy
    psi_dot = theta_dot + alpha_dot
    q = ca * alpha_dot * k / sa_
    pk = psi_dot * k
    theta_ddot_v = (-pk * upy - upx * q) * vx + (pk * upx - upy * q) * vy
    tk = theta_dot * k
    alpha_ddot_v = (tk * uty + pk * upy + wx * q) * vx + (-tk * utx - pk * upx + wy * q) * vy
    a11 = lam + 2.0 * beta * ca
    a12 = gam + beta * ca
    bs = beta * sa
    # applied minus velocity-dependent forces in the leg's joint space
    # (tau - Mbar Wdot Xdot - Cbar theta_dot), smoothed Coulomb friction
    ta = tau - C[C_BA, j] * theta_dot - C[o + 3, j] - (a11 * theta_ddot_v + a12 * alpha_ddot_v
                                                       - bs * alpha_dot * (theta_dot + psi_dot))
    ta_c = ta - c_a * coulomb
    ta = ta_c if c_a != 0.0 else ta
    tp = -C[C_BP, j] * alpha_dot - (a12 * theta_ddot_v + gam * alpha_ddot_v + bs * theta_dot * theta_dot)
    u1 = a11 * s1 + a12 * h1
    u2 = a12 * s1 + gam * h1
    return (s1 * ta + h1 * tp, s2 * ta + h2_ * tp, s1 * u1 + h1 * u2, s2 * u1 + h2_ * u2,
            s2 * (a11 * s2 + a12 * h2_) + h2_ * (a12 * s2 + gam * h2_), not ok, sa == 0.0)


# --- tanh: fdlibm's, as glibc compiles it, without branches -----------------------------------
# The operation sequence of glibc 2.36's tanh (sysdeps/ieee754/dbl-64/s_tanh.c, plain SSE2) over
# the expm1 it calls (s_expm1.c built with FMA: the x86-64 ifunc this libm picks where the CPU has
# FMA), read from that libm's machine code: which products are fused (fma) and which are not is
# what makes the bits equal.  Only the ranges tanh gives expm1 are written: 2|x| for 1 <= |x| < 22
# (k >= 2 in the reduction x = k ln2 + r) and -2|x| for |x| < 1 (k = 0, -1, -2, -3).  Every branch
# of the C code becomes a select, so a loop of _tanh vectorises; each lane's floats are the C
# code's.  fma, and the float/integer bit casts, are LLVM's where compiled; as Python (no JIT)
# an exactly rounded fma from fractions and struct casts.

if config.DISABLE_JIT:
    def _fma(a, b, c):
        """``a * b + c`` rounded once (exact rational arithmetic, then one rounding)."""
        if math.isfinite(a) and math.isfinite(b) and math.isfinite(c):
            return float(Fraction(a) * Fraction(b) + Fraction(c))
        return a * b + c

    def _f64_bits(x):
        return struct.unpack('<q', struct.pack('<d', x))[0]

    def _bits_f64(i):
        return struct.unpack('<d', struct.pack('<q', i))[0]
else:
    from llvmlite import ir as _ir

    @intrinsic
    def _fma(typingctx, a, b, c):
        """``a * b + c`` rounded once (llvm.fma: one instruction where the CPU has FMA)."""
        def codegen(context, builder, signature, args):
            d = _ir.DoubleType()
            fn = builder.module.declare_intrinsic('llvm.fma', [d], _ir.FunctionType(d, [d, d, d]))
            return builder.call(fn, args)
        return types.float64(types.float64, types.float64, types.float64), codegen

    @intrinsic
    def _f64_bits(typingctx, x):
        """The IEEE bits of a float64 as an int64."""
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], _ir.IntType(64))
        return types.int64(types.float64), codegen

    @intrinsic
    def _bits_f64(typingctx, i):
        """The float64 of IEEE bits given as an int64."""
        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], _ir.DoubleType())
        return types.float64(types.int64), codegen


def _from_high_word(hw: int) -> float:
    return struct.unpack('<d', struct.pack('<Q', hw << 32))[0]


_LN2_HI = 6.93147180369123816490e-01          # 0x3fe62e42 fee00000 (t ln2_hi exact for |t| < 2^11)
_LN2_LO = 1.90821492927058770002e-10          # 0x3dea39ef 35793c76
_INVLN2 = 1.44269504088896338700e+00          # 0x3ff71547 652b82fe
_Q1, _Q2, _Q3, _Q4, _Q5 = (-3.33333333333331316428e-02, 1.58730158725481460165e-03, -7.93650757867487942473e-05,
                           4.00821782732936239552e-06, -2.01099218183624371326e-07)   # expm1's R(r^2/2)
_HALF_LN2 = _from_high_word(0x3fd62e43)       # |r| > 0.5 ln2 (high word > 0x3fd62e42): reduce
_ONE_HALF_LN2 = _from_high_word(0x3ff0a2b2)   # |r| < 1.5 ln2: k = +-1
_TANH_TINY = 2.0 ** -55                       # tanh(x) = x (1 + x) below
_MAGIC = 6755399441055744.0                   # 1.5 2^52: an integral float + it = the integer in the low bits
_MAGIC_BITS = struct.unpack('<q', struct.pack('<d', _MAGIC))[0]


@_inline
def _tanh(v):
    """``tanh(v)`` with the C library's operations (above), branch-free."""
    a = abs(v)
    big = a >= 1.0
    finite = a < 22.0                          # False for nan and inf too
    x = (a + a) if big else a * -2.0           # expm1's argument
    x = x if (finite & (a >= _TANH_TINY)) else 2.0   # a harmless argument where it is not used
    ax = abs(x)
    # expm1: x = k ln2 + r, |r| <= 0.5 ln2 (t is k as a float)
    t = np.trunc(_INVLN2 * x + (0.5 if x >= 0.0 else -0.5))
    t = t if ax >= _ONE_HALF_LN2 else (1.0 if x >= 0.0 else -1.0)
    t = t if ax >= _HALF_LN2 else 0.0
    hi = _fma(-t, _LN2_HI, x)
    lo = t * _LN2_LO
    r = hi - lo
    c = (hi - r) - lo
    hfx = r * 0.5
    hxs = r * hfx
    R2 = _fma(hxs, _Q3, _Q2)
    R3 = _fma(hxs, _Q5, _Q4)
    h2 = hxs * hxs
    R1 = _fma(hxs, _Q1, 1.0)
    h4 = h2 * h2
    r1 = _fma(h4, R3, _fma(h2, R2, R1))
    tt = _fma(-r1, hfx, 3.0)
    e = ((r1 - tt) / _fma(-r, tt, 6.0)) * hxs
    em_0 = r - _fma(e, r, -hxs)                          # k = 0
    e2 = _fma(e - c, r, -c) - hxs
    em_m1 = _fma(0.5, r - e2, -0.5)                      # k = -1
    k = _f64_bits(t + _MAGIC) - _MAGIC_BITS
    p2 = _bits_f64((k + 1023) << 52)                     # 2^k (the C code adds k to the exponent)
    p2n = _bits_f64((1023 - k) << 52)                    # 2^-k
    em_far = (1.0 - (e2 - r)) * p2 - 1.0                 # k <= -2 or k > 56
    em_mid = ((1.0 - p2n) - (e2 - r)) * p2               # 2 <= k < 20
    em_top = ((r - (e2 + p2n)) + 1.0) * p2               # 20 <= k <= 56
    em = em_top if k >= 20 else em_mid
    em = em_far if ((k <= -2) | (k > 56)) else em
    em = em_m1 if k == -1 else em
    em = em_0 if k == 0 else em
    # tanh from expm1(+-2|v|)
    z = (1.0 - 2.0 / (em + 2.0)) if big else -em / (em + 2.0)
    z = z if finite else 1.0
    z = z if v >= 0.0 else -z
    z = v * (1.0 + v) if a < _TANH_TINY else z
    return v if v != v else z


@jit
def _coulomb_arguments(C, X, TH):
    """``TH[i, j] = theta_dot_i / v_c`` of every run at the states ``X`` (rows x, y, vx, vy)."""
    for j in range(X.shape[1]):
        x, y, vx, vy = X[0, j], X[1, j], X[2, j], X[3, j]
        TH[0, j] = _leg_rate(C, C_LEG, j, x, y, vx, vy)
        TH[1, j] = _leg_rate(C, C_LEG + 4, j, x, y, vx, vy)
        TH[2, j] = _leg_rate(C, C_LEG + 8, j, x, y, vx, vy)


@jit
def _tanh_rows(TH):
    """:func:`_tanh` in place, element by element (a vectorised pass)."""
    for i in range(TH.shape[0]):
        for j in range(TH.shape[1]):
            TH[i, j] = _tanh(TH[i, j])


@_inline
def _sum_legs(C, j, f0, g0, a0, b0, c0, u0, s0, f1, g1, a1, b1, c1, u1, s1, f2, g2, a2, b2, c2, u2, s2):
    """Eq. 28 from the three legs' terms (:func:`_leg_terms`, summed in order 1, 2, 3):
    ``(ax, ay, status)`` [m/s^2], the status (0 ok, UNREACHABLE, SINGULAR, as a float) the first
    problem leg by leg, as a loop over the legs that stops at it finds."""
    m = C[C_MEE, j]
    fx = ((0.0 + f0) + f1) + f2
    fy = ((0.0 + g0) + g1) + g2
    m11 = ((m + a0) + a1) + a2
    m12 = ((0.0 + b0) + b1) + b2
    m22 = ((m + c0) + c1) + c2
    det = m11 * m22 - m12 * m12
    det_ = det if det != 0.0 else 1.0
    no_vc = (C[C_CA, j] != 0.0) & (C[C_VC, j] == 0.0)
    st = 2.0 if (s2 | (det == 0.0)) else 0.0
    st = 1.0 if u2 else st
    st = 2.0 if s1 else st
    st = 1.0 if u1 else st
    st = 2.0 if (s0 | no_vc) else st
    st = 1.0 if u0 else st
    return (m22 * fx - m12 * fy) / det_, (m11 * fy - m12 * fx) / det_, st


@jit
def _accel_one(C, j, x, y, vx, vy, t0, t1, t2):
    """Eq. 28 of run ``j`` in one pass (the legs' rates, their tanh, their terms, the sum):
    ``(ax, ay, status)`` as :func:`accel_runs` gives them."""
    c0 = _tanh(_leg_rate(C, C_LEG, j, x, y, vx, vy))
    c1 = _tanh(_leg_rate(C, C_LEG + 4, j, x, y, vx, vy))
    c2 = _tanh(_leg_rate(C, C_LEG + 8, j, x, y, vx, vy))
    f0, g0, a0, b0, d0, u0, s0 = _leg_terms(C, C_LEG, j, x, y, vx, vy, t0, c0)
    f1, g1, a1, b1, d1, u1, s1 = _leg_terms(C, C_LEG + 4, j, x, y, vx, vy, t1, c1)
    f2, g2, a2, b2, d2, u2, s2 = _leg_terms(C, C_LEG + 8, j, x, y, vx, vy, t2, c2)
    return _sum_legs(C, j, f0, g0, a0, b0, d0, u0, s0, f1, g1, a1, b1, d1, u1, s1, f2, g2, a2, b2, d2, u2, s2)


@jit
def _accelerations(C, X, tau, TH, A):
    """Eq. 28 of every run (:func:`_sum_legs`) into ``A`` (3, n), with ``TH`` the legs' tanh."""
    for j in range(X.shape[1]):
        x, y, vx, vy = X[0, j], X[1, j], X[2, j], X[3, j]
        f0, g0, a0, b0, c0, u0, s0 = _leg_terms(C, C_LEG, j, x, y, vx, vy, tau[0, j], TH[0, j])
        f1, g1, a1, b1, c1, u1, s1 = _leg_terms(C, C_LEG + 4, j, x, y, vx, vy, tau[1, j], TH[1, j])
        f2, g2, a2, b2, c2, u2, s2 = _leg_terms(C, C_LEG + 8, j, x, y, vx, vy, tau[2, j], TH[2, j])
        ax, ay, st = _sum_legs(C, j, f0, g0, a0, b0, c0, u0, s0, f1, g1, a1, b1, c1, u1, s1,
                               f2, g2, a2, b2, c2, u2, s2)
        A[0, j] = ax
        A[1, j] = ay
        A[2, j] = st


@jit
def accel_runs(C, X, tau, TH, A):
    """End-effector acceleration of every run under active torques ``tau`` (3, n) [N m].

    Eq. 28 with the reflected rotor inertia, viscous and smoothed Coulomb friction and the load.
    ``X`` (>= 4, n): rows x, y [m], vx, vy [m/s]; ``TH`` (3, n) scratch; out ``A`` (3, n): rows
    ax, ay [m/s^2] and the status (0, :data:`UNREACHABLE`, :data:`SINGULAR`, as floats).
    """
    _coulomb_arguments(C, X, TH)
    _tanh_rows(TH)
    _accelerations(C, X, tau, TH, A)


@jit
def _stage(X, S, A, h):
    """``S = (x + h S_vx, y + h S_vy, vx + h ax, vy + h ay)``: the next RK4 stage's state, with
    ``S`` holding the previous stage's (its velocities) and ``A`` that stage's accelerations."""
    for j in range(X.shape[1]):
        nx = X[0, j] + h * S[2, j]
        ny = X[1, j] + h * S[3, j]
        nvx = X[2, j] + h * A[0, j]
        nvy = X[3, j] + h * A[1, j]
        S[0, j] = nx
        S[1, j] = ny
        S[2, j] = nvx
        S[3, j] = nvy


@_inline
def _rk4_sum(p, v, a1, a2, a3, a4, h, dt_s):
    """The classical RK4 sum of one coordinate: its new position and velocity from the four
    stages' accelerations (the stages' velocities ``v + h a1``, ``v + h a2``, ``v + dt a3``)."""
    k = dt_s / 6.0
    v2 = v + h * a1
    v3 = v + h * a2
    v4 = v + dt_s * a3
    return p + k * (v + 2.0 * v2 + 2.0 * v3 + v4), v + k * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


@jit
def _rk4_one(C, j, x, y, vx, vy, t0, t1, t2, dt_s):
    """One RK4 step of run ``j`` (:func:`_accel_one` four times): the new state and the first
    non-zero status (the state as it was then)."""
    a1x, a1y, s = _accel_one(C, j, x, y, vx, vy, t0, t1, t2)
    if s != 0.0:
        return x, y, vx, vy, s
    h = 0.5 * dt_s
    vx2, vy2 = vx + h * a1x, vy + h * a1y
    a2x, a2y, s = _accel_one(C, j, x + h * vx, y + h * vy, vx2, vy2, t0, t1, t2)
    if s != 0.0:
        return x, y, vx, vy, s
    vx3, vy3 = vx + h * a2x, vy + h * a2y
    a3x, a3y, s = _accel_one(C, j, x + h * vx2, y + h * vy2, vx3, vy3, t0, t1, t2)
    if s != 0.0:
        return x, y, vx, vy, s
    a4x, a4y, s = _accel_one(C, j, x + dt_s * vx3, y + dt_s * vy3, vx + dt_s * a3x, vy + dt_s * a3y, t0, t1, t2)
    if s != 0.0:
        return x, y, vx, vy, s
    nx, nvx = _rk4_sum(x, vx, a1x, a2x, a3x, a4x, h, dt_s)
    ny, nvy = _rk4_sum(y, vy, a1y, a2y, a3y, a4y, h, dt_s)
    return nx, ny, nvx, nvy, 0.0


@jit
def _rk4_combine(X, A1, A2, A3, A4, h, dt_s, st):
    """The RK4 sum (:func:`_rk4_sum`) into ``X`` where every stage's status is 0; ``st`` (n,)
    gets the first non-zero stage status (``X`` unchanged there)."""
    for j in range(X.shape[1]):
        x, y, vx, vy = X[0, j], X[1, j], X[2, j], X[3, j]
        nx, nvx = _rk4_sum(x, vx, A1[0, j], A2[0, j], A3[0, j], A4[0, j], h, dt_s)
        ny, nvy = _rk4_sum(y, vy, A1[1, j], A2[1, j], A3[1, j], A4[1, j], h, dt_s)
        s = A4[2, j]
        s = A3[2, j] if A3[2, j] != 0.0 else s
        s = A2[2, j] if A2[2, j] != 0.0 else s
        s = A1[2, j] if A1[2, j] != 0.0 else s
        good = s == 0.0
        X[0, j] = nx if good else x
        X[1, j] = ny if good else y
        X[2, j] = nvx if good else vx
        X[3, j] = nvy if good else vy
        st[j] = s


@jit
def rk4_runs(C, X, tau, dt_s, S, A1, A2, A3, A4, TH, st):
    """One classical Runge-Kutta step of ``dt_s`` of every run, torques held, in place.

    ``X`` (4, n) rows x, y, vx, vy; ``tau`` (3, n); workspace ``S`` (4, n) and ``A1``-``A4``,
    ``TH`` (3, n) (separate arrays: a slice of one would not be known contiguous, and its loops
    would not vectorise); out ``st`` (n,): the first non-zero status of the four evaluations
    (:func:`accel_runs`), and where it is not zero ``X`` is left as it was.
    """
    h = 0.5 * dt_s
    accel_runs(C, X, tau, TH, A1)
    for j in range(X.shape[1]):
        S[2, j] = X[2, j]
        S[3, j] = X[3, j]
    _stage(X, S, A1, h)
    accel_runs(C, S, tau, TH, A2)
    _stage(X, S, A2, h)
    accel_runs(C, S, tau, TH, A3)
    _stage(X, S, A3, dt_s)
    accel_runs(C, S, tau, TH, A4)
    _rk4_combine(X, A1, A2, A3, A4, h, dt_s, st)


@_inline
def _leg_geometry(C, o, j, x, y):
    """Leg at ``C[o:o+4, j]``: ``(ok, cos theta, sin theta, sin alpha, cos alpha)`` at ``(x, y)``
    (zeros where the leg cannot reach), the operations of kinematics.leg_geometry."""
    L = C[C_L, j]
    dx = x - C[o, j]
    dy = y - C[o + 1, j]
    xi2 = dx * dx + dy * dy
    h2 = L * L - 0.25 * xi2
    ok = not ((h2 <= 0.0) | (xi2 == 0.0))     # no short-circuit: the passes stay branch-free
    dist = math.sqrt(xi2 if ok else 1.0)
    s = C[o + 2, j] * math.sqrt(h2 if ok else 1.0) / dist
    px = 0.5 * dx - s * dy
    py = 0.5 * dy + s * dx
    utx = px / L
    uty = py / L
    upx = (dx - px) / L
    upy = (dy - py) / L
    sa = utx * upy - uty * upx
    ca = utx * upx + uty * upy
    return ok, utx if ok else 0.0, uty if ok else 0.0, sa if ok else 0.0, ca if ok else 0.0


@jit
def _geometry_leg(C, X, G, okl, leg):
    """Leg ``leg``'s rows of :func:`geometry_runs` (utx, uty, sin alpha, cos alpha) and
    ``okl[leg]`` (1.0 where it reaches): a pass a leg, five output rows, which the compiler
    vectorises (one pass writing all thirteen rows it leaves scalar: 3x slower)."""
    o = C_LEG + 4 * leg
    for j in range(X.shape[1]):
        k, ux, uy, sa, ca = _leg_geometry(C, o, j, X[0, j], X[1, j])
        G[2 * leg, j] = ux
        G[2 * leg + 1, j] = uy
        G[6 + leg, j] = sa
        G[9 + leg, j] = ca
        okl[leg, j] = 1.0 if k else 0.0


@jit
def geometry_runs(C, X, G, ok):
    """The leg geometry of every run at ``X`` (rows x, y): ``G`` (12, n) rows utx1, uty1, utx2,
    uty2, utx3, uty3, sa1, sa2, sa3, ca1, ca2, ca3 (a leg that cannot reach: zeros) and ``ok``
    (n,) 1.0 where all three legs reach, else 0.0."""
    okl = np.empty((3, X.shape[1]))
    _geometry_leg(C, X, G, okl, 0)
    _geometry_leg(C, X, G, okl, 1)
    _geometry_leg(C, X, G, okl, 2)
    for j in range(X.shape[1]):
        ok[j] = okl[0, j] * okl[1, j] * okl[2, j]


@jit
def _unwrap(th, u, v):
    """``atan2(v, u)`` moved by whole turns next to the continuous angle ``th`` (Plant's unwrap)."""
    a = math.atan2(v, u)
    d = th - a
    if d > _PI or d < -_PI:
        a += _TWO_PI * round(d / _TWO_PI)
    return a


VECTOR_MIN_RUNS = 8
"""From this many runs :func:`plant_runs` integrates in vectorised passes over the runs (four
runs an AVX2 instruction); fewer (the scalar plant: one) run by run, where the passes' extra
loops would cost more than they gain.  The same floats either way."""


@jit
def plant_runs(C, Z, tau, h, substeps, stop):
    """One control period of every run's plant with the (saturated) torques held, in place.

    ``substeps`` RK4 steps of ``h`` (:func:`rk4_runs`); then the mechanical stop: where the
    integration failed, the state is not finite, a leg cannot reach the new point or some
    ``|sin alpha_i|`` is under ``limits.min_abs_sin_alpha``, the end effector is held where it
    was, at rest, with the previous geometry.  ``Z`` (N_STATE, n): rows x, y, vx, vy, the three
    continuous active angles (unwrapped from the previous ones), the geometry (as
    :func:`geometry_runs`); ``tau`` (3, n) [N m]; out ``stop`` (n,) bool: the runs at a stop
    this tick.
    """
    n = Z.shape[1]
    X = np.empty((4, n))
    failed = np.zeros(n, dtype=np.bool_)
    if n < VECTOR_MIN_RUNS:
        # run by run, each RK4 in one pass (the same helpers as the vectorised passes)
        for j in range(n):
            x, y, vx, vy = Z[0, j], Z[1, j], Z[2, j], Z[3, j]
            for _ in range(substeps):
                x, y, vx, vy, s = _rk4_one(C, j, x, y, vx, vy, tau[0, j], tau[1, j], tau[2, j], h)
                if s != 0.0:
                    failed[j] = True
                    break
            X[0, j], X[1, j], X[2, j], X[3, j] = x, y, vx, vy
    else:
        S = np.empty((4, n))
        A1, A2, A3, A4, TH = np.empty((3, n)), np.empty((3, n)), np.empty((3, n)), np.empty((3, n)), np.empty((3, n))
        st = np.empty(n)
        for j in range(n):
            X[0, j], X[1, j], X[2, j], X[3, j] = Z[0, j], Z[1, j], Z[2, j], Z[3, j]
        for _ in range(substeps):
            rk4_runs(C, X, tau, h, S, A1, A2, A3, A4, TH, st)
            for j in range(n):
                failed[j] = failed[j] or st[j] != 0.0
    Gn = np.empty((12, n))
    ok = np.empty(n)
    geometry_runs(C, X, Gn, ok)
    _at_stop(C, X, failed, Gn, ok, stop)
    # the new state, or held at rest (a pass a row: vectorised)
    _take_where_moving(Z, S_X, X, 0, stop, False)
    _take_where_moving(Z, S_Y, X, 1, stop, False)
    _take_where_moving(Z, S_VX, X, 2, stop, True)
    _take_where_moving(Z, S_VY, X, 3, stop, True)
    for r in range(12):
        _take_where_moving(Z, S_G + r, Gn, r, stop, False)
    for j in range(n):
        Z[S_TH, j] = _unwrap(Z[S_TH, j], Z[S_G, j], Z[S_G + 1, j])
        Z[S_TH + 1, j] = _unwrap(Z[S_TH + 1, j], Z[S_G + 2, j], Z[S_G + 3, j])
        Z[S_TH + 2, j] = _unwrap(Z[S_TH + 2, j], Z[S_G + 4, j], Z[S_G + 5, j])


@jit
def _at_stop(C, X, failed, Gn, ok, stop):
    """``stop[j]``: run ``j`` is at a mechanical stop after its step (the integration failed,
    the new state is not finite, a leg cannot reach it, or some ``|sin alpha_i|`` is under
    ``limits.min_abs_sin_alpha``)."""
    for j in range(X.shape[1]):
        lim = C[C_MINSIN, j]
        stop[j] = (failed[j] | (not math.isfinite(X[0, j] + X[1, j] + X[2, j] + X[3, j])) | (ok[j] == 0.0)
                   | (abs(Gn[6, j]) < lim) | (abs(Gn[7, j]) < lim) | (abs(Gn[8, j]) < lim))


@jit
def _take_where_moving(Z, row, V, vrow, stop, zero_at_stop):
    """``Z[row] = V[vrow]`` where the run is not at a stop; at a stop 0.0 if ``zero_at_stop``
    (the velocities: at rest), else unchanged (position and geometry held)."""
    for j in range(Z.shape[1]):
        held = 0.0 if zero_at_stop else Z[row, j]
        Z[row, j] = held if stop[j] else V[vrow, j]


# --- one run: the same code with n = 1 -------------------------------------------------------

@jit
def accel(C, x, y, vx, vy, t0, t1, t2):
    """End-effector acceleration ``(ax, ay, status)`` [m/s^2] of one run with constants ``C``
    (N_CONSTANTS,), as :func:`accel_runs` computes it; ``(0.0, 0.0, status)`` when the status
    is not 0."""
    ax, ay, s = _accel_one(C.reshape((N_CONSTANTS, 1)), 0, x, y, vx, vy, t0, t1, t2)
    if s != 0.0:
        return 0.0, 0.0, int(s)
    return ax, ay, 0


@jit
def rk4(C, x, y, vx, vy, t0, t1, t2, dt_s):
    """One RK4 step of one run, as :func:`rk4_runs` computes it: the new state and the status
    (the state as it was where the status is not 0)."""
    nx, ny, nvx, nvy, s = _rk4_one(C.reshape((N_CONSTANTS, 1)), 0, x, y, vx, vy, t0, t1, t2, dt_s)
    return nx, ny, nvx, nvy, int(s)


@jit
def geometry(C, x, y):
    """The leg geometry at ``(x, y)`` (:func:`geometry_runs`, as
    :func:`pprobot_model.kinematics.leg_geometry` computes it): ``(status, g)`` with the 12
    floats of ``g`` in the rows' order; status :data:`UNREACHABLE` when a leg cannot reach."""
    C2 = C.reshape((N_CONSTANTS, 1))
    k1, ux1, uy1, sa1, ca1 = _leg_geometry(C2, C_LEG, 0, x, y)
    k2, ux2, uy2, sa2, ca2 = _leg_geometry(C2, C_LEG + 4, 0, x, y)
    k3, ux3, uy3, sa3, ca3 = _leg_geometry(C2, C_LEG + 8, 0, x, y)
    return (0 if (k1 and k2 and k3) else UNREACHABLE), (ux1, uy1, ux2, uy2, ux3, uy3, sa1, sa2, sa3, ca1, ca2, ca3)


@jit
def marker_cover(cover, dc, dr, edge, B, tmp):
    """The marker patch :class:`~pprobot_model.camera.MarkerRenderer` draws, into ``cover``
    (m, m), m = 2 n + 1, centred on pixel (n, n): ``clip(edge - sqrt(row^2 + col^2), 0, 1)`` with
    ``row = (i - n) + dr`` and ``col = (j - n) + dc`` [px] (the disc of radius ``edge - 0.5``
    with its one-pixel ramp; ``dr``, ``dc`` the pixel centre's offset from the marker's centre),
    the same operations as the renderer's numpy passes; then, when ``B`` (m, m) is not empty, the
    separable blur ``B @ cover @ B.T`` through ``tmp`` (m, m), summed in index order (numpy's
    matrix product sums in the BLAS's order: the floats may differ in the last bits; the
    images, rounded to grey levels, were the same in every frame compared, tests/model/test_camera.py).
    """
    m = cover.shape[0]
    n = (m - 1) // 2
    for i in range(m):
        row = float(i - n) + dr
        rr = row * row
        for j in range(m):
            col = float(j - n) + dc
            v = edge - math.sqrt(rr + col * col)
            cover[i, j] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
    if B.shape[0]:
        _product(B, cover, tmp)
        _product(tmp, B.T, cover)


@_inline
def _product(a, b, out):
    """``out = a @ b`` for square matrices, each element summed in index order."""
    m = a.shape[0]
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@jit
def compose_image(out, background, gain, cover, r0, r1, c0, c1, pr, pc, bank, off, noise_std):
    """The camera image :class:`~pprobot_model.camera.MarkerRenderer` composes, in one pass.

    ``out`` (h, w) uint8 gets, per pixel, ``background`` [grey levels] plus ``gain * cover[r -
    pr, c - pc]`` inside rows ``r0:r1`` and columns ``c0:c1`` (the visible part of the marker
    patch), plus ``float32(noise_std) * bank[off + r w + c]`` (a float32 product, as numpy forms
    a Python float times a float32 array; no noise when ``bank`` is empty), clipped to [0, 255]
    and rounded half to even: the same operations, in the same order, as the renderer's numpy
    passes (tests/model/test_camera.py compares them).
    """
    h, w = out.shape
    noisy = bank.size > 0
    ns = np.float32(noise_std)
    for r in range(h):
        inside = r0 <= r < r1
        for c in range(w):
            v = background
            if inside and c0 <= c < c1:
                v = v + gain * cover[r - pr, c - pc]
            if noisy:
                v = v + np.float64(ns * bank[off + r * w + c])
            if v < 0.0:
                v = 0.0
            elif v > 255.0:
                v = 255.0
            out[r, c] = np.uint8(np.rint(v))


@jit
def plant_tick(C, S, t0, t1, t2):
    """:func:`plant_runs` of one plant whose state ``S`` (N_STATE,) it updates in place, with
    the RK4 step and substeps of ``C``.  Returns ``(at_stop, x, y, vx, vy, th0, th1, th2)``.

    The scalar plant's entry point: one array instead of 19 floats makes the call from Python
    cheaper (numba's dispatch costs about 25 ns a scalar argument and much more for a tuple).
    """
    Z = S.reshape((N_STATE, 1))
    tau = np.empty((3, 1))
    tau[0, 0], tau[1, 0], tau[2, 0] = t0, t1, t2
    stop = np.empty(1, dtype=np.bool_)
    plant_runs(C.reshape((N_CONSTANTS, 1)), Z, tau, C[C_H], int(C[C_SUBSTEPS]), stop)
    return stop[0], S[0], S[1], S[2], S[3], S[4], S[5], S[6]


@jit
def step_runs(C, Z, tau, h, substeps):
    """:func:`plant_runs` for every run of an ensemble, in place: ``C`` (N_CONSTANTS, N), ``Z`` (N_STATE, N), ``tau`` (3, N) saturated torques; returns the
    (N,) bool of the runs at a mechanical stop this tick."""
    n = Z.shape[1]
    stop = np.zeros(n, dtype=np.bool_)
    plant_runs(C, Z, tau, h, substeps, stop)
    return stop


# --- the ensemble's tick: encoders, velocity, the law, the actuator limits, the plant ----------
# In this file, with the plant it calls: numba's cache is keyed on the hash of the file that
# defines a function, not on the files of the functions it calls, so a change of the plant
# above must invalidate the cached ensemble tick too.
#
# _tick steps every active run of pprobot_model.ensemble.run_ensemble one 0.5 ms tick (called by
# ensemble_ticks, below, after the tick's sensor events; by tick_runs with them held): the quantised incremental encoders and
# their backward-difference velocity (optional low-pass), the run's law (eq. 44 with its
# saturation f, integral clamp and torque clip, or the joint PID of pprobot_model.joint_law), zero
# torque while the run has no S or no vision sample yet (or, joint PID, no reachable set-point),
# the actuator limits; then plant_runs for every run.  Each run's arithmetic is the scalar
# VelocityEstimator's, VisualPID's, JointPID's and Dynamics.saturate's, operation for operation.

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
              Z, last_q, theta_dot, z, zj, C, h, substeps,
              tau_out, seen_out, peak, stops, tail, in_tail, X_log, k0, ticks, stop_early):
    """``ticks`` ticks of every active run with the same sensor inputs (S, the vision sample:
    :func:`_tick` each), in place; returns ``(ticks done, the (n,) bool of runs at a
    stop on the last)``.  ``X_log`` (n_ticks, 2, N): row ``k0 + t`` gets tick ``t``'s positions
    (:func:`_tick`'s ``X_row``); ``first`` applies to the first tick; with ``stop_early`` it
    returns after the first tick where a run is at a stop.
    """
    stop = np.zeros(Z.shape[1], dtype=np.bool_)
    for t in range(ticks):
        stop = _tick(first and t == 0, T, K, inc_quantum, tau_max, ids, xr, thr, sp_ok, S_ok, latest, Sp, STp,
                     Z, last_q, theta_dot, z, zj, C, h, substeps, tau_out, seen_out, peak, stops, tail, in_tail,
                     X_log[k0 + t])
        if stop_early and stop.any():
            return t + 1, stop
    return ticks, stop


@jit
def _tick(first, T, K, inc_quantum, tau_max, ids, xr, thr, sp_ok, S_ok, latest, Sp, STp,
          Z, last_q, theta_dot, z, zj, C, h, substeps,
          tau_out, seen_out, peak, stops, tail, in_tail, X_row):
    """One tick of every active run, in place; returns the (n,) bool of runs at a stop.

    ``first``: tick 0 (the velocity is zero, the first sample only stored).  ``K`` (N_LAW, n)
    law constants, ``inc_quantum``/``tau_max`` (n,) encoder count [rad] and actuator limit
    [N m]; ``ids`` (n,) each active run's column in ``xr`` (2, N) set-points [px], ``thr``
    (3, N) joint set-points [rad] and ``sp_ok`` (N,); ``S_ok`` (n,), ``latest`` (2, n) the
    vision sample in use [px], ``Sp`` (2, 3, n) and ``STp`` (3, 2, n) the pseudo-inverses;
    state updated: the plants' ``Z`` (N_STATE, n) (:func:`plant_runs`; its active angles are
    read first, the true continuous angles before the step, for the encoders), ``last_q``,
    ``theta_dot`` (3, n), ``z`` (2, n), ``zj`` (3, n); ``C`` (N_CONSTANTS, n).  Out:
    ``tau_out`` (3, n) the torques applied (saturated), ``seen_out`` (n,) whether the run had S
    and a vision sample; accumulated: ``peak`` (3, n) the largest |torque| applied, ``stops``
    (n,) the ticks at a stop, ``tail`` (3, n) the sum of the torques applied while ``in_tail``;
    ``X_row`` (2, N) gets the new position of run ``ids[j]`` in column ``ids[j]``.
    """
    n = Z.shape[1]
    for j in range(n):
        q = inc_quantum[j]
        # incremental encoders, backward difference (VelocityEstimator.update)
        q0 = q * round(Z[S_TH, j] / q)
        q1 = q * round(Z[S_TH + 1, j] / q)
        q2 = q * round(Z[S_TH + 2, j] / q)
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
    # the plant, every run at once
    stop = np.zeros(n, dtype=np.bool_)
    plant_runs(C, Z, tau_out, h, substeps, stop)
    for j in range(n):
        if stop[j]:
            stops[j] += 1
        if in_tail:
            tail[0, j] += tau_out[0, j]
            tail[1, j] += tau_out[1, j]
            tail[2, j] += tau_out[2, j]
        i = ids[j]
        X_row[0, i] = Z[S_X, j]
        X_row[1, i] = Z[S_Y, j]
    return stop


# --- the ensemble's sensor events, compiled: absolute samples (S), exposures, deliveries -------
# ensemble_ticks is run_ensemble's tick: on the ticks that have them, first the absolute encoders
# and S rebuilt from them (every abs_every ticks), then the exposure (every vision_every) and the
# delivery of the one exposed vision_delay ticks earlier, then _tick.  Run by run the arithmetic
# is that of the scalar experiment (Plant.absolute_sample, PseudoInverses, camera.project_xy,
# the tracker's noise draws as run_ensemble hands them over), with math's sin, cos and atan2:
# the C library's, as the scalar experiment's.  A run flagged on a tick (FLAG_*) ends the call
# after that tick, so that run_ensemble retires it.

FLAG_STOP, FLAG_SINGULAR, FLAG_DIVERGED, FLAG_NON_FINITE = 1, 2, 3, 4
"""Codes of :func:`ensemble_ticks`' flags (0: none): mechanical_stop, singular_jacobian,
diverged, non_finite (run_ensemble's FLAG_REASONS)."""

(E_ABS_EVERY, E_VISION_EVERY, E_VISION_DELAY, E_TAIL_FROM, E_FLAG_STOP, E_FLAG_SINGULAR) = range(6)
N_EVENTS = 6


@jit
def _np_min(a, b):
    """``np.minimum(a, b)``: the smaller, NaN where either is NaN."""
    return a if (a <= b or a != a) else b


@jit
def _abs_angle(a, quantum):
    """An absolute encoder's reading of the angle ``a`` [rad]: quantised to ``quantum`` [rad],
    wrapped to (-pi, pi] as the plant's absolute encoders do (fmod, then shift)."""
    w = np.fmod(quantum * np.rint(a / quantum) + _PI, _TWO_PI)
    if w <= 0.0:
        w = w + _TWO_PI
    return w - _PI


@jit
def _absolute_sample(Z, abs_quantum, Lc, min_cond, S_ok, Sp, STp, min_sin, faults):
    """Every run's absolute sample: ``min_sin`` (the smallest |sin alpha_i| so far), S from the
    quantised, wrapped active and passive angles, its conditioning and pseudo-inverses
    (``Sp`` (2, 3, n), ``STp`` (3, 2, n)), ``S_ok`` and the ``faults`` count of a bad S."""
    for j in range(Z.shape[1]):
        al0 = math.atan2(Z[S_G + 6, j], Z[S_G + 9, j])
        al1 = math.atan2(Z[S_G + 7, j], Z[S_G + 10, j])
        al2 = math.atan2(Z[S_G + 8, j], Z[S_G + 11, j])
        m = _np_min(_np_min(abs(math.sin(al0)), abs(math.sin(al1))), abs(math.sin(al2)))
        min_sin[j] = _np_min(min_sin[j], m)
        q = abs_quantum[j]
        pa0, pa1, pa2 = _abs_angle(al0, q), _abs_angle(al1, q), _abs_angle(al2, q)
        p0 = _abs_angle(Z[S_TH, j], q) + pa0
        p1 = _abs_angle(Z[S_TH + 1, j], q) + pa1
        p2 = _abs_angle(Z[S_TH + 2, j], q) + pa2
        s0, s1, s2 = math.sin(pa0), math.sin(pa1), math.sin(pa2)
        nonsingular = (abs(s0) >= 1e-12) and (abs(s1) >= 1e-12) and (abs(s2) >= 1e-12)
        d0, d1, d2 = Lc[0, j] * s0, Lc[1, j] * s1, Lc[2, j] * s2
        k0 = 1.0 / (d0 if d0 != 0.0 else 1.0)      # (a zero divisor: not nonsingular, unused)
        k1 = 1.0 / (d1 if d1 != 0.0 else 1.0)
        k2 = 1.0 / (d2 if d2 != 0.0 else 1.0)
        a0, a1, a2 = math.cos(p0) * k0, math.cos(p1) * k1, math.cos(p2) * k2
        b0, b1, b2 = math.sin(p0) * k0, math.sin(p1) * k1, math.sin(p2) * k2
        g11 = a0 * a0 + a1 * a1 + a2 * a2
        g12 = a0 * b0 + a1 * b1 + a2 * b2
        g22 = b0 * b0 + b1 * b1 + b2 * b2
        half_tr = 0.5 * (g11 + g22)
        d = half_tr * half_tr - (g11 * g22 - g12 * g12)
        disc = math.sqrt(d if not (d < 0.0) else 0.0)
        lmax, lmin = half_tr + disc, half_tr - disc
        cond = math.sqrt((lmin if not (lmin < 0.0) else 0.0) / lmax) if lmax > 0.0 else 0.0
        ok = nonsingular and cond >= min_cond[j]
        det = g11 * g22 - g12 * g12
        det_ = det if det != 0.0 else 1.0          # (zero: cond is 0, not ok, unused)
        i11, i12, i22 = g22 / det_, -g12 / det_, g11 / det_
        c10, c11, c12 = a0 * i11 + b0 * i12, a1 * i11 + b1 * i12, a2 * i11 + b2 * i12
        c20, c21, c22 = a0 * i12 + b0 * i22, a1 * i12 + b1 * i22, a2 * i12 + b2 * i22
        Sp[0, 0, j], Sp[0, 1, j], Sp[0, 2, j] = c10, c11, c12
        Sp[1, 0, j], Sp[1, 1, j], Sp[1, 2, j] = c20, c21, c22
        STp[0, 0, j], STp[1, 0, j], STp[2, 0, j] = c10, c11, c12
        STp[0, 1, j], STp[1, 1, j], STp[2, 1, j] = c20, c21, c22
        S_ok[j] = ok
        if not ok:
            faults[j] += 1


@jit
def _exposure(Z, camera, ids, xr, noise, draws, meas_log, je, max_error_px, deliver_now, latest, flag):
    """Every run's exposure ``je``: the true image position (eq. 30, camera.project_xy), its
    error against the set-point (``flag``: FLAG_NON_FINITE, FLAG_DIVERGED above
    ``max_error_px``), the measurement with the run's noise draw into ``meas_log[je]``; with
    ``deliver_now`` (no delay) it is the sample in use at once."""
    for j in range(Z.shape[1]):
        i = ids[j]
        dx = Z[S_X, j] - camera[3, j]
        dy = Z[S_Y, j] - camera[4, j]
        kk, c, s = camera[0, j], camera[1, j], camera[2, j]
        u = kk * (c * dx - s * dy) + camera[5, j]
        v = kk * (s * dx + c * dy) + camera[6, j]
        e = math.hypot(xr[0, i] - u, xr[1, i] - v)
        if not math.isfinite(e):
            flag[j] = FLAG_NON_FINITE
        elif e > max_error_px:
            flag[j] = FLAG_DIVERGED
        if noise[j] > 0.0:
            u = u + draws[je, 0, j]
            v = v + draws[je, 1, j]
        meas_log[je, 0, i] = u
        meas_log[je, 1, i] = v
        if deliver_now:
            latest[0, j] = u
            latest[1, j] = v


@jit
def ensemble_ticks(ev, k0, ticks, max_error_px, T, K, inc_quantum, tau_max, ids, xr, thr, sp_ok,
                   S_ok, latest, Sp, STp, Z, last_q, theta_dot, z, zj, C, h, substeps,
                   tau_out, seen_out, peak, stops, tail, X_log,
                   abs_quantum, Lc, min_cond, min_sin, faults, camera, noise, draws, meas_log, flag):
    """Ticks ``k0 .. k0 + ticks - 1`` of every active run with their sensor events, in place;
    returns the ticks done: all of them, or up to the first tick that flags a run (``flag`` (n,)
    gets its FLAG_* code; 0 elsewhere).

    ``ev`` (N_EVENTS,) int64: the schedule (E_*: absolute samples, exposures and their delay in
    ticks, the first tick of the torque tail) and whether a stop and a singular S flag a run.
    Per tick: the absolute sample (:func:`_absolute_sample`), the exposure (:func:`_exposure`)
    and delivery (``latest`` from ``meas_log``), then :func:`_tick` (the law and the plant);
    then the flags of that tick in run_ensemble's order (non_finite, diverged, mechanical_stop,
    singular_jacobian: the first that applies).  The other arguments are :func:`tick_runs`',
    the absolute encoders' counts ``abs_quantum`` (n,) [rad], the believed proximal links ``Lc``
    (3, n) [m], ``min_cond`` (n,), the accumulated ``min_sin`` and ``faults`` (n,), ``camera``
    (7, n) camera_terms, ``noise`` (n,) [px] and ``draws`` (exposures, 2, n) the noise of every
    exposure [px], ``meas_log`` (exposures, 2, N) the measurements by original run.
    """
    n = Z.shape[1]
    abs_every, vis_every, vis_delay = ev[E_ABS_EVERY], ev[E_VISION_EVERY], ev[E_VISION_DELAY]
    for j in range(n):
        flag[j] = 0
    for t in range(ticks):
        k = k0 + t
        at_abs = k % abs_every == 0
        if at_abs:
            _absolute_sample(Z, abs_quantum, Lc, min_cond, S_ok, Sp, STp, min_sin, faults)
        if k % vis_every == 0:
            _exposure(Z, camera, ids, xr, noise, draws, meas_log, k // vis_every, max_error_px,
                      vis_delay == 0, latest, flag)
        if vis_delay > 0 and k >= vis_delay and (k - vis_delay) % vis_every == 0:
            jd = (k - vis_delay) // vis_every
            for j in range(n):
                latest[0, j] = meas_log[jd, 0, ids[j]]
                latest[1, j] = meas_log[jd, 1, ids[j]]
        stop = _tick(k == 0, T, K, inc_quantum, tau_max, ids, xr, thr, sp_ok, S_ok, latest, Sp, STp,
                     Z, last_q, theta_dot, z, zj, C, h, substeps, tau_out, seen_out, peak, stops, tail,
                     k >= ev[E_TAIL_FROM], X_log[k])
        any_flag = False
        for j in range(n):
            if flag[j] == 0 and ev[E_FLAG_STOP] != 0 and stop[j]:
                flag[j] = FLAG_STOP
            if flag[j] == 0 and ev[E_FLAG_SINGULAR] != 0 and at_abs and not S_ok[j]:
                flag[j] = FLAG_SINGULAR
            any_flag = any_flag or flag[j] != 0
        if any_flag:
            return t + 1
    return ticks
