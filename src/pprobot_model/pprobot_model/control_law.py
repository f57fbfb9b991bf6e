"""The visual PID law of eq. 42-44 and the saturating functions of Definition 1.

    tau_a = (S^T)^+ [ K_P Y + K_I ∫ f(Y) dt - K_D Xdot ],   Y = R(beta)^T (Xi* - Xi),
    Xdot = S^+ theta_dot,   (S^T)^+ = S (S^T S)^-1,   S^+ = (S^T S)^-1 S^T.

Only image positions [px], the absolute joint angles (for S) and the active joint velocities
enter: no forward kinematics, no camera calibration (``eta``, ``h``, ``O`` are not used; the
camera rotation ``beta`` is).  Units: ``K_P`` [N/px], ``K_I`` [N/(px s)], ``K_D`` [N s/m], so
``u`` is a force [N] and ``tau_a`` a torque [N m].

The Gram matrix ``S^T S`` is 2x2 and symmetric; its conditioning is checked before it is solved,
so a near-singular S raises :class:`~pprobot_model.kinematics.SingularityError` instead of
producing huge torques.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from .belief import BELIEF_DEFAULTS, BELIEF_OWN_PARAMS, BELIEF_RIG_PARAMS, Belief
from .joint_law import JOINT_DEFAULTS, JOINT_PARAMS
from .kinematics import SingularityError
from .params import ParamSpec, check_owned_groups, validate_params

__all__ = ['SATURATIONS', 'saturation', 'class_f_margin', 'ControllerConfig', 'CONTROLLER_PARAMS',
           'CONTROLLER_DEFAULTS', 'CONTROLLER_GROUPS', 'CONTROLLER_NODE', 'VisualPID', 'VelocityEstimator', 'jacobian_from_angles',
           'gram_conditioning', 'PseudoInverses', 'pinv_transpose_apply', 'pinv_apply', 'rotated_error']

CONTROLLER_NODE = 'controller'


# --- saturating functions (Definition 1) --------------------------------------------------------
def _tanh(x: float, eps: float) -> float:
    return eps * math.tanh(x / eps)


def _atan(x: float, eps: float) -> float:
    return (2.0 * eps / math.pi) * math.atan(0.5 * math.pi * x / eps)


SATURATIONS: dict[str, Callable[[float, float], float]] = {'tanh': _tanh, 'atan': _atan}
"""Scalar saturating functions ``f(x, eps)``: ``eps tanh(x/eps)`` is in F(tanh 1, eps);
``(2 eps/pi) atan(pi x / (2 eps))`` is in F(0.639, eps)."""


def saturation(name: str) -> Callable[[float, float], float]:
    """The scalar function ``f(x, eps)`` registered under ``name``."""
    try:
        return SATURATIONS[name]
    except KeyError:
        raise ValueError(f'unknown saturating function {name!r}; known: {sorted(SATURATIONS)}') from None


def class_f_margin(f: Callable[[float], float], eps: float, span: float = 20.0, n: int = 40001) -> float:
    """Largest ``m`` in (0, 1] for which a scalar ``f`` is in F(m, eps) on a sampled grid, or 0.

    Checks Definition 1 numerically on ``n`` points of [-span*eps, span*eps]: f increasing with
    ``0 <= f' <= 1``, ``m|x| <= |f(x)| <= |x|`` for ``|x| < eps`` and ``m eps <= |f(x)| <= eps``
    otherwise.  Returns 0 when a bound without ``m`` fails (not in the class for any m).
    """
    x = np.linspace(-span * eps, span * eps, n)
    fx = np.array([f(v) for v in x])
    if not np.all(np.isfinite(fx)):
        return 0.0
    slope = np.diff(fx) / np.diff(x)
    tol = 1e-9
    if np.any(slope < -tol) or np.any(slope > 1.0 + 1e-6):
        return 0.0
    inner = np.abs(x) < eps
    ax, af = np.abs(x), np.abs(fx)
    if np.any(af[inner] > ax[inner] + tol) or np.any(af[~inner] > eps + tol):
        return 0.0
    nz = inner & (ax > 0)
    m_inner = float(np.min(af[nz] / ax[nz])) if np.any(nz) else 1.0
    m_outer = float(np.min(af[~inner]) / eps) if np.any(~inner) else 1.0
    return max(0.0, min(1.0, m_inner, m_outer))


# --- configuration ------------------------------------------------------------------------------
_P = ParamSpec
CONTROLLER_PARAMS: tuple[ParamSpec, ...] = (
    _P('gains.kp', 'float[]', 'proportional gain K_P diagonal [N/px]', 0.0, None, True, length=2),
    _P('gains.ki', 'float[]', 'integral gain K_I diagonal, 0 disables the integral [N/(px s)]', 0.0, length=2),
    _P('gains.kd', 'float[]', 'derivative gain K_D diagonal [N s/m]', 0.0, None, True, length=2),
    _P('saturation.function', 'str', 'saturating function f of the integral, class F(m, eps) [-]',
       choices=tuple(SATURATIONS)),
    _P('saturation.epsilon_px', 'float', 'saturation level eps of f [px]', 0.0, None, True),
    _P('camera.rotation_rad', 'float', 'believed camera rotation beta about its optical axis [rad]', -math.pi, math.pi),
    _P('geometry.link_length_m', 'float', 'believed link length L, forms S from the joint angles [m]', 0.0, None, True),
    _P('limits.integral_clamp_px_s', 'float', 'bound on each component of the integral of f(Y), 0 = none [px s]', 0.0),
    _P('limits.torque_limit_nm', 'float', 'clip of each commanded torque [N m]', 0.0, None, True),
    _P('limits.min_jacobian_conditioning', 'float', 'smallest sigma_min/sigma_max of S accepted [-]', 0.0, 1.0, True, True),
    _P('velocity.filter_cutoff_hz', 'float', 'first-order low-pass on the joint velocities, 0 = none [Hz]', 0.0),
) + JOINT_PARAMS + tuple(s for s in BELIEF_RIG_PARAMS
                         if s.name not in ('camera.rotation_rad', 'geometry.link_length_m')) + BELIEF_OWN_PARAMS
"""The controller's parameters: the visual PID's gains and limits, the law choice and the joint
PID's gains (:data:`~pprobot_model.joint_law.JOINT_PARAMS`), and its belief of the rig: the rig
names it reads from its merged parameters (:data:`~pprobot_model.belief.BELIEF_RIG_NAMES`: the
``/**`` section unless its own section overrides them) and its per-leg corrections
(:data:`~pprobot_model.belief.BELIEF_OWN_PARAMS`)."""

CONTROLLER_DEFAULTS: dict[str, object] = {**JOINT_DEFAULTS, **BELIEF_DEFAULTS}
"""Values of the parameters the files may omit (the law choice, the joint PID's gains, the
per-leg corrections of the belief); the visual PID's and the believed rig names have none."""

CONTROLLER_GROUPS = ('gains', 'saturation', 'velocity', 'joint_gains', 'belief')
"""Groups the controller owns: an unknown name in one is a misspelling, refused."""


@dataclass(frozen=True)
class ControllerConfig:
    """Validated law, gains, saturation, limits and belief of the controller (one place).

    The visual PID's gains and limits (eq. 43-44), the law choice and the joint PID's gains and
    integral clamp (:mod:`pprobot_model.joint_law`), and the controller's belief of the rig:
    ``rotation_rad`` and ``link_length_m`` (beta and L, all eq. 44 uses), the other believed rig
    names and the per-leg corrections.  ``belief`` is the :class:`~pprobot_model.belief.Belief`
    they make, built once at construction.
    """

    kp: tuple[float, float]
    ki: tuple[float, float]
    kd: tuple[float, float]
    saturation: str
    epsilon_px: float
    rotation_rad: float
    link_length_m: float
    integral_clamp_px_s: float
    torque_limit_nm: float
    min_jacobian_conditioning: float
    filter_cutoff_hz: float
    base_side_m: float
    working_mode: tuple
    scale_px_per_m: float
    optical_axis_m: tuple
    image_centre_px: tuple
    law: str = JOINT_DEFAULTS['law']
    joint_kp: tuple = JOINT_DEFAULTS['joint_gains.kp']
    joint_ki: tuple = JOINT_DEFAULTS['joint_gains.ki']
    joint_kd: tuple = JOINT_DEFAULTS['joint_gains.kd']
    joint_integral_clamp_rad_s: float = JOINT_DEFAULTS['limits.joint_integral_clamp_rad_s']
    proximal_length_offset_m: tuple = BELIEF_DEFAULTS['belief.proximal_length_offset_m']
    distal_length_offset_m: tuple = BELIEF_DEFAULTS['belief.distal_length_offset_m']
    base_offset_m: tuple = BELIEF_DEFAULTS['belief.base_offset_m']

    _FIELDS = {
        'gains.kp': 'kp', 'gains.ki': 'ki', 'gains.kd': 'kd', 'saturation.function': 'saturation',
        'saturation.epsilon_px': 'epsilon_px', 'camera.rotation_rad': 'rotation_rad',
        'geometry.link_length_m': 'link_length_m', 'limits.integral_clamp_px_s': 'integral_clamp_px_s',
        'limits.torque_limit_nm': 'torque_limit_nm',
        'limits.min_jacobian_conditioning': 'min_jacobian_conditioning',
        'velocity.filter_cutoff_hz': 'filter_cutoff_hz', 'law': 'law',
        'joint_gains.kp': 'joint_kp', 'joint_gains.ki': 'joint_ki', 'joint_gains.kd': 'joint_kd',
        'limits.joint_integral_clamp_rad_s': 'joint_integral_clamp_rad_s',
        'geometry.base_side_m': 'base_side_m', 'geometry.working_mode': 'working_mode',
        'camera.scale_px_per_m': 'scale_px_per_m', 'camera.optical_axis_m': 'optical_axis_m',
        'camera.image_centre_px': 'image_centre_px',
        'belief.proximal_length_offset_m': 'proximal_length_offset_m',
        'belief.distal_length_offset_m': 'distal_length_offset_m', 'belief.base_offset_m': 'base_offset_m',
    }

    def __post_init__(self):
        values = {k: getattr(self, f) for k, f in self._FIELDS.items()}
        object.__setattr__(self, 'belief', Belief.from_values(values))

    @classmethod
    def from_params(cls, params: Mapping[str, object]) -> 'ControllerConfig':
        """Build from flat parameters (validated by :data:`CONTROLLER_PARAMS`).

        Unknown names in the controller's own groups (:data:`CONTROLLER_GROUPS`) are refused as
        misspellings; the names of :data:`CONTROLLER_DEFAULTS` may be omitted.  Other names
        are ignored.

        Raises
        ------
        ParameterError
            Naming the first missing or bad parameter.
        """
        check_owned_groups(params, CONTROLLER_PARAMS, CONTROLLER_GROUPS)
        merged = dict(CONTROLLER_DEFAULTS)
        merged.update({k: v for k, v in params.items() if k in cls._FIELDS})
        values = validate_params(CONTROLLER_PARAMS, merged)
        cfg = cls(**{cls._FIELDS[k]: v for k, v in values.items()})
        cfg.validate()
        return cfg

    def to_params(self) -> dict[str, object]:
        return {k: getattr(self, f) for k, f in self._FIELDS.items()}

    def validate(self) -> None:
        """Re-check invariants (for configurations built directly)."""
        for name, value in self.to_params().items():
            spec = next(s for s in CONTROLLER_PARAMS if s.name == name)
            spec.validate(list(value) if isinstance(value, tuple) else value)

    def replace(self, **changes) -> 'ControllerConfig':
        params = self.to_params()
        params.update({k.replace('__', '.'): v for k, v in changes.items()})
        return ControllerConfig.from_params(params)


# --- the law -----------------------------------------------------------------------------------
def jacobian_from_angles(L, theta: Sequence[float], alpha: Sequence[float]) -> tuple:
    """Rows of S (eq. 11) from absolute joint angles [rad]: ``((S11, S12), (S21, S22), (S31, S32))``.

    ``L`` is the proximal link length [m], one for every leg or one per leg (3,): row i is
    ``(cos psi_i, sin psi_i) / (a_i sin alpha_i)``, which involves only the proximal link a_i.
    Raises SingularityError when some ``sin alpha_i`` is zero.
    """
    lengths = (L, L, L) if isinstance(L, (int, float)) else L
    rows = []
    for t, a, La in zip(theta, alpha, lengths):
        s = math.sin(a)
        if abs(s) < 1e-12:          # also catches subnormal angles, where L * s underflows
            raise SingularityError(f'sin(alpha) = {s:.3g} (alpha = {a!r}): S is undefined')
        p = t + a
        k = 1.0 / (La * s)
        rows.append((math.cos(p) * k, math.sin(p) * k))
    return tuple(rows)


def _gram(S):
    g11 = g12 = g22 = 0.0
    for a, b in S:
        g11 += a * a
        g12 += a * b
        g22 += b * b
    return g11, g12, g22


def gram_conditioning(S) -> float:
    """``sigma_min(S) / sigma_max(S)`` in [0, 1] from the 2x2 Gram matrix ``S^T S``."""
    g11, g12, g22 = _gram(S)
    half_tr = 0.5 * (g11 + g22)
    disc = math.sqrt(max(half_tr * half_tr - (g11 * g22 - g12 * g12), 0.0))
    lmax, lmin = half_tr + disc, half_tr - disc
    if not lmax > 0.0:
        return 0.0
    return math.sqrt(max(lmin, 0.0) / lmax)


class PseudoInverses:
    """``S^+`` (2x3) and ``(S^T)^+`` (3x2) of one S, formed once per absolute-encoder sample.

    The conditioning ``sigma_min/sigma_max`` of S is checked first: below ``min_cond`` the
    constructor raises SingularityError instead of inverting a near-singular ``S^T S``.
    """

    __slots__ = ('S', 'conditioning', 'S_pinv', 'ST_pinv')

    def __init__(self, S, min_cond: float = 1e-6):
        S = tuple((float(a), float(b)) for a, b in S)
        cond = gram_conditioning(S)
        if not cond >= min_cond:
            raise SingularityError(f'S is near-singular: sigma_min/sigma_max = {cond:.3g} < {min_cond:g}')
        g11, g12, g22 = _gram(S)
        det = g11 * g22 - g12 * g12
        i11, i12, i22 = g22 / det, -g12 / det, g11 / det          # (S^T S)^-1
        self.S = S
        self.conditioning = cond
        # (S^T)^+ = S (S^T S)^-1, rows i: (a i11 + b i12, a i12 + b i22)
        self.ST_pinv = tuple((a * i11 + b * i12, a * i12 + b * i22) for a, b in S)
        # S^+ = (S^T S)^-1 S^T = ((S^T)^+)^T
        self.S_pinv = (tuple(r[0] for r in self.ST_pinv), tuple(r[1] for r in self.ST_pinv))

    def velocity(self, theta_dot) -> tuple[float, float]:
        """``Xdot = S^+ theta_dot`` [m/s] for joint rates ``theta_dot`` (3,) [rad/s]."""
        r1, r2 = self.S_pinv
        q1, q2, q3 = theta_dot
        return r1[0] * q1 + r1[1] * q2 + r1[2] * q3, r2[0] * q1 + r2[1] * q2 + r2[2] * q3

    def torques(self, u) -> tuple[float, float, float]:
        """``tau_a = (S^T)^+ u`` [N m] for a task-space force ``u`` (2,) [N]."""
        u1, u2 = u
        (a1, b1), (a2, b2), (a3, b3) = self.ST_pinv
        return a1 * u1 + b1 * u2, a2 * u1 + b2 * u2, a3 * u1 + b3 * u2


def pinv_transpose_apply(S, u, min_cond: float = 1e-6) -> tuple[float, float, float]:
    """``(S^T)^+ u = S (S^T S)^-1 u`` (3,) for a force ``u`` (2,) [N] -> torques [N m]."""
    return PseudoInverses(S, min_cond).torques(u)


def pinv_apply(S, theta_dot, min_cond: float = 1e-6) -> tuple[float, float]:
    """``S^+ theta_dot = (S^T S)^-1 S^T theta_dot`` (2,): end-effector velocity [m/s] of joint rates [rad/s]."""
    return PseudoInverses(S, min_cond).velocity(theta_dot)


def rotated_error(reference_px, measured_px, rotation_rad: float) -> tuple[float, float]:
    """``Y = R(beta)^T (Xi* - Xi)`` [px] (eq. 35 and the definition after eq. 44)."""
    ex, ey = reference_px[0] - measured_px[0], reference_px[1] - measured_px[1]
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    return c * ex + s * ey, -s * ex + c * ey


class VelocityEstimator:
    """Active joint velocities from incremental encoder positions: backward difference + low-pass.

    ``update(theta, dt_s)`` returns ``theta_dot`` (3,) [rad/s]; the first call returns zeros.  The
    difference is wrapped to (-pi, pi] so an encoder reading that wraps does not spike.  With
    ``cutoff_hz > 0`` a first-order low-pass (exact discretisation for ``dt_s``) follows.
    """

    def __init__(self, cutoff_hz: float = 0.0, n: int = 3):
        self.cutoff_hz = cutoff_hz
        self.n = n
        self.reset()

    def reset(self) -> None:
        """Forget the last sample: the next :meth:`update` returns zeros."""
        self._last = None
        self.theta_dot = (0.0,) * self.n

    def update(self, theta: Sequence[float], dt_s: float) -> tuple:
        """The joint rates after the incremental encoder sample ``theta``.

        Parameters
        ----------
        theta : sequence of ``n`` float
            Active joint angles of the sample [rad] (quantised by the encoders).
        dt_s : float
            Time since the previous sample [s], finite and > 0 (the stamps' difference).

        Returns
        -------
        tuple of ``n`` float
            ``theta_dot`` [rad/s]: the backward difference wrapped to (-pi, pi] over ``dt_s``,
            low-passed when ``cutoff_hz > 0``; zeros at the first call.

        Raises
        ------
        ValueError
            If ``dt_s`` is not finite and positive (the state is kept).
        """
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f'dt_s must be > 0, got {dt_s!r}')
        last = self._last
        theta = tuple(theta)
        self._last = theta
        if last is None:
            return self.theta_dot
        if self.n == 3:         # the rig's three joints, unrolled (the controller's hot path)
            pi, two_pi = math.pi, 2.0 * math.pi
            d1, d2, d3 = theta[0] - last[0], theta[1] - last[1], theta[2] - last[2]
            if d1 > pi or d1 <= -pi:
                d1 = pi - (pi - d1) % two_pi       # into (-pi, pi]
            if d2 > pi or d2 <= -pi:
                d2 = pi - (pi - d2) % two_pi
            if d3 > pi or d3 <= -pi:
                d3 = pi - (pi - d3) % two_pi
            raw = (d1 / dt_s, d2 / dt_s, d3 / dt_s)
        else:
            raw = []
            for t, t0 in zip(theta, last):
                d = t - t0
                if d > math.pi or d <= -math.pi:
                    d = math.pi - (math.pi - d) % (2.0 * math.pi)      # into (-pi, pi]
                raw.append(d / dt_s)
            raw = tuple(raw)
        if self.cutoff_hz > 0.0:
            a = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt_s)
            self.theta_dot = tuple(q + a * (r - q) for q, r in zip(self.theta_dot, raw))
        else:
            self.theta_dot = raw
        return self.theta_dot


def _clip(v: float, m: float) -> float:
    """``max(-m, min(m, v))`` without the two calls (the same result, NaN included: m)."""
    v = v if v < m else m
    return v if v > -m else -m


class VisualPID:
    """Stateful visual PID of eq. 44: the integrator of f(Y) plus the law itself.

    Call :meth:`step` once per control tick with the rotated error ``Y`` [px], the active joint
    velocities [rad/s] and the :class:`PseudoInverses` of S (built when the absolute encoders
    give new angles; its constructor refuses a near-singular S).  The integral is advanced by
    forward Euler before the torque is formed; ``integrate=False`` freezes it (damping mode).
    ``step`` raises ValueError on non-finite inputs or ``dt_s <= 0``, without changing its
    state.  The integral is clamped to
    ``limits.integral_clamp_px_s`` when that is positive; torques are clipped to
    ``limits.torque_limit_nm``.
    """

    def __init__(self, config: ControllerConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Zero the integral."""
        self.integral = (0.0, 0.0)
        self.last_u = (0.0, 0.0)

    def set_config(self, config: ControllerConfig) -> None:
        """Swap gains/limits; the integral state is kept (bumpless for K_P, K_D changes)."""
        self.config = config

    def step(self, Y_px, theta_dot, P: PseudoInverses, dt_s: float,
             integrate: bool = True) -> tuple[float, float, float]:
        """Eq. 44 for one tick: ``tau_a = (S^T)^+ [K_P Y + K_I int f(Y) - K_D S^+ theta_dot]``.

        Parameters
        ----------
        Y_px : sequence of 2 float
            The rotated image error ``Y = R(beta)^T (X_i* - X_i)`` [px]
            (:func:`rotated_error`, with the controller's believed beta).
        theta_dot : sequence of 3 float
            Active joint rates [rad/s] (:class:`VelocityEstimator`).
        P : PseudoInverses
            ``S^+`` and ``(S^T)^+`` of the last absolute encoder sample.
        dt_s : float
            Length of the tick [s], finite and > 0 (more than T after skipped ticks).
        integrate : bool
            Advance the integral of ``f(Y)`` (clamped to ``integral_clamp_px_s``); False holds it.

        Returns
        -------
        tuple of 3 float
            ``tau_a`` [N m], each clipped to ``torque_limit_nm``.

        Raises
        ------
        ValueError
            For a non-finite input or a bad ``dt_s``; the integral is then unchanged.
        """
        cfg = self.config
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
        y1, y2 = float(Y_px[0]), float(Y_px[1])
        isfinite = math.isfinite
        if not (isfinite(y1) and isfinite(y2)) or not all(map(isfinite, theta_dot)):
            raise ValueError('non-finite error or joint velocity')
        vx, vy = P.velocity(theta_dot)
        z1, z2 = self.integral
        if integrate and (cfg.ki[0] or cfg.ki[1]):
            f = SATURATIONS[cfg.saturation]
            eps = cfg.epsilon_px
            z1 += f(y1, eps) * dt_s
            z2 += f(y2, eps) * dt_s
            c = cfg.integral_clamp_px_s
            if c > 0.0:
                z1 = _clip(z1, c)
                z2 = _clip(z2, c)
        kp, ki, kd = cfg.kp, cfg.ki, cfg.kd
        u = (kp[0] * y1 + ki[0] * z1 - kd[0] * vx,
             kp[1] * y2 + ki[1] * z2 - kd[1] * vy)
        t1, t2, t3 = P.torques(u)
        self.integral = (z1, z2)
        self.last_u = u
        m = cfg.torque_limit_nm
        return _clip(t1, m), _clip(t2, m), _clip(t3, m)

    def damping(self, theta_dot, P: PseudoInverses) -> tuple[float, float, float]:
        """Damping-only torques ``-(S^T)^+ K_D Xdot`` (3,) [N m]; the integral is untouched."""
        cfg = self.config
        vx, vy = P.velocity(theta_dot)
        tau = P.torques((-cfg.kd[0] * vx, -cfg.kd[1] * vy))
        m = cfg.torque_limit_nm
        return tuple(max(-m, min(m, t)) for t in tau)
