"""The joint PID (law: joint_pid): its arithmetic, its modes in the core, that it converges with an
exact belief, and what redundant actuation does to it with a wrong one (measured)."""
import math
from pathlib import Path

import numpy as np
import pytest

from pprobot_model.control_law import ControllerConfig
from pprobot_model.ensemble import run_ensemble
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_model.joint_law import JOINT_DEFAULTS, JointPID, internal_torque_nm, null_direction
from pprobot_model.kinematics import ik, jacobians, passive_angles
from pprobot_model.rig import Rig

ROOT = Path(__file__).resolve().parents[2]
CONSTANT = ROOT / 'config' / 'experiments' / 'constant.yaml'
RIG = Rig.default()


@pytest.fixture(scope='module')
def constant():
    s = load_experiment(CONSTANT)
    return s.replace(controller=s.controller.replace(law='joint_pid'))


def test_given_errors_and_rates_then_the_torque_is_kp_e_plus_ki_z_minus_kd_theta_dot(constant):
    cfg = constant.controller.replace(joint_gains__kp=[2.0, 3.0, 4.0], joint_gains__ki=[1.0, 0.0, 2.0],
                                      joint_gains__kd=[0.1, 0.2, 0.3], limits__torque_limit_nm=1.0)
    pid = JointPID(cfg)
    tau = pid.step((0.1, -0.05, 2 * math.pi - 0.01), (0.0, 0.0, 0.0), (1.0, -1.0, 0.5), 0.01)
    e3 = -0.01                                              # wrapped into (-pi, pi]
    assert pid.integral == pytest.approx((0.001, -0.0005, e3 * 0.01))
    assert tau == pytest.approx((2 * 0.1 + 1 * 0.001 - 0.1, -0.15 + 0.0 + 0.2, 4 * e3 + 2 * e3 * 0.01 - 0.15))
    assert pid.step((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * 3, 0.01)[0] == 1.0          # clipped
    assert pid.damping((1.0, -1.0, 10.0)) == pytest.approx((-0.1, 0.2, -1.0))
    before = pid.integral
    with pytest.raises(ValueError):
        pid.step((math.nan, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, 0.01)
    assert pid.integral == before
    clamped = JointPID(cfg.replace(limits__joint_integral_clamp_rad_s=0.0005))
    clamped.step((0.1, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, 0.01)
    assert clamped.integral[0] == 0.0005
    assert ControllerConfig.from_params({k: v for k, v in cfg.to_params().items()
                                         if k not in JOINT_DEFAULTS}).law == 'visual_pid'


def test_the_null_direction_moves_nothing():
    X = np.array([0.02, 0.035])
    th = ik(RIG, X)
    S, _ = jacobians(RIG, th, passive_angles(RIG, th, X))
    n = null_direction(RIG, X)
    assert np.linalg.norm(S.T @ n) < 1e-12 and np.linalg.norm(n) == pytest.approx(1.0)
    tau = S @ np.array([0.3, -0.2]) + 0.25 * n               # a moving part plus an internal part
    assert internal_torque_nm(RIG, X, tau) == pytest.approx(0.25, abs=1e-12)
    assert internal_torque_nm(RIG, [X, X], [tau, 2 * tau]) == pytest.approx([0.25, 0.5], abs=1e-12)


def test_given_an_exact_belief_then_joint_pid_converges(constant):
    r = run_experiment(constant)
    assert r.modes['running'] > 0.99 * len(r.t_s) and r.faults == 0 and r.stops == 0
    assert r.metrics['steady_state_error_px'] < 0.1          # set-point (76, 54) px, the last 0.5 s of 10 s
    assert r.metrics['settling_time_s'] < 1.0
    # the integral charged against the load and stopped moving: the three set-points agree
    assert np.max(np.abs(r.joint_integral_rad_s[-1] - r.joint_integral_rad_s[-200])) < 1e-4
    assert np.all(r.integral_px_s == 0.0)
    assert internal_torque_nm(RIG, r.X_m[-1], r.tau_nm[-1000:].mean(axis=0)) < 0.005


def test_given_a_wrong_base_joint_then_the_integrals_load_internal_torque_growing_with_the_error(constant):
    """Measured, not assumed: the believed IK gives three set-points the true mechanism cannot
    reach together; the integrals keep growing against each other (no clamp) and the internal
    torque grows with the error and with time, while the image error stays near 1 px."""
    errors = (0.0, 0.001, 0.003, 0.005)
    cases = [constant.replace(controller=constant.controller.replace(belief__base_offset_m=[e, 0, 0, 0, 0, 0]))
             for e in errors]
    runs = run_ensemble(cases, 10.0)
    internal = [internal_torque_nm(RIG, r.final_X_m, r.tail_tau_nm) for r in runs]
    assert all(r.stable for r in runs)
    assert internal[0] < 0.005 and all(b > a for a, b in zip(internal, internal[1:]))
    # small errors: the set-points' disagreement, so the integrals' rate, is linear in the error
    assert 4.0 < internal[-1] / internal[1] < 6.0 and internal[1] > 0.02
    short = run_ensemble(cases[-1:], 5.0)[0]
    assert internal_torque_nm(RIG, short.final_X_m, short.tail_tau_nm) < 0.75 * internal[-1]   # still growing
    # the visual PID ignores the base positions entirely: the same run as with the exact belief
    visual = [c.replace(controller=c.controller.replace(law='visual_pid')) for c in cases[::3]]
    a, b = run_ensemble(visual, 2.0)
    assert a.metrics == b.metrics
