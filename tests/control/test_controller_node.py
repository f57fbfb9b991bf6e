"""controller_node in its own process, driven by fake inputs published from the test.

Modes through waiting -> running -> damping -> running -> fault -> running, observed on
``motor_torques`` and ``/diagnostics`` (in real time: the modes' timeouts are wall-clock time
there); a refused runtime parameter change leaves the old gains in force, bad messages are
rejected and counted by reason, a belief in the controller's section drives its law (in
lockstep, from a stand-in of the lockstep plant: every tick is computed and answered whatever
the host does, so the torques are exact); a bad parameter exits with code 2.
"""
import math
import sys
import threading
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from pprobot_interfaces import (
    ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, CLOCK, DIAGNOSTICS, END_EFFECTOR_PX, JOINT_STATES,
    JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, REFERENCE_PX, SIM_EPOCH_NS, clock_qos, command_qos,
    diagnostics_qos, latched_qos, lockstep_latched_qos, lockstep_qos, make_joint_state,
    ns_to_stamp, pixel_to_point, sensor_qos,
)

from pprobot_model.control_law import PseudoInverses, jacobian_from_angles, rotated_error
from pprobot_model.schedule import ABSOLUTE, DELIVERY


ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
THETA = (-2.0, 0.1, 2.1)          # rad, a regular configuration (S well conditioned)
ALPHA = (-1.2, -1.3, -1.1)
XI = (60.0, 70.0)                 # px, measured
REF = (64.0, 64.0)                # px, reference
L = 0.15


# --- the node in its own process ----------------------------------------------------------

LOCKSTEP = CONFIG / 'lockstep.yaml'


def _schedule():
    from pprobot_model.experiment import core_config, load_experiment
    return core_config(load_experiment(CONFIG / 'experiments' / 'paper_no_integral.yaml',
                                       CONFIG)).schedule()


SCHEDULE = _schedule()
"""The rig's schedule as the controller knows it from config/rig.yaml (absolute, delivery ticks)."""


def controller_argv(*extra_files, fast=True, **params):
    argv = ['controller_node', '--ros-args', '--params-file', CONFIG / 'rig.yaml',
            '--params-file', CONFIG / 'controller.yaml']
    for f in extra_files:
        argv += ['--params-file', f]
    params = {'diagnostics_period_s': 0.2, **({'check_gains_at_start': False} if fast else {}),
              **params}
    for k, v in params.items():
        argv += ['-p', f'{k}:={str(v).lower() if isinstance(v, bool) else v}']
    return argv


def expected_torque(kp):
    """tau = (S^T)^+ K_P Y for constant inputs (zero velocity, K_I = 0)."""
    P = PseudoInverses(jacobian_from_angles(L, THETA, ALPHA))
    Y = rotated_error(REF, XI, 0.0)
    return P.torques((kp[0] * Y[0], kp[1] * Y[1]))


class Feeder:
    """Publishes the controller's inputs from a thread, each stream switchable on and off.

    joint_states every 2 ms (the controller's timeout is 10 ms), joint_states_absolute every
    15 ms, end_effector_px every 5 ms; stamps from the system clock, as the plant's.
    """

    def __init__(self, probe):
        self.pub = {
            'joint_states': probe.publisher(JointState, JOINT_STATES, sensor_qos()),
            'absolute': probe.publisher(JointState, JOINT_STATES_ABSOLUTE, sensor_qos()),
            'vision': probe.publisher(PointStamped, END_EFFECTOR_PX, sensor_qos()),
        }
        self.periods_s = {'joint_states': 0.002, 'absolute': 0.015, 'vision': 0.005}
        self.on = {name: False for name in self.pub}
        self.theta = THETA
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def message(self, name, stamp_ns):
        if name == 'joint_states':
            return make_joint_state(stamp_ns, ACTIVE_JOINTS, position=self.theta)
        if name == 'absolute':
            return make_joint_state(stamp_ns, ALL_JOINTS, position=self.theta + ALPHA)
        return pixel_to_point(XI, stamp_ns, CAMERA_FRAME)

    def _run(self):
        due = {name: 0.0 for name in self.pub}
        while not self._stop.is_set():
            now = time.monotonic()
            for name, pub in self.pub.items():
                if self.on[name] and now >= due[name]:
                    pub.publish(self.message(name, time.time_ns()))
                    due[name] = now + self.periods_s[name]
            time.sleep(0.0005)

    def start(self, **on):
        self.on.update(on)
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class LockstepFeeder(Feeder):
    """A stand-in of the lockstep plant: ticks of simulated time, at most ``rate_hz`` a second.

    Tick ``k`` (stamp ``SIM_EPOCH_NS + k T``) publishes ``/clock``, at a delivery tick the
    tracker's pixel for the exposure ``delivery_ticks`` earlier, at an absolute tick the
    absolute sample, and the incremental sample, on the lockstep QoS (reliable), once the
    controller's subscriptions are matched.  It does not wait for the torques: the controller
    computes each tick once it holds the tick's samples, however late.
    """

    def __init__(self, probe, rate_hz=500.0):
        self.pub = {
            'joint_states': probe.publisher(JointState, JOINT_STATES, lockstep_qos()),
            'absolute': probe.publisher(JointState, JOINT_STATES_ABSOLUTE, lockstep_qos()),
            'vision': probe.publisher(PointStamped, END_EFFECTOR_PX, lockstep_qos()),
        }
        self.clock = probe.publisher(Clock, CLOCK, clock_qos())
        self.schedule = SCHEDULE
        self.period_s = 1.0 / rate_hz
        self.theta = THETA
        self.k = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def stamp_ns(self, k):
        return SIM_EPOCH_NS + k * self.schedule.period_ns

    def _run(self):
        while not all(p.get_subscription_count() for p in self.pub.values()):
            if self._stop.wait(0.05):
                return
        time.sleep(0.2)                                  # let the endpoints' matching settle
        due = time.monotonic()
        while not self._stop.is_set():
            k, stamp = self.k, self.stamp_ns(self.k)
            self.clock.publish(Clock(clock=ns_to_stamp(stamp)))
            flags = self.schedule.events(k)
            if flags & DELIVERY:
                exposure = self.stamp_ns(k - self.schedule.delivery_ticks)
                self.pub['vision'].publish(self.message('vision', exposure))
            if flags & ABSOLUTE:
                self.pub['absolute'].publish(self.message('absolute', stamp))
            self.pub['joint_states'].publish(self.message('joint_states', stamp))
            self.k += 1
            due += self.period_s
            time.sleep(max(0.0, due - time.monotonic()))

    def start(self):
        self._thread.start()
        return self


@pytest.fixture
def rig(ros_probe):
    """The probe, a real-time feeder (not started), and collectors of torques and controller
    diagnostics.  The interpreter's switch interval drops from 5 ms to 0.5 ms meanwhile: the
    feeder's thread shares the GIL with the probe's spinning, and a 5 ms wait for it is half
    the controller's 10 ms encoder timeout."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    probe = ros_probe()
    feeder = Feeder(probe)
    torques = probe.collect(JointState, MOTOR_TORQUES, command_qos())
    diags = probe.collect(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
    ref_pub = probe.publisher(PointStamped, REFERENCE_PX, latched_qos())
    ref_pub.publish(pixel_to_point(REF, time.time_ns(), CAMERA_FRAME))
    yield probe, feeder, torques, diags
    feeder.stop()
    sys.setswitchinterval(interval)


@pytest.fixture
def lockstep_rig(ros_probe):
    """The probe, a lockstep feeder (not started), collectors of every torque and of the
    controller's diagnostics; the set-point is in force from tick 0."""
    probe = ros_probe()
    feeder = LockstepFeeder(probe)
    torques = probe.collect(JointState, MOTOR_TORQUES, lockstep_qos())
    diags = probe.collect(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
    ref_pub = probe.publisher(PointStamped, REFERENCE_PX, lockstep_latched_qos())
    ref_pub.publish(pixel_to_point(REF, SIM_EPOCH_NS, CAMERA_FRAME))
    yield probe, feeder, torques, diags
    feeder.stop()


def control_values(diags, name='pprobot/controller: control'):
    """Key/values of the newest status ``name`` (default the control status), or {}."""
    for array in reversed(diags):
        for status in array.status:
            if status.name == name:
                return {kv.key: kv.value for kv in status.values}
    return {}


def wait_mode(probe, diags, mode, timeout_s=4.0):
    n0 = len(diags)
    ok = probe.spin_until(lambda: len(diags) > n0 and control_values(diags).get('mode') == mode,
                          timeout_s)
    return ok, control_values(diags)


def set_params(probe, **values):
    """Call /pprobot/controller/set_parameters; returns the list of SetParametersResult."""
    client = probe.node.create_client(SetParameters, '/pprobot/controller/set_parameters')
    assert client.wait_for_service(timeout_sec=5.0)
    req = SetParameters.Request()
    for name, value in values.items():
        req.parameters.append(Parameter(name=name.replace('__', '.'), value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=list(value))))
    future = client.call_async(req)
    assert probe.spin_until(future.done, 5.0)
    probe.node.destroy_client(client)
    return future.result().results


def latest_torque(probe, torques, after=0):
    assert probe.spin_until(lambda: len(torques) > after + 20, 3.0)
    return tuple(torques[-1].effort)


def first_torque(probe, torques, predicate, timeout_s=3.0):
    """The first torque (a tuple) of those received so far and within ``timeout_s`` for which
    ``predicate`` holds, or None."""
    found, seen = [], [0]

    def check():
        for m in torques[seen[0]:]:
            if predicate(tuple(m.effort)):
                found.append(tuple(m.effort))
                return True
        seen[0] = len(torques)
        return False
    probe.spin_until(check, timeout_s)
    return found[0] if found else None


def settled_torque(probe, torques, expected):
    """In lockstep: wait until the newest torque is ``expected`` (ticks computed earlier may
    still be on their way) and check that the next 20 are it too; returns it."""
    assert probe.spin_until(lambda: torques and tuple(torques[-1].effort) == expected, 5.0), \
        (torques[-1].effort if torques else None, expected)
    n = len(torques)
    latest_torque(probe, torques, n)
    assert all(tuple(m.effort) == expected for m in torques[n:]), [m.effort for m in torques[n:]]
    return tuple(torques[-1].effort)


def test_given_inputs_come_and_go_then_waiting_running_damping_running_fault_running(
        node_procs, rig):
    probe, feeder, torques, diags = rig
    proc = node_procs(controller_argv(), name='controller')
    feeder.start(joint_states=True, absolute=True)
    ok, values = wait_mode(probe, diags, 'waiting', 8.0)
    assert ok, node_procs.log(proc)
    probe.spin_until(lambda: False, 0.3)
    assert torques == []                                  # waiting publishes nothing

    feeder.on['vision'] = True
    ok, values = wait_mode(probe, diags, 'running')
    assert ok, values
    assert values['transitions_waiting_to_running'] == '1'
    # eq. 44 with a 4 px / 6 px error; not necessarily the newest torque: a late sample of the
    # feeder may already have sent the loop to damping (zero torque at rest)
    tau = first_torque(probe, torques, lambda tau: max(abs(t) for t in tau) > 0.1)
    assert tau is not None, [m.effort for m in torques[-5:]]
    assert list(torques[-1].name) == list(ACTIVE_JOINTS)
    # the loop's start (what pprobot report takes as t = 0): the first torque's stamp
    first_ns = torques[0].header.stamp.sec * 10**9 + torques[0].header.stamp.nanosec
    start_ns = int(control_values(diags, 'pprobot/controller: loop')['loop_start_stamp_ns'])
    assert 0 < start_ns <= first_ns < start_ns + 500_000_000

    # the feeder is a Python thread of a busy test process: a late sample may cause an extra
    # damping or fault episode, so transitions are checked as increments, summed over the
    # modes they may come from
    def count(*keys):
        return sum(int(values[k]) for k in keys)
    into_running = ('transitions_damping_to_running', 'transitions_fault_to_running')
    into_fault = ('transitions_running_to_fault', 'transitions_damping_to_fault')
    into_damping = ('transitions_running_to_damping', 'transitions_fault_to_damping',
                    'transitions_waiting_to_damping')

    feeder.on['vision'] = False
    damped = count(*into_damping)
    ok, values = wait_mode(probe, diags, 'damping')
    assert ok, values
    n = len(torques)
    assert latest_torque(probe, torques, n) == (0.0, 0.0, 0.0)    # at rest: -K_D Xdot = 0
    assert count(*into_damping) > damped, values

    feeder.on['vision'] = True
    recovered = count(*into_running)
    ok, values = wait_mode(probe, diags, 'running')
    assert ok and count(*into_running) > recovered, values

    feeder.on['joint_states'] = False
    faults = count(*into_fault)
    ok, values = wait_mode(probe, diags, 'fault')
    assert ok and count(*into_fault) > faults, values
    assert float(values['joint_states_age_ms']) > 10.0
    n = len(torques)
    assert latest_torque(probe, torques, n) == (0.0, 0.0, 0.0)

    feeder.on['joint_states'] = True
    out_of_fault = ('transitions_fault_to_running', 'transitions_fault_to_damping')
    recovered = count(*out_of_fault)
    ok, values = wait_mode(probe, diags, 'running')
    assert ok and count(*out_of_fault) > recovered, values
    assert values['transitions_waiting_to_running'] == '1'
    assert all(math.isfinite(t) for m in torques for t in m.effort)
    assert node_procs.stop(proc) == 0, node_procs.log(proc)


def test_given_a_refused_gain_change_then_the_old_gains_stay_and_the_reason_is_returned(
        node_procs, lockstep_rig):
    probe, feeder, torques, diags = lockstep_rig
    proc = node_procs(controller_argv(CONFIG / 'experiments' / 'paper_no_integral.yaml', LOCKSTEP),
                      name='controller')
    feeder.start()
    assert wait_mode(probe, diags, 'running', 8.0)[0], node_procs.log(proc)
    before = settled_torque(probe, torques, pytest.approx(expected_torque((0.22, 0.22)), rel=1e-9))

    n0 = len(torques)
    for bad, why in (([-0.1, 0.22], 'gains.kp'), ([0.22], 'expected 2 values'),
                     ([math.nan, 0.22], 'finite')):
        (result,) = set_params(probe, gains__kp=bad)
        assert not result.successful and 'gains.kp' in result.reason and why in result.reason, \
            result.reason
    latest_torque(probe, torques, len(torques))
    assert all(tuple(m.effort) == before for m in torques[n0:])      # every tick: the old gains
    values = control_values(diags)
    assert wait_mode(probe, diags, 'running')[1]['refused_parameter_changes'] == '3'
    assert values['kp'] == '[0.22, 0.22]'

    (result,) = set_params(probe, gains__kp=[0.44, 0.44])
    assert result.successful, result.reason
    settled_torque(probe, torques, pytest.approx(expected_torque((0.44, 0.44)), rel=1e-9))
    assert node_procs.stop(proc) == 0, node_procs.log(proc)


def test_given_bad_messages_then_they_are_rejected_and_counted_by_reason(node_procs, lockstep_rig):
    probe, feeder, torques, diags = lockstep_rig
    proc = node_procs(controller_argv(LOCKSTEP), name='controller')
    feeder.start()
    assert wait_mode(probe, diags, 'running', 8.0)[0], node_procs.log(proc)
    js = feeder.pub['joint_states']
    now = feeder.stamp_ns(feeder.k)
    bad = [make_joint_state(now, ACTIVE_JOINTS, position=(math.nan, 0.0, 0.0)),
           make_joint_state(now, ('theta1', 'theta2', 'thetaX'), position=THETA)]
    short = make_joint_state(now, ACTIVE_JOINTS, position=THETA)
    short.position = [0.0, 0.0]
    bad.append(short)
    for msg in bad:
        js.publish(msg)
    feeder.pub['vision'].publish(pixel_to_point((math.inf, 3.0), now, CAMERA_FRAME))
    expected = {'rejected_joint_states_non_finite': '1', 'rejected_joint_states_missing_name': '1',
                'rejected_joint_states_wrong_length': '1', 'rejected_vision_non_finite': '1'}
    ok = probe.spin_until(
        lambda: all(control_values(diags).get(k) == v for k, v in expected.items()), 3.0)
    assert ok, control_values(diags)
    values = control_values(diags)
    # the state in one short line (pytest cuts a long dict): mode, ages, the lockstep counters
    state = {k: v for k, v in values.items() if k == 'mode' or k.endswith('_age_ms')
             or k.startswith(('lockstep_', 'transitions_'))}
    assert values['mode'] == 'running' and values['transitions_waiting_to_running'] == '1', \
        ' '.join(f'{k}={v}' for k, v in state.items())
    assert all(math.isfinite(t) for m in torques for t in m.effort)
    assert 'dropped' in node_procs.log(proc) and 'non_finite' in node_procs.log(proc)
    assert node_procs.stop(proc) == 0, node_procs.log(proc)


def test_given_the_defaults_then_the_proposition_2_verdict_is_logged_with_its_numbers(
        node_procs, rig):
    probe, feeder, torques, diags = rig
    proc = node_procs(controller_argv(fast=False), name='controller')
    assert probe.spin_until(lambda: 'Proposition 2' in node_procs.log(proc), 20.0), \
        node_procs.log(proc)
    log = node_procs.log(proc)
    assert 'eq. 47 lambda_min(K_D) = 0.004' in log and 'FAILS' in log
    assert 'eq. 48 lambda_min(K_P) = 0.22' in log and ': holds' in log
    assert node_procs.stop(proc) == 0, node_procs.log(proc)


@pytest.mark.parametrize('content, name', [
    ('gains:\n      kp: [0.22]', 'gains.kp'),
    ('gains:\n      kd: [0.0, 0.004]', 'gains.kd'),
    ('vision_timeout_frames: 0', 'vision_timeout_frames'),
    ('saturation:\n      function: cubic', 'saturation.function'),
])
def test_given_a_bad_parameter_file_then_exit_2_naming_the_parameter(node_procs, tmp_path,
                                                                      content, name):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(f'/**/controller:\n  ros__parameters:\n    {content}\n')
    proc = node_procs(controller_argv(bad), name='controller')
    assert node_procs.wait(proc, 30) == 2
    assert node_procs.log(proc).startswith(f'controller: {name}:'), node_procs.log(proc)


def test_given_a_misspelt_name_in_its_section_then_exit_2_naming_file_section_and_nearest_name(
        node_procs, tmp_path):
    """The graph-wide registry: ROS would ignore ``gains.kpp`` and run with the file's K_P."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/controller:\n  ros__parameters:\n    gains:\n      kpp: [0.22, 0.22]\n')
    proc = node_procs(controller_argv(bad), name='controller')
    assert node_procs.wait(proc, 30) == 2
    assert node_procs.log(proc).splitlines() == [
        f"controller: {bad}: section /**/controller: unknown parameter 'gains.kpp' (not declared "
        'by the controller); nearest: gains.kp'], node_procs.log(proc)


def test_given_an_unreadable_parameter_file_then_exit_2(node_procs, tmp_path):
    bad = tmp_path / 'broken.yaml'
    bad.write_text('/**/controller:\n  ros__parameters:\n    gains: [unclosed\n')
    proc = node_procs(controller_argv(bad), name='controller')
    assert node_procs.wait(proc, 30) == 2
    assert '\ncontroller: cannot start: ' in '\n' + node_procs.log(proc), node_procs.log(proc)
    assert 'broken.yaml' in node_procs.log(proc)


BELIEF_OVERLAY = '''/**/controller:
  ros__parameters:
    law: LAW
    geometry: {link_length_m: 0.16}
    camera: {rotation_rad: 0.2, optical_axis_m: [0.004, 0.02]}
    joint_gains: {kp: [0.3, 0.3, 0.3], ki: [0.0, 0.0, 0.0], kd: [0.0, 0.0, 0.0]}
/**:
  ros__parameters:
    camera: {rotation_rad: 0.5}
'''


@pytest.mark.parametrize('law', ['visual_pid', 'joint_pid'])
def test_given_a_belief_in_the_controller_section_then_its_law_uses_it_and_not_a_later_slash_star_star(
        node_procs, lockstep_rig, tmp_path, law):
    """The node declares the rig names it believes: its own section wins over /** (even a /**
    given later), and the torque is the law's with that belief (constant inputs, no integral)."""
    from pprobot_model.experiment import load_experiment
    probe, feeder, torques, diags = lockstep_rig
    overlay = tmp_path / 'belief.yaml'
    # in the file's controller section: a -p override is a /** value, below controller.yaml's own
    overlay.write_text(BELIEF_OVERLAY.replace('LAW', law))
    proc = node_procs(controller_argv(CONFIG / 'experiments' / 'paper_no_integral.yaml', overlay,
                                      LOCKSTEP), name='controller')
    feeder.start()
    assert wait_mode(probe, diags, 'running', 8.0)[0], node_procs.log(proc)
    # the same files offline: the belief the node must hold (L 0.16, beta 0.2, O_x 4 mm)
    setup = load_experiment(overlay, CONFIG)
    belief = setup.controller.belief
    assert setup.controller.law == law and setup.rig['camera.rotation_rad'] == 0.5
    assert (belief.proximal_m[0], belief.rotation_rad, belief.optical_axis_m[0]) == (0.16, 0.2, 0.004)
    if law == 'visual_pid':
        P = PseudoInverses(jacobian_from_angles(0.16, THETA, ALPHA))
        Y = rotated_error(REF, XI, 0.2)
        expected = P.torques((0.22 * Y[0], 0.22 * Y[1]))
    else:
        from pprobot_model.joint_law import JointPID
        expected = JointPID(setup.controller).step(belief.joint_setpoint(REF), THETA, (0.0,) * 3, 5e-4)
        assert 0.1 < max(abs(x) for x in expected) < 2.5      # not at the clip
    settled_torque(probe, torques, pytest.approx(expected, rel=1e-9))
    assert node_procs.stop(proc) == 0, node_procs.log(proc)
