"""The simulated rig stepped tick by tick: mechanical stops, saturation, encoders, rest, continuity."""

import math

import numpy as np
import pytest

from pprobot_model import Plant, Rig, WorkspaceError, fk, ik, jacobians, passive_angles, project

RIG = Rig.default()
UNLOADED = Rig.default(load__active_torque_nm=[0.0, 0.0, 0.0])
INC_COUNT = 2 * math.pi / 7200
ABS_COUNT = 2 * math.pi / 4096


def force_torques(rig, X, u):
    """tau = (S^T)^+ u: the joint torques that push the end effector with the force u [N]."""
    theta = ik(rig, X)
    S, _ = jacobians(rig, theta, passive_angles(rig, theta, X))
    return tuple(np.linalg.pinv(S.T) @ np.asarray(u, dtype=float))


def drive_to(plant, target, ticks, kp=40.0, kd=2.0):
    """Push the plant towards ``target`` [m] with a Cartesian PD on its true state; yields each tick."""
    target = np.asarray(target)
    for _ in range(ticks):
        X, V = np.array(plant.ground_truth()), np.array(plant.state[2:])
        info = plant.step(force_torques(plant.rig, X, kp * (target - X) - kd * V))
        yield info


def multiples_of(values, quantum):
    n = np.asarray(values) / quantum
    return np.allclose(n, np.round(n), rtol=0, atol=1e-6)


def test_given_the_default_plant_then_it_starts_at_rest_at_the_initial_position():
    plant = Plant(RIG)
    assert plant.state == (0.0, 0.02, 0.0, 0.0)
    assert plant.t_s == 0.0 and plant.ticks == 0
    np.testing.assert_allclose(plant.image_px(), project(RIG, [0.0, 0.02]))
    np.testing.assert_allclose(plant.image_px(), RIG['camera.image_centre_px'], atol=1e-12)
    np.testing.assert_allclose(fk(RIG, plant.theta()), plant.ground_truth(), atol=1e-12)


def test_given_a_large_constant_torque_then_the_plant_stops_at_the_boundary_and_stays_finite():
    plant = Plant(RIG)
    tau = force_torques(RIG, np.array([0.0, 0.02]), [50.0, 0.0])
    infos = [plant.step(tau) for _ in range(1000)]
    assert any(i.at_stop for i in infos)
    assert plant.stop_count == sum(i.at_stop for i in infos) > 100
    assert all(i.saturated for i in infos) and plant.saturation_count == 1000
    assert all(max(abs(t) for t in i.tau_applied) == RIG['drive.torque_limit_nm'] for i in infos)
    assert all(math.isfinite(v) for v in plant.state)
    assert plant.ground_truth()[0] > 0.03, 'the end effector should have moved towards +x'
    assert min(abs(math.sin(a)) for a in plant.alpha()) >= RIG['limits.min_abs_sin_alpha']
    # once stopped the stop count keeps growing while the torque pushes on
    before = plant.stop_count
    plant.step(tau)
    assert plant.stop_count == before + 1
    assert plant.state[2:] == (0.0, 0.0)


@pytest.mark.parametrize('tau', [(math.nan, 0.0, 0.0), (1e9, -1e9, 1e9), (math.inf, math.inf, -math.inf)])
def test_given_absurd_torques_then_they_are_saturated_and_the_state_never_becomes_nan(tau):
    plant = Plant(RIG)
    for _ in range(500):
        info = plant.step(tau)
        assert info.saturated
        assert all(math.isfinite(v) for v in plant.state)
        assert all(math.isfinite(v) for v in plant.theta() + plant.alpha())


def test_given_zero_torque_and_zero_load_then_the_end_effector_does_not_drift_for_two_seconds():
    plant = Plant(UNLOADED)
    for _ in range(4000):
        info = plant.step((0.0, 0.0, 0.0))
        assert not info.at_stop and not info.saturated
    np.testing.assert_allclose(plant.ground_truth(), (0.0, 0.02), atol=1e-12)
    np.testing.assert_allclose(plant.state[2:], 0.0, atol=1e-12)
    assert plant.t_s == pytest.approx(2.0)


def test_given_the_load_and_no_torque_then_the_end_effector_drifts():
    plant = Plant(RIG)
    for _ in range(400):
        plant.step((0.0, 0.0, 0.0))
    assert np.linalg.norm(np.subtract(plant.ground_truth(), (0.0, 0.02))) > 1e-4


def test_given_a_motion_then_encoders_report_whole_counts_and_absolute_ones_are_wrapped():
    plant = Plant(UNLOADED)
    for k, _ in enumerate(drive_to(plant, (0.03, -0.03), 400)):
        if k % 37:
            continue
        inc = plant.incremental_encoders()
        theta_abs, alpha_abs = plant.absolute_encoders()
        assert multiples_of(inc, INC_COUNT)
        assert multiples_of(theta_abs, ABS_COUNT) and multiples_of(alpha_abs, ABS_COUNT)
        assert all(-math.pi < a <= math.pi for a in theta_abs + alpha_abs)
        assert np.abs(np.subtract(inc, plant.theta())).max() <= INC_COUNT / 2 + 1e-12
        wrapped = (np.array(plant.theta()) + math.pi) % (2 * math.pi) - math.pi
        err = (np.array(theta_abs) - wrapped + math.pi) % (2 * math.pi) - math.pi
        assert np.abs(err).max() <= ABS_COUNT / 2 + 1e-12
        assert np.abs(np.subtract(alpha_abs, plant.alpha())).max() <= ABS_COUNT / 2 + 1e-12
    assert np.linalg.norm(np.subtract(plant.ground_truth(), (0.0, 0.02))) > 0.01, 'the plant should have moved'


def test_given_a_motion_across_minus_pi_then_theta_is_continuous_and_the_absolute_encoder_wraps():
    plant = Plant(UNLOADED)
    # theta_3 at the start, from the loop closure of leg 3 alone: A_3 = (d/2, -d/(2 sqrt 3)) =
    # (0.2, -0.1155) m, X0 = (0, 0.02) m, so |X0 - A_3| = 0.2416 m at 145.89 deg; the elbow P is at
    # L from both, and mode +1 (alpha < 0) puts it counter-clockwise of A_3 -> X0:
    # theta_3 = 145.89 + acos(0.2416 / 0.30) = 145.89 + 36.37 = 182.26 deg = -177.74 deg
    X0 = np.array(plant.ground_truth())
    np.testing.assert_allclose(X0, (0.0, 0.02), atol=1e-12)
    d = RIG['geometry.base_side_m']
    A3 = np.array([d / 2, -d / (2 * math.sqrt(3))])
    r = X0 - A3
    theta3 = math.atan2(r[1], r[0]) + math.acos(np.linalg.norm(r) / (2 * UNLOADED.L))
    assert math.degrees(theta3) - 360 == pytest.approx(-177.74, abs=5e-3)
    assert plant.theta()[2] == pytest.approx(theta3 - 2 * math.pi, abs=1e-9)
    # loop-closure residual: the elbow at L from A_3 along theta_3 is at L from the end effector
    elbow = A3 + UNLOADED.L * np.array([math.cos(plant.theta()[2]), math.sin(plant.theta()[2])])
    assert np.linalg.norm(X0 - elbow) == pytest.approx(UNLOADED.L, rel=1e-9)
    history = []
    for _ in drive_to(plant, (-0.065, 0.0), 2000):
        history.append((plant.theta()[2], plant.absolute_encoders()[0][2]))
    theta3, abs3 = np.array(history).T
    assert theta3.min() < -math.pi - 0.05, 'the motion must carry theta_3 past -pi'
    assert np.abs(np.diff(theta3)).max() < 0.01
    assert abs3.max() > 3.0 and np.all(abs3 <= math.pi)       # the absolute reading jumped to +pi side
    # the unwrapped angle still describes the same link direction as FK/IK
    np.testing.assert_allclose(np.cos(plant.theta()), np.cos(ik(UNLOADED, plant.ground_truth())), atol=1e-12)
    np.testing.assert_allclose(fk(UNLOADED, plant.theta()), plant.ground_truth(), atol=1e-12)


def test_given_reset_then_the_plant_is_back_at_rest_with_zeroed_counters():
    plant = Plant(RIG)
    tau = force_torques(RIG, np.array([0.0, 0.02]), [50.0, 0.0])
    for _ in range(300):
        plant.step(tau)
    plant.reset()
    assert plant.state == (0.0, 0.02, 0.0, 0.0)
    assert plant.ticks == plant.stop_count == plant.saturation_count == 0
    plant.reset(X0=(0.01, 0.0))
    assert plant.ground_truth() == (0.01, 0.0)


@pytest.mark.parametrize('X0', [(0.5, 0.5), (0.0, -0.2)])
def test_given_an_initial_position_outside_the_allowed_workspace_then_workspace_error(X0):
    with pytest.raises(WorkspaceError):
        Plant(RIG, X0=X0)


@pytest.mark.parametrize('rig, atol_m', [
    # without Coulomb friction one RK4 step per tick is converged to rounding
    (RIG.replace(friction__active_coulomb_nm=0.0), 1e-10),
    # the tanh-smoothed Coulomb term (slope c/v_c = 1 N m s/rad at zero joint speed) is stiff:
    # random +-0.5 N m torques leave ~3e-6 m (0.002 px) after 0.2 s; allow 0.005 px
    (RIG, 0.005 / 600.0),
], ids=['no-coulomb', 'rig'])
def test_given_the_same_torques_then_one_and_ten_substeps_agree(rig, atol_m):
    fine = Plant(rig.replace(timing__substeps_per_tick=10))
    coarse = Plant(rig)
    rng = np.random.default_rng(3)
    for _ in range(400):
        tau = tuple(rng.uniform(-0.5, 0.5, 3))
        coarse.step(tau)
        fine.step(tau)
    assert coarse.stop_count == fine.stop_count == 0
    assert np.linalg.norm(np.subtract(coarse.ground_truth(), (0.0, 0.02))) > 1e-3
    np.testing.assert_allclose(coarse.state[:2], fine.state[:2], rtol=0, atol=atol_m)
