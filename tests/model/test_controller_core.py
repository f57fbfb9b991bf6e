"""ControllerCore (ROS-free): the law against pprobot_model, every mode transition, velocity
from stamps, finite torques, configuration swaps; and the DeadlineClock on a fake clock."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_model.controller_core import (CORE_DEFAULTS, DAMPING, FAULT, MODES, RUNNING,
                                             WAITING, ControllerCore, CoreConfig)
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_model.params import ParameterError, merge_params_files
from pprobot_model.plant import Plant
from pprobot_model.reference import Reference

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
T_NS = 500_000          # 0.5 ms
MS = 1_000_000

# a regular configuration of the default rig (end effector near the image centre)
THETA = (-2.0, 0.1, 2.1)
ALPHA = (-1.2, -1.3, -1.1)


def params(*extra_files, **overrides):
    files = [CONFIG / 'rig.yaml', CONFIG / 'controller.yaml', *extra_files]
    p = merge_params_files(files, 'controller')
    p.update({k.replace('__', '.'): v for k, v in overrides.items()})
    return p


_BASE = CoreConfig.from_params(params())


def make_core(*extra_files, **overrides) -> ControllerCore:
    if not extra_files and not overrides:
        return ControllerCore(_BASE)
    return ControllerCore(CoreConfig.from_params(params(*extra_files, **overrides)))


def feed_all(core, now_ns, theta=THETA, alpha=ALPHA, Xi=(60.0, 70.0), ref=(64.0, 64.0)):
    """One sample of every input, all stamped and taken at ``now_ns``."""
    core.joint_state(theta, now_ns, now_ns)
    core.absolute(theta, alpha, now_ns, now_ns)
    core.vision(Xi, now_ns, now_ns)
    core.reference(ref, now_ns, now_ns)


# --- configuration ---------------------------------------------------------------------------

def test_given_the_base_files_then_the_paper_gains_and_the_documented_defaults():
    cfg = CoreConfig.from_params(params())
    assert cfg.law.kp == (0.22, 0.22) and cfg.law.ki == (0.176, 0.156) and cfg.law.kd == (0.004, 0.004)
    assert cfg.control_period_s == 0.0005 and cfg.vision_period_s == 0.005
    assert cfg.vision_timeout_frames == CORE_DEFAULTS['vision_timeout_frames'] == 3
    assert cfg.vision_timeout_s == pytest.approx(0.015)


@pytest.mark.parametrize('name, value', [
    ('gains.kp', [0.22]), ('gains.kd', [0.0, 0.004]), ('gains.ki', [math.nan, 0.1]),
    ('vision_timeout_frames', 0), ('joint_state_timeout_s', -1.0), ('timing.control_period_s', 0.0),
])
def test_given_a_bad_value_then_the_error_names_the_parameter(name, value):
    with pytest.raises(ParameterError) as info:
        CoreConfig.from_params(params(**{name.replace('.', '__'): value}))
    assert str(info.value).startswith(name)


# --- the law is pprobot_model's -----------------------------------------------------------------

def eq44_S(L, theta, alpha):
    """S of eq. 11 written out: row i = (cos psi_i, sin psi_i) / (L sin alpha_i), psi = theta + alpha."""
    psi = np.add(theta, alpha)
    return np.stack([np.cos(psi), np.sin(psi)], axis=1) / (L * np.sin(alpha))[:, None]


def eq44_torque(L, theta, alpha, Y, z, theta_dot, kp, ki, kd, limit):
    """tau = (S^T)^+ [K_P Y + K_I z - K_D S^+ theta_dot], clipped (numpy's pseudo-inverses)."""
    S = eq44_S(L, theta, alpha)
    u = np.diag(kp) @ Y + np.diag(ki) @ z - np.diag(kd) @ (np.linalg.pinv(S) @ theta_dot)
    return np.clip(np.linalg.pinv(S.T) @ u, -limit, limit)


@pytest.mark.parametrize('beta', [0.0, 0.3])
def test_given_the_same_inputs_then_the_torques_of_eq_44_computed_here(beta):
    """The core against eq. 44 written out in the test: Y = R(beta)^T (Xi* - Xi), forward-Euler
    integral of eps tanh(Y/eps), Xdot from the backward difference of the stamped angles."""
    core = make_core(camera__rotation_rad=beta)
    L, eps, limit = 0.15, 1.0, 2.5
    kp, ki, kd = (0.22, 0.22), (0.176, 0.156), (0.004, 0.004)
    R = np.array([[math.cos(beta), -math.sin(beta)], [math.sin(beta), math.cos(beta)]])
    ref = np.array([64.0, 64.0])
    rng = np.random.default_rng(3)
    theta = np.array(THETA)
    core.absolute(THETA, ALPHA, 1, 1)
    core.reference(tuple(ref), 1, 1)
    z, last, peak = np.zeros(2), None, 0.0
    for k in range(1, 200):
        now = k * T_NS
        theta = theta + rng.normal(0.0, 1e-4, 3)
        Xi = ref + rng.normal(0.0, 5.0, 2)
        core.joint_state(tuple(theta), now, now)
        core.vision(tuple(Xi), now, now)
        if k % 30 == 0:      # the 15 ms absolute encoders: same angles, S unchanged
            core.absolute(THETA, ALPHA, now, now)
        theta_dot = np.zeros(3) if last is None else (theta - last) / 0.0005
        last = theta
        Y = R.T @ (ref - Xi)
        z = z + eps * np.tanh(Y / eps) * 0.0005
        expected = eq44_torque(L, THETA, ALPHA, Y, z, theta_dot, kp, ki, kd, limit)
        got = core.tick(now, 0.0005)
        assert core.mode == RUNNING
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)
        peak = max(peak, np.abs(expected).max())
    assert peak > 0.1 and np.abs(z).max() > 1e-3


def run_core_loop(setup, duration_s):
    """run_experiment's loop (same plant, timing, reference) with ControllerCore as the controller."""
    rig = setup.rig
    T = rig['timing.control_period_s']
    n = int(round(duration_s / T))
    vision_every = int(round(rig['timing.vision_period_s'] / T))
    delay = int(round(rig['timing.vision_delay_s'] / T))
    abs_every = int(round(rig['timing.absolute_period_s'] / T))
    plant = Plant(rig)
    core = ControllerCore(CoreConfig.from_params({
        **setup.controller.to_params(), 'timing.control_period_s': T,
        'timing.vision_period_s': rig['timing.vision_period_s']}))
    ref = Reference(setup.reference)
    pending, taus, modes = [], [], []
    last_ref = None
    for k in range(n):
        now = k * T_NS + 10**9        # a nonzero clock origin, as a ROS stamp would be
        xr = ref.at(k * T)
        if xr != last_ref:
            core.reference(xr, now, now)
            last_ref = xr
        core.joint_state(plant.incremental_encoders(), now, now)
        if k % abs_every == 0:
            core.absolute(*plant.absolute_encoders(), now, now)
        if k % vision_every == 0:
            pending.append((k + delay, plant.image_px(), now))
        while pending and pending[0][0] <= k:
            _, xi, stamp = pending.pop(0)
            core.vision(xi, stamp, now)
        tau = core.tick(now, T)
        modes.append(core.mode)
        tau = (0.0, 0.0, 0.0) if tau is None else tau
        taus.append(plant.step(tau).tau_applied)
    return np.array(taus), modes, core


def test_given_the_offline_experiment_timing_then_the_same_trajectory_as_run_experiment():
    setup = load_experiment(CONFIG / 'experiments' / 'paper.yaml').replace(vision_noise_px=0.0)
    duration = 3.0       # covers the first reference changes (0.2/0.4 Hz square waves: 1.25, 2.5 s)
    offline = run_experiment(setup, duration)
    taus, modes, core = run_core_loop(setup, duration)
    np.testing.assert_allclose(taus, offline.tau_nm, rtol=0, atol=1e-12)
    np.testing.assert_allclose(core.pid.integral, offline.integral_px_s[-1], rtol=0, atol=1e-12)
    # waiting for the first (delayed) vision sample, then running throughout
    assert modes[0] == WAITING and set(modes) == {WAITING, RUNNING}
    assert core.transitions['waiting_to_running'] == 1 and np.abs(taus).max() > 0.1


# --- modes -----------------------------------------------------------------------------------

@pytest.mark.parametrize('missing', ['joint_states', 'absolute', 'vision', 'reference'])
def test_given_one_input_never_arrived_then_waiting_and_nothing_to_publish(missing):
    core = make_core()
    for k in range(1, 50):
        now = k * T_NS
        if missing != 'joint_states':
            core.joint_state(THETA, now, now)
        if missing != 'absolute':
            core.absolute(THETA, ALPHA, now, now)
        if missing != 'vision':
            core.vision((60.0, 60.0), now, now)
        if missing != 'reference':
            core.reference((64.0, 64.0), now, now)
        assert core.tick(now, 0.0005) is None
    assert core.mode == WAITING and core.counters['ticks_waiting'] == 49
    assert sum(core.transitions.values()) == 0


def test_given_all_inputs_then_running_with_a_nonzero_torque():
    core = make_core()
    feed_all(core, T_NS)
    tau = core.tick(T_NS, 0.0005)
    assert core.mode == RUNNING and core.transitions['waiting_to_running'] == 1
    assert max(abs(t) for t in tau) > 1e-3


def test_given_vision_stops_then_damping_after_the_timeout_and_running_on_fresh_vision():
    core = make_core()
    t0 = 10 * MS
    feed_all(core, t0)
    core.tick(t0, 0.0005)
    timeout_ns = 15 * MS      # 3 frames of 5 ms
    k = 1
    while k * T_NS <= timeout_ns:        # the encoders keep coming, vision does not
        now = t0 + k * T_NS
        core.joint_state((THETA[0] + 1e-5 * k, THETA[1], THETA[2]), now, now)
        core.tick(now, 0.0005)
        assert core.mode == RUNNING, k
        k += 1
    integral = core.pid.integral
    now = t0 + k * T_NS
    core.joint_state((THETA[0] + 1e-5 * k, THETA[1], THETA[2]), now, now)
    tau = core.tick(now, 0.0005)
    assert core.mode == DAMPING and core.transitions['running_to_damping'] == 1
    # eq. 44 with K_P = K_I = 0 from the inputs: theta_dot = (1e-5 rad / 0.5 ms, 0, 0), S from the
    # absolute sample; the integral is frozen
    expected = eq44_torque(0.15, THETA, ALPHA, np.zeros(2), np.zeros(2), np.array([0.02, 0.0, 0.0]),
                           (0.0, 0.0), (0.0, 0.0), (0.004, 0.004), 2.5)
    np.testing.assert_allclose(tau, expected, rtol=1e-9, atol=1e-15)
    assert np.abs(expected).max() > 1e-7          # K_D = 0.004 is tiny: about 8e-7 N m
    for j in range(1, 20):
        now += T_NS
        core.joint_state(THETA, now, now)
        core.tick(now, 0.0005)
    assert core.pid.integral == integral
    core.vision((60.0, 70.0), now - 5 * MS, now)
    core.tick(now, 0.0005)
    assert core.mode == RUNNING and core.transitions['damping_to_running'] == 1
    assert core.pid.integral != integral


@pytest.mark.parametrize('stale, timeout_ms', [('joint_states', 10), ('absolute', 50)])
def test_given_an_encoder_stream_stops_then_fault_with_zero_torque_then_recovery(stale, timeout_ms):
    core = make_core()
    t0 = 10 * MS
    feed_all(core, t0)
    assert core.tick(t0, 0.0005) != (0.0, 0.0, 0.0)
    last_ok = None
    k = 1
    while True:
        now = t0 + k * T_NS
        if stale != 'joint_states':
            core.joint_state(THETA, now, now)
        if stale != 'absolute':
            core.absolute(THETA, ALPHA, now, now)
        core.vision((60.0, 70.0), now, now)
        tau = core.tick(now, 0.0005)
        if core.mode != RUNNING:
            break
        last_ok = now
        k += 1
    assert core.mode == FAULT and tau == (0.0, 0.0, 0.0)
    assert last_ok - t0 <= timeout_ms * MS < now - t0
    integral = core.pid.integral
    core.tick(now + T_NS, 0.0005)
    assert core.pid.integral == integral and core.mode == FAULT
    now += 2 * T_NS
    feed_all(core, now)
    assert core.tick(now, 0.0005) != (0.0, 0.0, 0.0)
    assert core.mode == RUNNING
    assert core.transitions['running_to_fault'] == 1 and core.transitions['fault_to_running'] == 1


@pytest.mark.parametrize('alpha', [(-1.2, 0.0, -1.1), (-1.2, -1e-9, -1.1), (5e-324, -1.3, -1.1)])
def test_given_a_singular_S_then_fault_until_a_regular_sample(alpha):
    core = make_core()
    feed_all(core, T_NS, alpha=alpha)
    assert core.P is None and core.counters['singular_samples'] == 1 and core.singular_reason
    assert core.tick(T_NS, 0.0005) == (0.0, 0.0, 0.0) and core.mode == FAULT
    assert core.transitions['waiting_to_fault'] == 1
    core.absolute(THETA, ALPHA, 2 * T_NS, 2 * T_NS)
    core.tick(2 * T_NS, 0.0005)
    assert core.mode == RUNNING and core.transitions['fault_to_running'] == 1


def test_given_vision_stale_while_encoders_stale_then_fault_wins_and_recovery_goes_to_damping():
    core = make_core()
    feed_all(core, MS)
    core.tick(MS, 0.0005)
    now = MS + 60 * MS
    core.tick(now, 0.0005)
    assert core.mode == FAULT
    core.joint_state(THETA, now, now)
    core.absolute(THETA, ALPHA, now, now)
    core.tick(now, 0.0005)
    assert core.mode == DAMPING and core.transitions['fault_to_damping'] == 1
    core.vision((64.0, 64.0), now, now)
    core.tick(now, 0.0005)
    assert core.mode == RUNNING
    every = {f'{a}_to_{b}' for a in MODES for b in MODES if a != b}
    assert set(core.transitions) == every


# --- velocity from stamps --------------------------------------------------------------------

def test_given_jittered_delivery_and_uneven_stamps_then_the_velocity_of_the_stamps():
    core = make_core()
    rate = np.array([0.5, -1.0, 2.0])            # rad/s
    stamps = np.cumsum([T_NS + d for d in (0, 123_000, -200_000, 50_000, 0, 310_000, -90_000)])
    arrivals = [stamps[0], stamps[2], stamps[2], stamps[3], stamps[6], stamps[6], stamps[6]]
    for stamp, arrival in zip(stamps, arrivals):
        core.joint_state(tuple(np.array(THETA) + rate * stamp * 1e-9), int(stamp), int(arrival))
    np.testing.assert_allclose(core.theta_dot, rate, rtol=1e-9)


def test_given_a_duplicate_stamp_then_ignored_and_a_backward_stamp_then_restarted():
    core = make_core()
    core.joint_state((0.0, 0.0, 0.0), 1_000_000, 1_000_000)
    core.joint_state((1e-3, 0.0, 0.0), 1_500_000, 1_500_000)
    assert core.theta_dot[0] == pytest.approx(2.0)
    core.joint_state((5.0, 0.0, 0.0), 1_500_000, 1_600_000)      # same stamp: a repeat
    assert core.theta_dot[0] == pytest.approx(2.0) and core.counters['duplicate_stamps'] == 1
    core.joint_state((0.3, 0.0, 0.0), 200_000, 2_000_000)        # publisher restarted
    assert core.theta_dot == (0.0, 0.0, 0.0) and core.counters['stamp_resets'] == 1
    core.joint_state((0.3005, 0.0, 0.0), 700_000, 2_500_000)
    assert core.theta_dot[0] == pytest.approx(1.0)


def test_given_a_cutoff_then_a_first_order_low_pass_of_the_differences_over_the_stamp_intervals():
    """theta_dot_k = theta_dot_{k-1} + a (raw_k - theta_dot_{k-1}), a = 1 - exp(-2 pi f_c dt_k), raw the backward
    difference over the stamp interval: the exact discretisation of 1/(1 + s/(2 pi f_c))."""
    fc = 50.0
    core = make_core(velocity__filter_cutoff_hz=fc)
    rng = np.random.default_rng(1)
    stamp, theta = 10**9, np.zeros(3)
    expected, last = np.zeros(3), None
    for _ in range(100):
        dt_ns = int(rng.integers(300_000, 700_000))
        stamp += dt_ns
        theta = theta + rng.normal(0, 1e-3, 3)
        core.joint_state(tuple(theta), stamp, stamp)
        if last is not None:
            a = 1.0 - math.exp(-2.0 * math.pi * fc * dt_ns * 1e-9)
            expected = expected + a * ((theta - last) / (dt_ns * 1e-9) - expected)
        last = theta
        np.testing.assert_allclose(core.theta_dot, expected, rtol=1e-9, atol=1e-12)
    assert np.abs(expected).max() > 0.1


def test_given_a_constant_rate_then_the_low_pass_converges_to_it_with_the_time_constant():
    """The limit case: a ramp through a 10 Hz low-pass reaches 1 - e^-1 of its rate after 1/(2 pi 10) s."""
    core = make_core(velocity__filter_cutoff_hz=10.0)
    rate, tau_s = np.array([1.0, -2.0, 0.5]), 1.0 / (2 * math.pi * 10.0)
    n = int(round(tau_s / 0.0005))
    for k in range(n + 1):
        core.joint_state(tuple(rate * k * 0.0005), k * T_NS + T_NS, k * T_NS + T_NS)
    np.testing.assert_allclose(core.theta_dot, rate * (1 - math.exp(-n * 0.0005 / tau_s)), rtol=1e-9)
    np.testing.assert_allclose(core.theta_dot, rate * (1 - math.exp(-1)), rtol=0.01)


# --- never a non-finite torque ---------------------------------------------------------------

angles = st.floats(-10.0, 10.0, allow_nan=False)
pixels = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(theta=st.tuples(angles, angles, angles), alpha=st.tuples(angles, angles, angles),
       Xi=st.tuples(pixels, pixels), ref=st.tuples(pixels, pixels),
       step=st.tuples(angles, angles, angles), dt_ns=st.integers(1, 10**8))
def test_given_any_finite_inputs_then_the_torque_is_finite_and_bounded(theta, alpha, Xi, ref, step, dt_ns):
    core = make_core()
    feed_all(core, 10**9, theta=theta, alpha=alpha, Xi=Xi, ref=ref)
    now = 10**9 + dt_ns
    core.joint_state(tuple(t + s for t, s in zip(theta, step)), now, now)
    for k in range(3):
        tau = core.tick(now + k, 0.0005)
        assert tau is not None and all(math.isfinite(t) for t in tau)
        assert max(abs(t) for t in tau) <= core.config.law.torque_limit_nm


def test_given_a_nonpositive_dt_then_a_value_error():
    core = make_core()
    with pytest.raises(ValueError, match='dt_s'):
        core.tick(0, 0.0)


# --- configuration swaps ---------------------------------------------------------------------

def test_given_new_gains_between_ticks_then_the_integral_is_kept_and_the_torque_follows():
    core = make_core(gains__ki=[0.0, 0.0])
    feed_all(core, T_NS)
    tau1 = core.tick(T_NS, 0.0005)
    core.configure(CoreConfig.from_params(params(gains__ki=[0.0, 0.0], gains__kp=[0.44, 0.44])))
    tau2 = core.tick(2 * T_NS, 0.0005)
    np.testing.assert_allclose(tau2, 2.0 * np.array(tau1), rtol=1e-12)


def test_given_a_new_link_length_then_S_is_rebuilt_from_the_last_absolute_sample():
    core = make_core()
    feed_all(core, T_NS)
    S_before = core.P.S
    core.configure(CoreConfig.from_params(params(geometry__link_length_m=0.30)))
    np.testing.assert_allclose(np.array(core.P.S), np.array(S_before) / 2.0, rtol=1e-12)
    core.configure(CoreConfig.from_params(params(limits__min_jacobian_conditioning=0.999)))
    assert core.P is None
    core.tick(2 * T_NS, 0.0005)
    assert core.mode == FAULT


def test_reset_goes_back_to_waiting():
    core = make_core()
    feed_all(core, T_NS)
    core.tick(T_NS, 0.0005)
    core.reset()
    assert core.mode == WAITING and core.tick(2 * T_NS, 0.0005) is None and core.pid.integral == (0.0, 0.0)


# --- DeadlineClock ---------------------------------------------------------------------------

# --- ROS-free ----------------------------------------------------------------------------------

def test_the_core_imports_without_ros():
    code = '''
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('rclpy', 'rcl_interfaces', 'sensor_msgs', 'geometry_msgs',
                                  'diagnostic_msgs', 'builtin_interfaces', 'pprobot_interfaces'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
import pprobot_model.controller_core
print('ok')
'''
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'ok'
