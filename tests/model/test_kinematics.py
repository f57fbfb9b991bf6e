"""Kinematics of the 3-RRR robot (eq. 4-14): round trips, workspace errors, Jacobians by finite differences."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pprobot_model import (Rig, SingularityError, WorkspaceError, fk, ik, in_workspace, jacobian_rates,
                           jacobians, mass_matrix, passive_angles, singularity_measure)
from pprobot_model.kinematics import wrap_angle

RIG = Rig.default()
MODES = list(itertools.product((1, -1), repeat=3))
SETTINGS = settings(max_examples=40, deadline=None)
FD_STEP_M = 1e-6


def workspace_points(min_abs_sin_alpha=0.2, half_width_m=0.12):
    """End-effector positions [m] of the square around the base centroid, kept when every leg of
    the drawn mode reaches them with |sin alpha_i| >= min_abs_sin_alpha; yields (mode, X)."""
    coord = st.floats(-half_width_m, half_width_m, allow_nan=False)

    def ok(sample):
        mode, X = sample
        return in_workspace(RIG, X, mode=mode, min_abs_sin_alpha=min_abs_sin_alpha)

    return st.tuples(st.sampled_from(MODES), st.tuples(coord, coord).map(np.array)).filter(ok)


def joint_angles(X, mode):
    theta = ik(RIG, X, mode=mode)
    return theta, passive_angles(RIG, theta, X)


def unit_vectors():
    return st.floats(0.0, 2.0 * math.pi).map(lambda a: np.array([math.cos(a), math.sin(a)]))


# --- inverse and forward kinematics ---------------------------------------------------------------
@SETTINGS
@given(workspace_points(min_abs_sin_alpha=0.1))
def test_given_a_workspace_point_when_ik_then_fk_returns_it_in_every_mode(sample):
    mode, X = sample
    theta = ik(RIG, X, mode=mode)
    assert np.all((-math.pi < theta) & (theta <= math.pi))
    np.testing.assert_allclose(fk(RIG, theta), X, atol=1e-12)


@pytest.mark.parametrize('mode', MODES)
def test_given_each_mode_then_its_workspace_round_trips_on_a_grid(mode):
    grid = [np.array([x, y]) for x in np.linspace(-0.12, 0.12, 25) for y in np.linspace(-0.12, 0.12, 25)]
    inside = [X for X in grid if in_workspace(RIG, X, mode=mode, min_abs_sin_alpha=0.05)]
    assert len(inside) > 50, 'a working mode with (almost) no workspace around the centroid'
    for X in inside:
        np.testing.assert_allclose(fk(RIG, ik(RIG, X, mode=mode)), X, atol=1e-12)


@SETTINGS
@given(workspace_points(min_abs_sin_alpha=0.1))
def test_given_ik_angles_then_every_elbow_is_one_link_from_the_end_effector(sample):
    mode, X = sample
    theta, alpha = joint_angles(X, mode)
    P = RIG.base + RIG.L * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    np.testing.assert_allclose(np.linalg.norm(X - P, axis=1), RIG.L, rtol=1e-12)
    # and the passive angle points link b_i at X: P_i + L (cos psi_i, sin psi_i) = X
    psi = theta + alpha
    np.testing.assert_allclose(P + RIG.L * np.stack([np.cos(psi), np.sin(psi)], axis=1), np.tile(X, (3, 1)),
                               atol=1e-12)


@SETTINGS
@given(workspace_points(min_abs_sin_alpha=0.1))
def test_given_a_mode_then_its_sign_fixes_the_sign_of_every_elbow_angle(sample):
    mode, X = sample
    _, alpha = joint_angles(X, mode)
    np.testing.assert_array_equal(np.sign(alpha), -np.array(mode))


def test_given_the_default_mode_then_it_is_1_1_1_with_negative_elbows():
    assert RIG.mode == (1, 1, 1)
    for X in ([0.0, 0.0], [0.0, 0.02], [0.04, -0.03], [-0.05, 0.01]):
        assert np.all(passive_angles(RIG, ik(RIG, X), X) < 0.0), X


@pytest.mark.parametrize('X', [(0.41, -0.37), (0.0, 0.5), (-0.3, -0.3), (0.2309, 0.2309)])
def test_given_a_point_outside_the_workspace_when_ik_then_a_workspace_error_names_it(X):
    with pytest.raises(WorkspaceError) as info:
        ik(RIG, X)
    assert isinstance(info.value, ValueError)
    message = str(info.value)
    assert f'{X[0]:.6g}' in message and f'{X[1]:.6g}' in message, message


def test_given_a_base_joint_itself_when_ik_then_workspace_error_not_division_by_zero():
    with pytest.raises(WorkspaceError):
        ik(RIG, RIG.base[0])


@pytest.mark.parametrize('mode', MODES)
def test_given_points_beyond_reach_then_not_in_workspace(mode):
    assert not in_workspace(RIG, (0.0, 0.6), mode=mode)
    assert not in_workspace(RIG, (0.5, -0.2), mode=mode)


def test_given_collinear_elbows_when_fk_then_singularity_error():
    # The paper's proportions never put the elbows on one line (that needs L >= sqrt(3) d / 4);
    # a longer link does: every elbow on the horizontal line halfway up the base triangle.
    rig = RIG.replace(geometry__link_length_m=0.18)
    y_line = 0.5 * (rig.base[0, 1] + rig.base[1, 1])
    theta = [math.asin((y_line - by) / rig.L) for by in rig.base[:, 1]]
    P = rig.base + rig.L * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    np.testing.assert_allclose(P[:, 1], y_line, atol=1e-15)
    with pytest.raises(SingularityError, match='collinear'):
        fk(rig, theta)


# --- wrap_angle ------------------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(st.floats(-1e3, 1e3, allow_nan=False))
def test_given_any_angle_then_wrap_angle_is_in_half_open_pi_range_and_equivalent(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@pytest.mark.parametrize('a, expected', [(math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi),
                                         (0.0, 0.0), (2 * math.pi, 0.0), (-0.5, -0.5)])
def test_given_boundary_angles_then_wrap_angle_maps_minus_pi_to_pi(a, expected):
    assert wrap_angle(a) == pytest.approx(expected, abs=1e-12)


def test_given_an_array_then_wrap_angle_wraps_elementwise():
    w = wrap_angle(np.array([-4.0, 4.0, math.pi, -math.pi]))
    np.testing.assert_allclose(w, [-4.0 + 2 * math.pi, 4.0 - 2 * math.pi, math.pi, math.pi])


# --- differential kinematics (eq. 11-14) --------------------------------------------------------------
@SETTINGS
@given(workspace_points(), unit_vectors())
def test_given_a_motion_then_S_and_H_match_central_differences_of_the_ik(sample, v):
    mode, X = sample
    theta, alpha = joint_angles(X, mode)
    S, H = jacobians(RIG, theta, alpha)
    h = FD_STEP_M
    tp, ap = joint_angles(X + h * v, mode)
    tm, am = joint_angles(X - h * v, mode)
    np.testing.assert_allclose(S @ v, wrap_angle(tp - tm) / (2 * h), rtol=1e-6, atol=1e-6 * np.abs(S).max())
    np.testing.assert_allclose(H @ v, wrap_angle(ap - am) / (2 * h), rtol=1e-6, atol=1e-6 * np.abs(H).max())


@SETTINGS
@given(workspace_points(), unit_vectors(), st.floats(0.01, 2.0))
def test_given_a_motion_then_jacobian_rates_match_central_differences_of_S_and_H(sample, v, speed):
    mode, X = sample
    Xdot = speed * v
    theta, alpha = joint_angles(X, mode)
    Sd, Hd = jacobian_rates(RIG, theta, alpha, Xdot)
    h = 1e-7          # a time step [s]
    Sp, Hp = jacobians(RIG, *joint_angles(X + h * Xdot, mode))
    Sm, Hm = jacobians(RIG, *joint_angles(X - h * Xdot, mode))
    np.testing.assert_allclose(Sd, (Sp - Sm) / (2 * h), rtol=1e-5, atol=1e-5 * np.abs(Sd).max())
    np.testing.assert_allclose(Hd, (Hp - Hm) / (2 * h), rtol=1e-5, atol=1e-5 * np.abs(Hd).max())


def test_given_zero_velocity_then_jacobian_rates_are_zero():
    theta, alpha = joint_angles(np.array([0.01, 0.02]), (1, 1, 1))
    Sd, Hd = jacobian_rates(RIG, theta, alpha, [0.0, 0.0])
    np.testing.assert_array_equal(Sd, 0.0)
    np.testing.assert_array_equal(Hd, 0.0)


@pytest.mark.parametrize('alpha', [[0.0, -1.0, -1.0], [-1.0, math.pi, -1.0], [-1.0, -1.0, -0.0]])
def test_given_sin_alpha_zero_when_jacobians_then_singularity_error(alpha):
    with pytest.raises(SingularityError):
        jacobians(RIG, [0.1, 0.2, 0.3], alpha)
    with pytest.raises(SingularityError):
        jacobian_rates(RIG, [0.1, 0.2, 0.3], alpha, [0.1, 0.0])


def test_given_the_base_centroid_then_mode_1_1_1_is_rotationally_symmetric():
    X = np.zeros(2)
    theta, alpha = joint_angles(X, (1, 1, 1))
    np.testing.assert_allclose(alpha, alpha[0], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(np.diff(theta)), 2 * math.pi / 3, atol=1e-12)
    S, H = jacobians(RIG, theta, alpha)
    np.testing.assert_allclose(np.linalg.norm(S, axis=1), np.linalg.norm(S[0]), rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(H, axis=1), np.linalg.norm(H[0]), rtol=1e-12)
    M = mass_matrix(RIG, X, mode=(1, 1, 1))
    assert M[0, 0] == pytest.approx(M[1, 1], rel=1e-12)
    assert abs(M[0, 1]) <= 1e-12 * M[0, 0]


def test_given_joint_angles_then_singularity_measure_is_the_smallest_abs_sin_alpha():
    assert singularity_measure(RIG, None, [-1.0, 0.3, -2.0]) == pytest.approx(math.sin(0.3))
    assert singularity_measure(RIG, None, [-math.pi / 2, math.pi / 2, -math.pi / 2]) == pytest.approx(1.0)
    assert singularity_measure(RIG, None, [0.0, -1.0, -1.0]) == 0.0
    assert singularity_measure(RIG, None, [-1.0, math.pi, -1.0]) == pytest.approx(0.0, abs=1e-15)


@SETTINGS
@given(workspace_points(min_abs_sin_alpha=0.0), st.floats(0.0, 1.0))
def test_given_a_limit_then_in_workspace_agrees_with_singularity_measure(sample, limit):
    mode, X = sample
    theta, alpha = joint_angles(X, mode)
    assume(abs(singularity_measure(RIG, theta, alpha) - limit) > 1e-9)
    assert in_workspace(RIG, X, mode=mode, min_abs_sin_alpha=limit) == \
        (singularity_measure(RIG, theta, alpha) >= limit)


# --- messages and the collinearity threshold (mutation check: surviving mutants) -----------------
def test_given_a_point_leg_1_reaches_and_leg_2_does_not_then_the_error_names_leg_2():
    # |X - A_1| = 0.104 m < 2L, |X - A_2| = 0.436 m > 2L = 0.3 m
    with pytest.raises(WorkspaceError, match=r'leg 2 cannot reach it \(\|X - A_2\| = 0\.435') as info:
        ik(RIG, (0.1, 0.2))
    assert 'X = (0.1, 0.2) m' in str(info.value)


def test_given_elbows_nearly_collinear_then_fk_still_gives_their_circumcentre():
    """The collinearity test is relative: |den| <= 1e-12 (scale of the elbows)^2.  Elbows off a
    line by a relative 3e-12 are regular: fk gives the point equidistant from all three."""
    rig = RIG.replace(geometry__link_length_m=0.18)
    y_line = 0.5 * (rig.base[0, 1] + rig.base[1, 1])
    theta = np.array([math.asin((y_line - by) / rig.L) for by in rig.base[:, 1]])

    def den_ratio(t):
        P = rig.base + rig.L * np.stack([np.cos(t), np.sin(t)], axis=1)
        (x1, y1), (x2, y2), (x3, y3) = P
        den = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
        return den / max(abs(x1) + abs(y1), abs(x2) + abs(y2), abs(x3) + abs(y3)) ** 2, P
    h = 1e-6
    slope = (den_ratio(theta + [h, 0, 0])[0] - den_ratio(theta - [h, 0, 0])[0]) / (2 * h)
    t = theta + [(3e-12 - den_ratio(theta)[0]) / slope, 0, 0]
    ratio, P = den_ratio(t)
    assert 2e-12 < abs(ratio) < 4e-12
    X = fk(rig, t)
    d = np.linalg.norm(P - X, axis=1)
    np.testing.assert_allclose(d, d[0], rtol=1e-3)
    with pytest.raises(SingularityError):
        fk(rig, t + [(0.5e-12 - ratio) / slope, 0, 0])
