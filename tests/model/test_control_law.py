"""The visual PID of eq. 42-44, the saturating functions of Definition 1, pseudo-inverses, velocity estimate."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_model import (ControllerConfig, Rig, SingularityError, VelocityEstimator, VisualPID,
                           class_f_margin, ik, in_workspace, jacobian_from_angles, jacobians,
                           passive_angles, project, rotated_error, saturation, SATURATIONS)
from pprobot_model.camera import rotation
from pprobot_model.control_law import PseudoInverses, gram_conditioning, pinv_apply, pinv_transpose_apply
from pprobot_model.params import merge_params_files

ROOT = Path(__file__).resolve().parents[2]
RIG = Rig.default()
PAPER = ControllerConfig.from_params(merge_params_files(
    [ROOT / 'config' / 'rig.yaml', ROOT / 'config' / 'controller.yaml'], 'controller'))
MODES = list(itertools.product((1, -1), repeat=3))
SETTINGS = settings(max_examples=40, deadline=None)
DT = 0.0005


def S_at(X, mode=(1, 1, 1)):
    theta = ik(RIG, X, mode=mode)
    alpha = passive_angles(RIG, theta, X)
    return jacobians(RIG, theta, alpha)[0], theta, alpha


def pinv_at(X=(0.0, 0.02), mode=(1, 1, 1)):
    return PseudoInverses(S_at(np.asarray(X), mode)[0])


workspace = st.tuples(st.sampled_from(MODES), st.tuples(st.floats(-0.12, 0.12), st.floats(-0.12, 0.12))).filter(
    lambda s: in_workspace(RIG, s[1], mode=s[0], min_abs_sin_alpha=0.2))
pixels = st.tuples(st.floats(-40.0, 40.0), st.floats(-40.0, 40.0))
joint_rates = st.tuples(*[st.floats(-3.0, 3.0)] * 3)


# --- Definition 1 ------------------------------------------------------------------------------------------
@pytest.mark.parametrize('eps', [1.0, 0.5, 3.0])
def test_given_the_registered_saturations_then_their_class_f_margins_are_tanh1_and_0639(eps):
    tanh_m = class_f_margin(lambda x: saturation('tanh')(x, eps), eps)
    atan_m = class_f_margin(lambda x: saturation('atan')(x, eps), eps)
    assert tanh_m == pytest.approx(math.tanh(1.0), abs=1e-6)
    assert atan_m == pytest.approx((2.0 / math.pi) * math.atan(math.pi / 2.0), abs=1e-6)
    assert atan_m == pytest.approx(0.639, abs=5e-4)


@pytest.mark.parametrize('f, why', [
    (lambda x: x, 'unbounded: |f| > eps outside the band'),
    (lambda x: max(-1.0, min(1.0, 2.0 * x)), 'slope 2 > 1'),
    (lambda x: -math.tanh(x), 'decreasing'),
    (lambda x: 1.5 * math.tanh(x), '|f| exceeds eps'),
    (lambda x: math.nan, 'not finite'),
])
def test_given_functions_outside_the_class_then_the_margin_is_zero(f, why):
    assert class_f_margin(f, 1.0) == 0.0, why


def test_given_a_unit_slope_clip_then_it_is_in_the_class_with_margin_one():
    assert class_f_margin(lambda x: max(-1.0, min(1.0, x)), 1.0) == pytest.approx(1.0)


def test_given_an_unknown_saturation_then_value_error_lists_the_known_ones():
    with pytest.raises(ValueError, match='tanh'):
        saturation('sigmoid')
    assert set(SATURATIONS) == {'tanh', 'atan'}


@settings(max_examples=100, deadline=None)
@given(st.floats(-1e3, 1e3), st.sampled_from(sorted(SATURATIONS)), st.floats(0.1, 5.0))
def test_given_any_error_then_the_saturation_is_odd_bounded_by_eps_and_by_x(x, name, eps):
    f = saturation(name)
    assert abs(f(x, eps)) <= min(abs(x), eps) + 1e-12
    assert f(-x, eps) == pytest.approx(-f(x, eps), abs=1e-15)


# --- the law ------------------------------------------------------------------------------------------------
def test_given_a_positive_error_at_rest_then_u_is_kp_y_and_st_tau_equals_u():
    cfg = PAPER.replace(gains__ki=[0.0, 0.0])
    pid = VisualPID(cfg)
    P = pinv_at()
    Y = (3.0, 2.0)
    tau = pid.step(Y, (0.0, 0.0, 0.0), P, DT)
    np.testing.assert_allclose(pid.last_u, [0.22 * 3.0, 0.22 * 2.0], rtol=1e-14)
    assert pid.last_u[0] > 0 and pid.last_u[1] > 0
    np.testing.assert_allclose(np.array(P.S).T @ np.array(tau), pid.last_u, rtol=1e-12)
    np.testing.assert_allclose(tau, np.linalg.pinv(np.array(P.S).T) @ np.array(pid.last_u), rtol=1e-10)
    assert pid.integral == (0.0, 0.0)


def test_given_a_motion_towards_positive_x_then_the_derivative_term_opposes_it():
    pid = VisualPID(PAPER.replace(gains__ki=[0.0, 0.0]))
    S, _, _ = S_at(np.array([0.0, 0.02]))
    P = PseudoInverses(S)
    theta_dot = S @ np.array([0.1, 0.0])               # Xdot = (0.1, 0) m/s
    pid.step((0.0, 0.0), tuple(theta_dot), P, DT)
    np.testing.assert_allclose(pid.last_u, [-0.004 * 0.1, 0.0], atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(pixels)
def test_given_an_error_then_the_integral_grows_by_at_most_eps_dt_per_tick(Y):
    pid = VisualPID(PAPER)
    eps = PAPER.epsilon_px
    before = pid.integral
    pid.step(Y, (0.0, 0.0, 0.0), pinv_at(), DT)
    for j in range(2):
        dz = pid.integral[j] - before[j]
        assert abs(dz) <= eps * DT * (1 + 1e-12)
        assert dz == pytest.approx(eps * math.tanh(Y[j] / eps) * DT, rel=1e-12, abs=1e-18)


def test_given_a_clamp_then_the_integral_stays_within_it():
    pid = VisualPID(PAPER.replace(limits__integral_clamp_px_s=0.01))
    P = pinv_at()
    for _ in range(200):
        pid.step((10.0, -10.0), (0.0, 0.0, 0.0), P, DT)
    assert pid.integral == (0.01, -0.01)
    unclamped = VisualPID(PAPER)
    for _ in range(200):
        unclamped.step((10.0, -10.0), (0.0, 0.0, 0.0), P, DT)
    assert unclamped.integral[0] > 0.09


def test_given_integrate_false_then_the_integral_is_frozen_but_still_acts():
    pid = VisualPID(PAPER)
    P = pinv_at()
    for _ in range(10):
        pid.step((5.0, 5.0), (0.0, 0.0, 0.0), P, DT)
    frozen = pid.integral
    pid.step((5.0, -5.0), (0.0, 0.0, 0.0), P, DT, integrate=False)
    assert pid.integral == frozen
    np.testing.assert_allclose(pid.last_u, [0.22 * 5 + 0.176 * frozen[0], -0.22 * 5 + 0.156 * frozen[1]])


def test_given_zero_ki_then_the_integral_does_not_grow():
    pid = VisualPID(PAPER.replace(gains__ki=[0.0, 0.0]))
    pid.step((5.0, 5.0), (0.0, 0.0, 0.0), pinv_at(), DT)
    assert pid.integral == (0.0, 0.0)


def test_given_a_huge_error_then_each_torque_is_clipped_to_the_limit():
    pid = VisualPID(PAPER.replace(limits__torque_limit_nm=0.5))
    tau = pid.step((500.0, -300.0), (0.0, 0.0, 0.0), pinv_at(), DT)
    assert max(abs(t) for t in tau) == pytest.approx(0.5)
    assert all(abs(t) <= 0.5 for t in tau)
    damp = pid.damping((50.0, -50.0, 20.0), pinv_at())
    assert all(abs(t) <= 0.5 for t in damp)


def test_given_reset_then_the_integral_and_last_u_are_zero():
    pid = VisualPID(PAPER)
    pid.step((5.0, 5.0), (0.0, 0.0, 0.0), pinv_at(), DT)
    pid.reset()
    assert pid.integral == (0.0, 0.0) and pid.last_u == (0.0, 0.0)


@pytest.mark.parametrize('Y, theta_dot, dt', [
    ((math.nan, 0.0), (0.0, 0.0, 0.0), DT),
    ((0.0, math.inf), (0.0, 0.0, 0.0), DT),
    ((1.0, 1.0), (0.0, math.nan, 0.0), DT),
    ((1.0, 1.0), (0.0, 0.0, -math.inf), DT),
    ((1.0, 1.0), (0.0, 0.0, 0.0), 0.0),
    ((1.0, 1.0), (0.0, 0.0, 0.0), -DT),
    ((1.0, 1.0), (0.0, 0.0, 0.0), math.nan),
])
def test_given_bad_inputs_then_step_raises_value_error_and_keeps_its_state(Y, theta_dot, dt):
    pid = VisualPID(PAPER)
    P = pinv_at()
    pid.step((2.0, -1.0), (0.1, 0.0, 0.0), P, DT)
    state = (pid.integral, pid.last_u)
    with pytest.raises(ValueError):
        pid.step(Y, theta_dot, P, dt)
    assert (pid.integral, pid.last_u) == state


def test_given_an_infinite_dt_then_step_raises_value_error_and_keeps_its_state():
    pid = VisualPID(PAPER)
    P = pinv_at()
    with pytest.raises(ValueError):
        pid.step((1.0, 2.0), (0.0, 0.0, 0.0), P, math.inf)
    assert pid.integral == (0.0, 0.0)


def reference_eq44(cfg, S, steps):
    """eq. 44 with numpy: tau = (S^T)^+ [K_P Y + K_I sum f(Y) dt - K_D S^+ theta_dot], clipped."""
    z = np.zeros(2)
    S_pinv, ST_pinv = np.linalg.pinv(S), np.linalg.pinv(S.T)
    eps = cfg.epsilon_px
    out = []
    for Y, theta_dot in steps:
        Y = np.asarray(Y)
        z = z + eps * np.tanh(Y / eps) * DT
        u = np.diag(cfg.kp) @ Y + np.diag(cfg.ki) @ z - np.diag(cfg.kd) @ (S_pinv @ np.asarray(theta_dot))
        out.append(np.clip(ST_pinv @ u, -cfg.torque_limit_nm, cfg.torque_limit_nm))
    return np.array(out), z


@SETTINGS
@given(workspace, st.lists(st.tuples(pixels, joint_rates), min_size=1, max_size=6))
def test_given_random_inputs_then_visual_pid_equals_an_independent_numpy_eq_44(sample, steps):
    mode, X = sample
    S = S_at(np.array(X), mode)[0]
    pid = VisualPID(PAPER)
    P = PseudoInverses(S, PAPER.min_jacobian_conditioning)
    got = np.array([pid.step(Y, q, P, DT) for Y, q in steps])
    expected, z = reference_eq44(PAPER, S, steps)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pid.integral, z, rtol=1e-12, atol=1e-18)


# --- pseudo-inverses -----------------------------------------------------------------------------------------
@SETTINGS
@given(workspace)
def test_given_a_full_rank_S_then_the_pseudo_inverses_are_left_and_right_inverses(sample):
    mode, X = sample
    S = S_at(np.array(X), mode)[0]
    P = PseudoInverses(S)
    ST_pinv, S_pinv = np.array(P.ST_pinv), np.array(P.S_pinv)
    assert ST_pinv.shape == (3, 2) and S_pinv.shape == (2, 3)
    np.testing.assert_allclose(S.T @ ST_pinv, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(S_pinv @ S, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(S_pinv, np.linalg.pinv(S), rtol=1e-10, atol=1e-14)
    # from the 2x2 Gram matrix: near isotropy sqrt(half_tr^2 - det) loses half the digits
    np.testing.assert_allclose(P.conditioning, np.linalg.cond(S) ** -1, rtol=1e-6)
    theta_dot = S @ np.array([0.03, -0.01])
    np.testing.assert_allclose(P.velocity(theta_dot), [0.03, -0.01], rtol=1e-10)
    np.testing.assert_allclose(pinv_apply(S, theta_dot), [0.03, -0.01], rtol=1e-10)
    np.testing.assert_allclose(pinv_transpose_apply(S, (1.0, 2.0)), ST_pinv @ [1.0, 2.0], rtol=1e-12,
                               atol=1e-13 * np.abs(ST_pinv).max())


@pytest.mark.parametrize('S, min_cond', [
    (((1.0, 2.0), (2.0, 4.0), (3.0, 6.0)), 1e-6),            # rank 1
    (((1.0, 2.0), (2.0, 4.0), (3.0, 6.000001)), 1e-3),       # nearly rank 1
    (((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)), 1e-6),            # zero
    (((1.0, 0.0), (0.0, 0.1), (1.0, 0.0)), 0.2),             # well posed, but below a strict limit
])
def test_given_a_near_singular_S_then_pseudo_inverses_raise_singularity_error(S, min_cond):
    assert gram_conditioning(S) < min_cond
    with pytest.raises(SingularityError, match='near-singular'):
        PseudoInverses(S, min_cond)


def test_given_angles_then_jacobian_from_angles_equals_the_kinematics_S():
    S, theta, alpha = S_at(np.array([0.02, -0.01]))
    np.testing.assert_allclose(jacobian_from_angles(RIG.L, theta, alpha), S, rtol=1e-13)
    with pytest.raises(SingularityError):
        jacobian_from_angles(RIG.L, theta, (0.0, alpha[1], alpha[2]))


# --- velocity estimate ----------------------------------------------------------------------------------------
def test_given_a_ramp_then_the_backward_difference_is_exact_after_the_first_sample():
    est = VelocityEstimator()
    rates, offset = np.array([0.7, -1.3, 0.05]), np.array([0.1, 0.2, -0.3])
    assert est.update(tuple(offset), DT) == (0.0, 0.0, 0.0)
    for k in range(1, 20):
        theta_dot = est.update(tuple(k * DT * rates + offset), DT)
        np.testing.assert_allclose(theta_dot, rates, rtol=1e-9)


@pytest.mark.parametrize('start, step', [(math.pi - 0.001, 0.002), (-math.pi + 0.001, -0.002)])
def test_given_an_angle_that_wraps_across_pi_then_the_rate_has_no_spike(start, step):
    est = VelocityEstimator()
    est.update((start, 0.0, 0.0), DT)
    wrapped = (start + step + math.pi) % (2 * math.pi) - math.pi
    assert abs(wrapped - start) > math.pi        # the reading jumped by almost 2 pi
    theta_dot = est.update((wrapped, 0.0, 0.0), DT)
    assert theta_dot[0] == pytest.approx(step / DT, rel=1e-9)


def test_given_a_low_pass_then_it_follows_the_exact_first_order_response_and_converges():
    fc = 50.0
    est = VelocityEstimator(cutoff_hz=fc)
    a = 1.0 - math.exp(-2 * math.pi * fc * DT)
    est.update((0.0, 0.0, 0.0), DT)
    q1 = est.update((DT * 2.0, 0.0, 0.0), DT)
    assert q1[0] == pytest.approx(a * 2.0, rel=1e-12)
    for k in range(2, 400):
        q = est.update((k * DT * 2.0, 0.0, 0.0), DT)
    assert q[0] == pytest.approx(2.0, rel=1e-6)
    est.reset()
    assert est.update((5.0, 5.0, 5.0), DT) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize('dt', [0.0, -1e-3, math.nan])
def test_given_a_bad_dt_then_the_velocity_estimator_raises(dt):
    with pytest.raises(ValueError):
        VelocityEstimator().update((0.0, 0.0, 0.0), dt)


# --- rotated error ----------------------------------------------------------------------------------------------
@SETTINGS
@given(pixels, pixels, st.floats(-math.pi, math.pi))
def test_given_a_rotation_then_the_rotated_error_is_R_transpose_times_the_image_error(ref, meas, beta):
    expected = rotation(beta).T @ (np.array(ref) - np.array(meas))
    np.testing.assert_allclose(rotated_error(ref, meas, beta), expected, atol=1e-12)


@SETTINGS
@given(st.floats(-math.pi, math.pi), st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)).map(np.array),
       st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)).map(np.array))
def test_given_beta_then_the_rotated_error_points_along_the_robot_frame_error(beta, X_ref, X):
    """Y = R^T (Xi* - Xi) = eta h (X* - X): the law acts in robot axes whatever the camera rotation."""
    rig = RIG.replace(camera__rotation_rad=beta)
    Y = rotated_error(project(rig, X_ref), project(rig, X), beta)
    np.testing.assert_allclose(Y, rig['camera.scale_px_per_m'] * (X_ref - X), atol=1e-9)


def test_given_beta_zero_then_the_rotated_error_is_reference_minus_measured():
    assert rotated_error((70.0, 60.0), (64.0, 64.0), 0.0) == (6.0, -4.0)


# --- the configuration (mutation check: each of these was a surviving mutant) --------------------
def test_given_the_parameter_specs_then_every_kind_is_declarable_and_every_description_ends_with_its_unit():
    """The nodes declare each spec with a ROS type from its kind (pprobot_interfaces.parameters)."""
    from pprobot_model.control_law import CONTROLLER_PARAMS
    for spec in CONTROLLER_PARAMS:
        assert spec.kind in ('float', 'int', 'bool', 'str', 'float[]', 'int[]'), spec.name
        assert spec.description.endswith(']') and spec.description.count('[') == 1, spec.name


@pytest.mark.parametrize('name, value', [('gains.kd', [0.0, 0.004]), ('gains.kd', [0.004, -1e-9]),
                                         ('gains.kp', [0.22, 0.0]), ('gains.kpp', [0.22, 0.22]),
                                         ('saturation.eps', 1.0), ('velocity.cutoff_hz', 5.0),
                                         ('limits.min_jacobian_conditioning', 0.0),
                                         ('limits.min_jacobian_conditioning', 'high'),
                                         ('camera.rotation_rad', 'zero')])
def test_given_a_bad_or_misspelt_controller_parameter_then_refused_by_name(name, value):
    """K_D and K_P must be positive definite (eq. 47-48 need it); an unknown name in the
    controller's own groups is a misspelling."""
    from pprobot_model.params import ParameterError
    params = {**PAPER.to_params(), name: value}
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
        ControllerConfig.from_params(params)


def test_given_integers_for_float_parameters_then_floats_and_the_config_is_frozen():
    import dataclasses
    cfg = ControllerConfig.from_params({**PAPER.to_params(), 'camera.rotation_rad': 1,
                                        'limits.torque_limit_nm': 2, 'velocity.filter_cutoff_hz': 0})
    assert type(cfg.rotation_rad) is float and cfg.rotation_rad == 1.0
    assert type(cfg.torque_limit_nm) is float and type(cfg.filter_cutoff_hz) is float
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.kp = (1.0, 1.0)


def test_given_a_bad_dt_then_the_message_starts_with_the_name():
    S = pinv_at()
    with pytest.raises(ValueError, match=r'^dt_s must be finite and > 0, got 0\.0$'):
        VisualPID(PAPER).step((1.0, 1.0), (0.0, 0.0, 0.0), S, 0.0)
