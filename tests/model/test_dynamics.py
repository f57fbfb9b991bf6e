"""Dynamics (eq. 24-28): Properties 1-2, an independent path to the acceleration, energy, integration."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_model import (Dynamics, Rig, coriolis_matrix, gravity_load, ik, in_workspace, jacobians,
                           kinetic_energy, mass_matrix, passive_angles)
from pprobot_model.dynamics import leg_matrices

RIG = Rig.default()
FRICTIONLESS = Rig.default(friction__active_viscous_nms=0.0, friction__passive_viscous_nms=0.0,
                           friction__active_coulomb_nm=0.0, load__active_torque_nm=[0.0, 0.0, 0.0])
MODES = list(itertools.product((1, -1), repeat=3))
SETTINGS = settings(max_examples=40, deadline=None)


def workspace_points(min_abs_sin_alpha=0.2):
    coord = st.floats(-0.12, 0.12, allow_nan=False)
    return st.tuples(st.sampled_from(MODES), st.tuples(coord, coord).map(np.array)).filter(
        lambda s: in_workspace(RIG, s[1], mode=s[0], min_abs_sin_alpha=min_abs_sin_alpha))


velocities = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)).map(np.array)
torques = st.tuples(*[st.floats(-2.0, 2.0)] * 3).map(np.array)


def mdot(rig, X, Xdot, mode, step_m=1e-6):
    """dM/dt along X(t) with velocity Xdot, by central difference of the public mass_matrix
    (a time step that moves the end effector by ``step_m``)."""
    speed = float(np.linalg.norm(Xdot))
    if speed == 0.0:
        return np.zeros((2, 2))
    h = step_m / speed
    return (mass_matrix(rig, X + h * Xdot, mode) - mass_matrix(rig, X - h * Xdot, mode)) / (2 * h)


def joint_rates(rig, X, Xdot, mode, step_m=1e-6):
    """(theta_dot, psi_dot, alpha_dot) (3,) each, by central differences of ik / passive_angles along
    X + t Xdot: no Jacobian of the code under test (psi = theta + alpha, the link-b angle)."""
    speed = float(np.linalg.norm(Xdot))
    if speed == 0.0:
        return np.zeros(3), np.zeros(3), np.zeros(3)
    h = step_m / speed
    Xp, Xm = X + h * Xdot, X - h * Xdot
    tp, tm = ik(rig, Xp, mode=mode), ik(rig, Xm, mode=mode)
    ap, am = passive_angles(rig, tp, Xp), passive_angles(rig, tm, Xm)

    def rate(a, b):
        return ((a - b + math.pi) % (2 * math.pi) - math.pi) / (2 * h)
    theta_dot, alpha_dot = rate(tp, tm), rate(ap, am)
    return theta_dot, theta_dot + alpha_dot, alpha_dot


def lagrangian_kinetic_energy(rig, X, Xdot, mode=(1, 1, 1)):
    """The legs' kinetic energy written out from the bodies (not from Mbar or W): per leg a rod of
    mass m1 about A_i plus the rotor (J N^2), a rod of mass m2 whose centre moves with
    L theta_dot e_perp(theta) + r2 psi_dot e_perp(psi); plus the pin mass at X."""
    p = rig.params
    m1, r1, I1 = p['links.proximal_mass_kg'], p['links.proximal_com_m'], p['links.proximal_inertia_kgm2']
    m2, r2, I2 = p['links.distal_mass_kg'], p['links.distal_com_m'], p['links.distal_inertia_kgm2']
    J = p['drive.rotor_inertia_kgm2'] * p['drive.gear_ratio'] ** 2
    L = rig.L
    X, Xdot = np.asarray(X, dtype=float), np.asarray(Xdot, dtype=float)
    theta = ik(rig, X, mode=mode)
    psi = theta + passive_angles(rig, theta, X)
    theta_dot, psi_dot, _ = joint_rates(rig, X, Xdot, mode)
    T = 0.5 * p['links.end_effector_mass_kg'] * float(Xdot @ Xdot)
    for t, s, wt, ws in zip(theta, psi, theta_dot, psi_dot):
        v_com = L * wt * np.array([-math.sin(t), math.cos(t)]) + r2 * ws * np.array([-math.sin(s), math.cos(s)])
        T += 0.5 * (m1 * r1 ** 2 + I1 + J) * wt ** 2 + 0.5 * m2 * float(v_com @ v_com) + 0.5 * I2 * ws ** 2
    return T


def lagrangian_mass_matrix(rig, X, mode=(1, 1, 1)):
    """M as the Hessian of the quadratic form T(X, .): M11 = 2T(e1), M22 = 2T(e2),
    M12 = T(e1 + e2) - T(e1) - T(e2)."""
    e1, e2 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    t1, t2 = lagrangian_kinetic_energy(rig, X, e1, mode), lagrangian_kinetic_energy(rig, X, e2, mode)
    t12 = lagrangian_kinetic_energy(rig, X, e1 + e2, mode)
    return np.array([[2 * t1, t12 - t1 - t2], [t12 - t1 - t2, 2 * t2]])


def leg_jacobians(rig, X, mode):
    theta = ik(rig, X, mode=mode)
    alpha = passive_angles(rig, theta, X)
    S, H = jacobians(rig, theta, alpha)
    return theta, alpha, S, H


# --- M from the bodies, Property 1 and 2 --------------------------------------------------------------
@SETTINGS
@given(workspace_points())
def test_given_a_workspace_point_then_M_is_the_hessian_of_the_legs_kinetic_energy(sample):
    mode, X = sample
    expected = lagrangian_mass_matrix(RIG, X, mode)
    np.testing.assert_allclose(mass_matrix(RIG, X, mode), expected, rtol=1e-6, atol=1e-7 * np.abs(expected).max())


def test_given_the_centre_then_M_matches_the_legs_kinetic_energy_for_every_mode():
    X = np.array([0.0, 0.02])
    for mode in MODES:
        expected = lagrangian_mass_matrix(RIG, X, mode)
        np.testing.assert_allclose(mass_matrix(RIG, X, mode), expected, rtol=1e-6)
    # the default mode is rotationally symmetric: at the centroid M is isotropic (M = m I)
    M0 = mass_matrix(RIG, np.zeros(2))
    np.testing.assert_allclose(M0, M0[0, 0] * np.eye(2), rtol=1e-9, atol=1e-12)


@SETTINGS
@given(workspace_points())
def test_given_a_workspace_point_then_M_is_symmetric_positive_definite(sample):
    mode, X = sample
    M = mass_matrix(RIG, X, mode)
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M)[0] > 0.0
    # at least the pin mass: M - m_ee I is still positive semi-definite
    assert np.linalg.eigvalsh(M - RIG['links.end_effector_mass_kg'] * np.eye(2))[0] > -1e-12


@SETTINGS
@given(workspace_points(), velocities)
def test_given_a_motion_then_Mdot_minus_2C_is_skew_symmetric(sample, Xdot):
    mode, X = sample
    Md, C = mdot(RIG, X, Xdot, mode), coriolis_matrix(RIG, X, Xdot, mode)
    K = Md - 2.0 * C
    scale = max(np.abs(Md).max(), np.abs(C).max())
    np.testing.assert_allclose(K + K.T, 0.0, atol=1e-6 * scale + 1e-15)


def _printed_coriolis(X, Xdot, mode):
    """C with the paper's printed Cbar_i21 = beta alpha_dot sin(alpha) instead of the model's
    beta theta_dot sin(alpha), and each leg's (theta_dot, alpha_dot)."""
    _, alpha, S, H = leg_jacobians(RIG, X, mode)
    _, beta, _ = RIG.leg_inertia
    C = coriolis_matrix(RIG, X, Xdot, mode)
    rates = []
    for i in range(3):
        W = np.stack([S[i], H[i]])
        theta_dot, alpha_dot = W @ Xdot
        delta = np.zeros((2, 2))
        delta[1, 0] = beta * (alpha_dot - theta_dot) * math.sin(alpha[i])
        C += W.T @ delta @ W
        rates.append((theta_dot, alpha_dot))
    return C, rates


@SETTINGS
@given(workspace_points(), velocities)
def test_given_the_papers_printed_cbar21_then_skewness_fails_which_is_why_it_is_a_typo(sample, Xdot):
    """With Cbar_i21 = beta alpha_dot sin(alpha) as printed, Mdot - 2C is not skew (unless theta_dot = alpha_dot)."""
    mode, X = sample
    _, alpha, S, H = leg_jacobians(RIG, X, mode)
    _, beta, _ = RIG.leg_inertia
    C_typo, _ = _printed_coriolis(X, Xdot, mode)
    Md = mdot(RIG, X, Xdot, mode)
    K = Md - 2.0 * C_typo
    # the symmetric part of Mdot - 2C is exactly what the typo adds: -2 sum W^T (delta + delta^T) W,
    # with delta_21 = beta (alpha_dot - theta_dot) sin(alpha); zero only where theta_dot = alpha_dot
    expected = np.zeros((2, 2))
    for i in range(3):
        W = np.stack([S[i], H[i]])
        theta_dot, alpha_dot = W @ Xdot
        d21 = beta * (alpha_dot - theta_dot) * math.sin(alpha[i])
        expected -= 2.0 * W.T @ np.array([[0.0, d21], [d21, 0.0]]) @ W
    scale = max(np.abs(Md).max(), np.abs(C_typo).max())
    np.testing.assert_allclose(K + K.T, expected, atol=1e-6 * scale + 1e-15)


def test_given_a_motion_where_theta_dot_differs_from_alpha_dot_then_the_printed_cbar21_breaks_skewness():
    mode, X, Xdot = (1, 1, 1), np.array([0.01, 0.03]), np.array([0.2, -0.1])
    C_typo, rates = _printed_coriolis(X, Xdot, mode)
    assert all(abs(theta_dot - alpha_dot) > 0.1 for theta_dot, alpha_dot in rates)
    Md = mdot(RIG, X, Xdot, mode)
    K = Md - 2.0 * C_typo
    assert np.abs(K + K.T).max() > 0.05 * np.abs(Md).max()


@given(st.floats(-3.0, 3.0), st.floats(-5.0, 5.0), st.floats(-5.0, 5.0))
@settings(max_examples=50, deadline=None)
def test_given_one_leg_then_cbar21_is_beta_theta_dot_sin_alpha_and_mbar_dot_minus_2cbar_is_skew(alpha, theta_dot, alpha_dot):
    lam, beta, gam = RIG.leg_inertia
    Mb, Cb = leg_matrices(RIG, alpha, theta_dot, alpha_dot)
    assert Cb[1, 0] == pytest.approx(beta * theta_dot * math.sin(alpha), abs=1e-15)
    h = 1e-6
    Mb_dot = (leg_matrices(RIG, alpha + h * alpha_dot, theta_dot, alpha_dot)[0] - leg_matrices(RIG, alpha - h * alpha_dot, theta_dot, alpha_dot)[0]) / (2 * h)
    K = Mb_dot - 2.0 * Cb
    np.testing.assert_allclose(K + K.T, 0.0, atol=1e-9)
    np.testing.assert_allclose(Mb, [[lam + 2 * beta * math.cos(alpha), gam + beta * math.cos(alpha)],
                                    [gam + beta * math.cos(alpha), gam]], rtol=1e-14)


def test_given_the_rig_then_the_leg_inertia_constants_follow_eq_24_with_the_reflected_rotor():
    p = RIG.params
    m1, r1, I1 = p['links.proximal_mass_kg'], p['links.proximal_com_m'], p['links.proximal_inertia_kgm2']
    m2, r2, I2 = p['links.distal_mass_kg'], p['links.distal_com_m'], p['links.distal_inertia_kgm2']
    rotor = p['drive.rotor_inertia_kgm2'] * p['drive.gear_ratio'] ** 2
    lam, beta, gam = RIG.leg_inertia
    assert lam == pytest.approx(m1 * r1 ** 2 + I1 + m2 * (RIG.L ** 2 + r2 ** 2) + I2 + rotor, rel=1e-14)
    assert beta == pytest.approx(m2 * RIG.L * r2, rel=1e-14)
    assert gam == pytest.approx(m2 * r2 ** 2 + I2, rel=1e-14)


# --- the forward dynamics against an independent path -----------------------------------------------
@SETTINGS
@given(workspace_points(), velocities, torques)
def test_given_a_state_and_torque_then_xddot_equals_the_model_built_from_public_functions(sample, Xdot, tau):
    mode, X = sample
    p = RIG.params
    b_a, b_p = p['friction.active_viscous_nms'], p['friction.passive_viscous_nms']
    c_a, v_c = p['friction.active_coulomb_nm'], p['friction.coulomb_smoothing_rad_s']
    n_bar = np.array(p['load.active_torque_nm'])
    _, _, S, H = leg_jacobians(RIG, X, mode)
    qa, qp = S @ Xdot, H @ Xdot
    M = mass_matrix(RIG, X, mode)
    C = coriolis_matrix(RIG, X, Xdot, mode)
    rhs = S.T @ (tau - b_a * qa - c_a * np.tanh(qa / v_c) - n_bar) - H.T @ (b_p * qp) - C @ Xdot
    expected = np.linalg.solve(M, rhs)
    got = np.array(Dynamics(RIG, mode).xddot(X[0], X[1], Xdot[0], Xdot[1], tuple(tau)))
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-9 * np.abs(expected).max())


@SETTINGS
@given(workspace_points(), velocities)
def test_given_a_state_then_terms_give_the_lagrangian_M_and_velocity_force(sample, Xdot):
    """M against the bodies' kinetic energy; C Xdot against Lagrange's equation,
    C Xdot = Mdot Xdot - 1/2 grad_X (Xdot^T M Xdot), by finite differences of M."""
    mode, X = sample
    m11, m12, m22, cx, cy, *_ = Dynamics(RIG, mode).terms(X[0], X[1], Xdot[0], Xdot[1])
    M = lagrangian_mass_matrix(RIG, X, mode)
    np.testing.assert_allclose([[m11, m12], [m12, m22]], M, rtol=1e-6, atol=1e-7 * np.abs(M).max())
    h = 1e-6
    grad = np.array([(Xdot @ mass_matrix(RIG, X + h * e, mode) @ Xdot
                      - Xdot @ mass_matrix(RIG, X - h * e, mode) @ Xdot) / (2 * h) for e in np.eye(2)])
    expected = mdot(RIG, X, Xdot, mode) @ Xdot - 0.5 * grad
    scale = np.abs(mdot(RIG, X, Xdot, mode)).max() * np.linalg.norm(Xdot) + 1e-12
    np.testing.assert_allclose([cx, cy], expected, atol=1e-6 * scale)
    np.testing.assert_allclose(coriolis_matrix(RIG, X, Xdot, mode) @ Xdot, expected, atol=1e-6 * scale)


@SETTINGS
@given(workspace_points())
def test_given_the_load_torque_then_gravity_load_is_S_transpose_nbar(sample):
    mode, X = sample
    _, _, S, _ = leg_jacobians(RIG, X, mode)
    n_bar = np.array(RIG['load.active_torque_nm'])
    np.testing.assert_allclose(gravity_load(RIG, X, mode), S.T @ n_bar, rtol=1e-12,
                               atol=1e-13 * np.abs(S).max() * np.abs(n_bar).max())


def test_given_rest_and_no_torque_then_only_the_load_accelerates():
    X = np.array([0.0, 0.02])
    d = Dynamics(RIG)
    a = np.array(d.xddot(X[0], X[1], 0.0, 0.0, (0.0, 0.0, 0.0)))
    np.testing.assert_allclose(a, np.linalg.solve(mass_matrix(RIG, X), -gravity_load(RIG, X)), rtol=1e-10)
    # the torque that cancels the load at rest: tau = Nbar
    a0 = d.xddot(X[0], X[1], 0.0, 0.0, tuple(RIG['load.active_torque_nm']))
    np.testing.assert_allclose(a0, 0.0, atol=1e-12)


# --- energy ------------------------------------------------------------------------------------------
def rollout(rig, state, tau, dt_s, steps):
    d = Dynamics(rig)
    states = [state]
    for _ in range(steps):
        state = d.rk4_step(state, tau, dt_s)
        states.append(state)
    return np.array(states)


@pytest.mark.parametrize('state', [(0.01, 0.03, 0.05, -0.03), (0.0, 0.0, -0.04, 0.06), (-0.03, -0.02, 0.08, 0.02)])
def test_given_no_torque_friction_or_load_then_kinetic_energy_is_conserved_for_one_second(state):
    traj = rollout(FRICTIONLESS, state, (0.0, 0.0, 0.0), 0.0005, 2000)
    E = np.array([kinetic_energy(FRICTIONLESS, s[:2], s[2:]) for s in traj])
    assert np.linalg.norm(traj[-1, :2] - traj[0, :2]) > 0.01, 'the end effector should have moved'
    np.testing.assert_allclose(E, E[0], rtol=1e-9)


@pytest.mark.parametrize('rig', [
    Rig.default(load__active_torque_nm=[0.0, 0.0, 0.0]),
    Rig.default(load__active_torque_nm=[0.0, 0.0, 0.0], friction__active_viscous_nms=0.0,
                friction__active_coulomb_nm=0.0),
], ids=['rig-friction', 'passive-friction-only'])
def test_given_friction_and_no_torque_then_kinetic_energy_decreases_monotonically(rig):
    traj = rollout(rig, (0.01, 0.03, 0.05, -0.03), (0.0, 0.0, 0.0), 0.0005, 400)
    E = np.array([kinetic_energy(rig, s[:2], s[2:]) for s in traj])
    assert E[-1] < 0.99 * E[0]
    assert np.all(np.diff(E) <= 1e-15 * E[0])


@pytest.mark.parametrize('X, Xdot, mode', [((0.01, -0.02), (0.3, -0.1), (1, 1, 1)),
                                           ((-0.03, 0.04), (-0.05, 0.2), (1, -1, 1)),
                                           ((0.05, 0.0), (0.0, 0.4), (-1, -1, -1))])
def test_given_a_state_then_kinetic_energy_is_the_bodies_kinetic_energy(X, Xdot, mode):
    X, Xdot = np.array(X), np.array(Xdot)
    expected = lagrangian_kinetic_energy(RIG, X, Xdot, mode)
    assert kinetic_energy(RIG, X, Xdot, mode) == pytest.approx(expected, rel=1e-7)


@pytest.mark.parametrize('tau', [(0.3, -0.2, 0.1), (0.0, 0.0, 0.0), (-0.4, 0.5, 0.2)])
def test_given_torque_friction_and_load_then_the_energy_changes_by_the_power_balance(tau):
    """dE/dt = tau . theta_dot - Nbar . theta_dot - b_a |theta_dot|^2 - c_a tanh(theta_dot/v_c) . theta_dot
    - b_p |alpha_dot|^2, with E the bodies' kinetic energy and the joint rates from finite differences
    of the IK along the simulated trajectory: integrated (trapezoid) over 0.2 s."""
    p = RIG.params
    b_a, b_p = p['friction.active_viscous_nms'], p['friction.passive_viscous_nms']
    c_a, v_c = p['friction.active_coulomb_nm'], p['friction.coulomb_smoothing_rad_s']
    n_bar, tau_v = np.array(p['load.active_torque_nm']), np.array(tau)
    dt = 0.0005
    traj = rollout(RIG, (0.01, 0.03, 0.05, -0.03), tau, dt, 400)
    E, P = [], []
    for s in traj:
        X, V = s[:2], s[2:]
        theta_dot, _, alpha_dot = joint_rates(RIG, X, V, (1, 1, 1))
        E.append(lagrangian_kinetic_energy(RIG, X, V))
        P.append((tau_v - n_bar) @ theta_dot - b_a * theta_dot @ theta_dot - c_a * np.tanh(theta_dot / v_c) @ theta_dot - b_p * alpha_dot @ alpha_dot)
    E, P = np.array(E), np.array(P)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (P[1:] + P[:-1]) * dt)])
    scale = np.sum(np.abs(P)) * dt
    assert abs(E[-1] - E[0]) > 0.05 * scale, 'the energy should change'
    # seen: 3e-5 to 2e-4 (the smoothed Coulomb term is sharp where a joint stops); the passive
    # friction alone, the smallest term, is 3-8 % of the scale
    np.testing.assert_allclose(E - E[0], work, atol=5e-4 * scale)


# --- integration and saturation ----------------------------------------------------------------------
def test_given_one_or_ten_substeps_then_rk4_trajectories_agree():
    tau = (0.3, -0.2, 0.1)
    coarse = rollout(RIG, (0.01, 0.03, 0.1, -0.05), tau, 0.0005, 200)[-1]
    d = Dynamics(RIG)
    fine = (0.01, 0.03, 0.1, -0.05)
    for _ in range(2000):
        fine = d.rk4_step(fine, tau, 0.00005)
    np.testing.assert_allclose(coarse[:2], fine[:2], atol=1e-10)
    np.testing.assert_allclose(coarse[2:], fine[2:], atol=1e-8)
    assert np.linalg.norm(coarse[:2] - [0.01, 0.03]) > 0.005


def test_given_a_tiny_step_then_rk4_agrees_with_the_acceleration():
    d = Dynamics(RIG)
    s0, tau, h = (0.01, 0.0, 0.02, -0.01), (0.2, 0.1, -0.3), 1e-6
    s1 = d.rk4_step(s0, tau, h)
    a = d.xddot(*s0, tau)
    np.testing.assert_allclose(np.subtract(s1[2:], s0[2:]) / h, a, rtol=1e-4)
    # x1 = x0 + h v0 + h^2/2 a0 + O(h^3)
    np.testing.assert_allclose(s1[:2], np.add(s0[:2], h * np.array(s0[2:]) + 0.5 * h * h * np.array(a)),
                               rtol=0, atol=1e-16)


@pytest.mark.parametrize('tau, expected', [
    ((0.5, -1.0, 2.0), (0.5, -1.0, 2.0)),
    ((3.0, -7.0, 2.5), (2.5, -2.5, 2.5)),
    ((math.nan, 1.0, -math.inf), (0.0, 1.0, -2.5)),
    ((math.inf, -2.6, -2.4), (2.5, -2.5, -2.4)),
    ((-3.0, 3.0, -math.inf), (-2.5, 2.5, -2.5)),
    ((-2.5, 2.5, -2.5000001), (-2.5, 2.5, -2.5)),
])
def test_given_torques_then_saturate_clips_to_the_drive_limit_and_maps_nan_to_zero(tau, expected):
    assert RIG['drive.torque_limit_nm'] == 2.5
    out = Dynamics(RIG).saturate(tau)
    assert out == expected
    assert all(type(v) is float for v in out)
