"""plant_node in its own process: streams, stamps, watchdog, rejections, drift, parameters.

The node runs with its own ROS_DOMAIN_ID (the ``ros_env`` / ``node_procs`` fixtures); the test
process polls raw subscriptions with ``take_message`` and uses the middleware's receive stamps,
so a slow test process does not distort what it measures.  Rates are checked generously (the
2-core machine is shared); the real figures come from ``bench/plant.py``.
"""
import math
import os
import statistics
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header

from pprobot_interfaces import (
    ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, CAMERA_IMAGE, DIAGNOSTICS, GROUND_TRUTH,
    IMAGE_ENCODING, JOINT_STATES, JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, NAMESPACE, PLANT_NODE,
    ROBOT_FRAME, command_qos, diagnostic_name, diagnostics_qos, ns_to_stamp,
    stamp_to_ns,
)
from pprobot_model import Rig

pytestmark = pytest.mark.node

ROOT = Path(__file__).resolve().parents[2]
RIG_YAML = ROOT / 'config' / 'rig.yaml'
T_NS = 500_000
STREAMS = {'joint_states': (JointState, JOINT_STATES), 'ground_truth': (PointStamped, GROUND_TRUTH),
           'absolute': (JointState, JOINT_STATES_ABSOLUTE), 'image': (Image, CAMERA_IMAGE)}


def _yaml(tmp_path, name, body):
    path = tmp_path / name
    path.write_text(body)
    return path


def _zero_load(tmp_path):
    return _yaml(tmp_path, 'zero_load.yaml', '/**/plant:\n  ros__parameters:\n    load:\n'
                                             '      active_torque_nm: [0.0, 0.0, 0.0]\n')


class Plant:
    """A started plant_node and a probe polling its streams (raw, with receive stamps)."""

    def __init__(self, node_procs, ros_probe, tmp_path, *params, zero_load=True):
        argv = ['plant_node', '--ros-args', '--params-file', RIG_YAML]
        if zero_load:
            argv += ['--params-file', _zero_load(tmp_path)]
        for p in params:
            argv += ['-p', p]
        self.procs = node_procs
        self.proc = node_procs(argv, name='plant')
        self.probe = ros_probe()
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.BEST_EFFORT)
        node = self.probe.node
        self.subs = {name: node.create_subscription(t, topic, lambda m: None, deep, raw=True)
                     for name, (t, topic) in STREAMS.items()}
        self.diag_sub = node.create_subscription(DiagnosticArray, DIAGNOSTICS, lambda m: None,
                                                 diagnostics_qos())
        self.torques = node.create_publisher(JointState, MOTOR_TORQUES, command_qos())
        self.received = {name: [] for name in STREAMS}   # (receive ns, sequence number, bytes)
        self.diagnostics = []                            # (receive wall ns, DiagnosticArray)
        assert self.poll_until(lambda: all(self.received.values()), 20.0), self.stderr()

    def stderr(self):
        return self.procs.log(self.proc, 'stderr')

    def poll(self):
        """Take everything pending."""
        for name, sub in self.subs.items():
            take, msg_type = sub.handle.take_message, STREAMS[name][0]
            while (r := take(msg_type, True)) is not None:
                self.received[name].append((r[1]['received_timestamp'],
                                            r[1]['publication_sequence_number'], r[0]))
        while (r := self.diag_sub.handle.take_message(DiagnosticArray, False)) is not None:
            self.diagnostics.append((time.time_ns(), r[0]))

    def poll_until(self, predicate, timeout_s, every=None):
        """Poll until ``predicate()``; ``every()`` is called each ~1 ms. False after timeout_s."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.poll()
            if predicate():
                return True
            if every is not None:
                every()
            time.sleep(0.001)
        return False

    def collect(self, duration_s, every=None):
        """Poll for ``duration_s``; return the receive-time window [ns)."""
        t0 = time.time_ns()
        self.poll_until(lambda: False, duration_s, every)
        return t0, time.time_ns()

    def messages(self, name, window=None):
        """Deserialized messages of a stream (inside a receive-time window) with receive ns."""
        msg_type = STREAMS[name][0]
        return [(rx, seq, deserialize_message(raw, msg_type)) for rx, seq, raw in self.received[name]
                if window is None or window[0] <= rx < window[1]]

    def rate_hz(self, name, window):
        n = sum(1 for rx, _, _ in self.received[name] if window[0] <= rx < window[1])
        return n / ((window[1] - window[0]) * 1e-9)

    def status(self, part, after_ns=0):
        """Key/values of the newest diagnostics status ``part`` received after ``after_ns``."""
        for rx, msg in reversed(self.diagnostics):
            if rx < after_ns:
                break
            for status in msg.status:
                if status.name == diagnostic_name(PLANT_NODE, part):
                    return {kv.key: kv.value for kv in status.values}
        return None

    def wait_status(self, part, timeout_s=5.0):
        """The first status ``part`` that left the node after now."""
        after = time.time_ns()
        assert self.poll_until(lambda: self.status(part, after) is not None, timeout_s), self.stderr()
        return self.status(part, after)

    def send(self, effort, names=ACTIVE_JOINTS):
        """Publish a motor_torques message as given (no validation: bad ones too)."""
        self.torques.publish(JointState(header=Header(stamp=ns_to_stamp(time.time_ns())),
                                        name=list(names), effort=list(effort)))


# --- streams ---------------------------------------------------------------------------------------

def test_given_the_node_then_streams_arrive_at_their_rates_with_their_types_names_and_stamps(
        node_procs, ros_probe, tmp_path, sched_fifo_refusal):
    plant = Plant(node_procs, ros_probe, tmp_path, 'camera_latency_s:=0.008')
    # the loop thread (the process's main thread) runs SCHED_FIFO at 50 where the OS grants it
    # (as root here); where it does not, the node says why
    if sched_fifo_refusal is None:
        assert os.sched_getscheduler(plant.proc.pid) == os.SCHED_FIFO
        assert os.sched_getparam(plant.proc.pid).sched_priority == 50
        assert 'refused' not in plant.stderr()
    else:
        assert os.sched_getscheduler(plant.proc.pid) == os.SCHED_OTHER
        assert 'realtime_priority 50 refused' in plant.stderr()
    plant.collect(0.5)
    window = plant.collect(2.0)
    # the rates in the plant's own time, whatever the host: each stream's consecutive samples
    # (publication sequence numbers) are exactly its period apart in stamps (the wall-clock
    # rates are bench/plant.py's)
    for name, period_ns in (('joint_states', T_NS), ('ground_truth', 5_000_000), ('image', 5_000_000),
                            ('absolute', 15_000_000)):
        got = plant.messages(name, window)
        assert len(got) >= 2, (name, len(got))
        for (_, s0, a), (_, s1, b) in zip(got, got[1:]):
            assert stamp_to_ns(b.header.stamp) - stamp_to_ns(a.header.stamp) == (s1 - s0) * period_ns, name
    print({name: f'{plant.rate_hz(name, window):.1f} Hz received' for name in STREAMS})

    joints = plant.messages('joint_states', window)
    for _, _, m in joints:
        assert tuple(m.name) == ACTIVE_JOINTS and len(m.position) == 3
        assert len(m.velocity) == 0 and len(m.effort) == 0
    # stamps: the tick time, exactly one master period per published tick
    for (_, s0, a), (_, s1, b) in zip(joints, joints[1:]):
        assert stamp_to_ns(b.header.stamp) - stamp_to_ns(a.header.stamp) == (s1 - s0) * T_NS
    tick_stamps = {stamp_to_ns(m.header.stamp) for _, _, m in joints}
    truth = plant.messages('ground_truth', window)
    assert all(m.header.frame_id == ROBOT_FRAME for _, _, m in truth)
    assert len(tick_stamps & {stamp_to_ns(m.header.stamp) for _, _, m in truth}) > 0.9 * len(truth)

    absolute = plant.messages('absolute', window)
    half_counts = math.pi / 4096 + math.pi / 7200
    by_stamp = {stamp_to_ns(m.header.stamp): m for _, _, m in joints}
    matched = 0
    for _, _, m in absolute:
        assert tuple(m.name) == ALL_JOINTS and len(m.position) == 6
        assert all(-math.pi < p <= math.pi for p in m.position)
        inc = by_stamp.get(stamp_to_ns(m.header.stamp))
        if inc is not None:       # same tick: both encoders read the same angles
            matched += 1
            for a, b in zip(m.position[:3], inc.position):
                assert abs(math.remainder(a - b, 2 * math.pi)) <= half_counts + 1e-12
    assert matched > 0
    abs_stamps = [stamp_to_ns(m.header.stamp) for _, _, m in absolute]
    assert all((b - a) % 15_000_000 == 0 for a, b in zip(abs_stamps, abs_stamps[1:]))

    images = plant.messages('image', window)
    for rx, _, m in images:
        assert (m.encoding, m.width, m.height, m.step, len(m.data)) == (IMAGE_ENCODING, 128, 128, 128,
                                                                       128 * 128)
        assert m.header.frame_id == CAMERA_FRAME and max(m.data) > 150   # the marker is there
    image_stamps = [stamp_to_ns(m.header.stamp) for _, _, m in images]
    assert all((b - a) % 5_000_000 == 0 for a, b in zip(image_stamps, image_stamps[1:]))
    # exposures are master-clock ticks, and every absolute-encoder tick is an exposure tick
    assert all((s - image_stamps[0]) % T_NS == 0 for s in tick_stamps)
    assert all((s - image_stamps[0]) % 5_000_000 == 0 for s in abs_stamps)
    # published camera_latency_s after the exposure, not before
    latency_ms = [(rx - stamp_to_ns(m.header.stamp)) * 1e-6 for rx, _, m in images]
    assert min(latency_ms) > 8.0 - 0.2
    print(f'camera latency at the probe: median {statistics.median(latency_ms):.2f} ms (8 ms set)')
    assert node_procs.stop(plant.proc) == 0


def test_given_zero_torque_and_zero_load_then_the_ground_truth_does_not_drift(
        node_procs, ros_probe, tmp_path):
    plant = Plant(node_procs, ros_probe, tmp_path, 'brake_until_first_command:=false')
    window = plant.collect(1.5)
    points = {(m.point.x, m.point.y) for _, _, m in plant.messages('ground_truth', window)}
    assert points == {tuple(Rig.default()['initial.end_effector_m'])}


def test_given_the_brake_off_the_default_load_and_no_command_then_it_drifts_to_a_stop_and_says_so(
        node_procs, ros_probe, tmp_path):
    # the counterpart of the test above: without a controller the load moves the rig until a
    # mechanical stop holds it; the plant reports the stop and never publishes NaN
    plant = Plant(node_procs, ros_probe, tmp_path, 'diagnostics_period_s:=0.2',
                  'brake_until_first_command:=false', zero_load=False)
    plant.collect(0.2)
    last = plant.messages('ground_truth')[-1][2].point
    assert math.dist((last.x, last.y), Rig.default()['initial.end_effector_m']) > 1e-4
    stopped = {}

    def at_stop():
        status = plant.status('mechanics')
        if status is not None and status['at_stop'] == 'true':
            stopped.update(status)
        return bool(stopped)

    assert plant.poll_until(at_stop, 8.0), plant.status('mechanics')
    assert int(stopped['stop_count']) > 0
    held = plant.collect(0.3)
    points = {(m.point.x, m.point.y) for _, _, m in plant.messages('ground_truth', held)}
    assert len(points) == 1 and all(map(math.isfinite, points.pop()))


# --- watchdog ----------------------------------------------------------------------------------------

def test_given_commands_stop_then_the_watchdog_zeroes_the_torque_until_the_next_command(
        node_procs, ros_probe, tmp_path):
    # 0.1 s rather than 20 ms: a test process stalled by a loaded machine must not trip it
    plant = Plant(node_procs, ros_probe, tmp_path, 'diagnostics_period_s:=0.2',
                  'watchdog_timeout_s:=0.1')
    assert plant.poll_until(lambda: plant.torques.get_subscription_count() > 0, 10.0)
    tau = [0.05, -0.05, 0.0]
    before = plant.messages('ground_truth')[-1][2].point
    torque = {}

    def driving():
        plant.send(tau)
        if torque.get('status') is None:
            torque['status'] = plant.status('torque', torque.setdefault('t0', time.time_ns()))

    plant.poll_until(lambda: torque.get('status') is not None, 5.0, every=driving)
    assert torque['status']['watchdog'] == 'active', plant.stderr()
    assert float(torque['status']['tau1_nm']) == tau[0]
    plant.collect(0.3, every=lambda: plant.send(tau))
    moving = plant.messages('ground_truth')[-1][2].point
    assert math.hypot(moving.x - before.x, moving.y - before.y) > 1e-3      # the torque is applied

    # silence: after 0.1 s the drive is disabled, friction stops the end effector (~0.2 s)
    plant.collect(0.4)
    status = plant.wait_status('torque')
    assert status['watchdog'] == 'tripped' and int(status['watchdog_trips']) >= 1
    assert float(status['tau1_nm']) == float(status['tau2_nm']) == 0.0
    rest = plant.collect(0.5)
    points = {(m.point.x, m.point.y) for _, _, m in plant.messages('ground_truth', rest)}
    # at rest (the smoothed Coulomb friction may still creep by 1e-13 m): a held torque would
    # move it ~2 cm in 0.5 s
    assert len(points) >= 1 and max(math.dist(p, q) for p in points for q in points) < 1e-9

    # the next valid command re-enables the drive
    trips = int(status['watchdog_trips'])
    plant.collect(0.4, every=lambda: plant.send(tau))
    status = plant.status('torque', rest[1])
    assert status is not None and status['watchdog'] == 'active'
    assert float(status['tau1_nm']) == tau[0] and int(status['watchdog_trips']) >= trips
    again = plant.messages('ground_truth')[-1][2].point
    assert (again.x, again.y) not in points


# --- rejections --------------------------------------------------------------------------------------

BAD = {
    'non_finite': (ACTIVE_JOINTS, [float('nan'), 0.0, 0.0]),
    'wrong_length': (ACTIVE_JOINTS, [0.1, 0.1]),
    'missing_name': (('a', 'b', 'c'), [0.1, 0.1, 0.1]),
    'duplicate_name': (('theta1', 'theta1', 'theta3'), [0.1, 0.1, 0.1]),
}


def test_given_bad_torque_messages_then_they_are_rejected_counted_and_the_good_one_is_held(
        node_procs, ros_probe, tmp_path):
    plant = Plant(node_procs, ros_probe, tmp_path, 'diagnostics_period_s:=0.2',
                  'watchdog_timeout_s:=1.0')
    assert plant.poll_until(lambda: plant.torques.get_subscription_count() > 0, 10.0)
    good = [0.02, 0.0, -0.02]
    sent = {reason: 0 for reason in BAD}
    kinds = list(BAD)
    step = {'i': 0}

    def alternate():
        i = step['i']
        step['i'] += 1
        if i % 2 == 0:
            plant.send(good)
        else:
            reason = kinds[(i // 2) % len(kinds)]
            plant.send(BAD[reason][1], names=BAD[reason][0])
            sent[reason] += 1

    window = plant.collect(1.5, every=alternate)
    status = plant.wait_status('torque')
    loop = plant.status('loop')
    for reason, n in sent.items():
        assert 1 <= int(status[f'rejected_{reason}']) <= n, (reason, status)
    assert int(status['rejected_total']) == sum(int(status[f'rejected_{r}']) for r in BAD)
    assert status['watchdog'] == 'active' and int(status['watchdog_trips']) == 0
    assert [float(status[f'tau{i}_nm']) for i in (1, 2, 3)] == good
    assert float(loop['tick_rate_hz']) > 0.0           # the bad ones did not stop the loop
    print(f"plant ticks {float(loop['tick_rate_hz']):.0f} Hz, joint_states received "
          f"{plant.rate_hz('joint_states', window):.0f} Hz")
    warnings = [line for line in plant.stderr().splitlines() if 'rejected' in line]
    assert 1 <= len(warnings) <= len(BAD)       # one per reason: throttled (5 s)


# --- parameters --------------------------------------------------------------------------------------

@pytest.mark.parametrize('name, section', [
    ('watchdog_timeout_s', 'watchdog_timeout_s: -1.0'),
    ('camera_latency_s', 'camera_latency_s: soon'),
    ('geometry.link_length_m', 'geometry:\n      link_length_m: 0.3'),   # 2L >= d
    ('camera.width_px', 'camera:\n      width_px: 12.5'),
    ('initial.end_effector_m', 'initial:\n      end_effector_m: [0.5, 0.5]'),
])
def test_given_a_bad_parameter_file_then_the_node_exits_2_naming_the_parameter(
        node_procs, tmp_path, name, section):
    bad = _yaml(tmp_path, 'bad.yaml', f'/**/plant:\n  ros__parameters:\n    {section}\n')
    proc = node_procs(['plant_node', '--ros-args', '--params-file', RIG_YAML, '--params-file', bad])
    assert node_procs.wait(proc, 30) == 2
    stderr = node_procs.log(proc, 'stderr')
    assert f'{PLANT_NODE}: {name}' in stderr, stderr


def test_given_a_misspelt_rig_name_in_the_shared_section_then_exit_2_with_the_nearest_name(
        node_procs, tmp_path):
    """The graph-wide registry: ROS would ignore the name and simulate the documented L."""
    bad = _yaml(tmp_path, 'bad.yaml', '/**:\n  ros__parameters:\n    geometry:\n      lnk_length_m: 0.2\n')
    proc = node_procs(['plant_node', '--ros-args', '--params-file', RIG_YAML, '--params-file', bad])
    assert node_procs.wait(proc, 30) == 2
    assert node_procs.log(proc, 'stderr').splitlines() == [
        f"{PLANT_NODE}: {bad}: section /**: unknown parameter 'geometry.lnk_length_m' (no node of "
        'the graph declares it); nearest: geometry.link_length_m']


def test_given_runtime_changes_then_rig_parameters_are_refused_and_node_ones_validated(
        node_procs, ros_probe, tmp_path):
    plant = Plant(node_procs, ros_probe, tmp_path, 'diagnostics_period_s:=0.2')
    client = AsyncParameterClient(plant.probe.node, f'{NAMESPACE}/{PLANT_NODE}')
    assert client.wait_for_services(timeout_sec=10.0)

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert plant.probe.spin_until(future.done, 5.0)
        return future.result().results[0]

    refused = set_one('geometry.link_length_m', 0.16)
    assert not refused.successful and 'read-only' in refused.reason
    refused = set_one('watchdog_timeout_s', -1.0)
    assert not refused.successful and refused.reason.startswith('watchdog_timeout_s')
    accepted = set_one('camera_latency_s', 0.012)
    assert accepted.successful, accepted.reason
    streams = plant.wait_status('streams')
    streams = plant.wait_status('streams')
    assert int(streams['camera_latency_ticks']) == 24
    window = plant.collect(0.5)
    latency_ms = [(rx - stamp_to_ns(m.header.stamp)) * 1e-6
                  for rx, _, m in plant.messages('image', window)]
    assert latency_ms and min(latency_ms) > 12.0 - 0.2


def test_given_the_default_load_and_no_command_then_the_power_on_brake_holds_it(
        node_procs, ros_probe, tmp_path):
    plant = Plant(node_procs, ros_probe, tmp_path, 'diagnostics_period_s:=0.2', zero_load=False)
    window = plant.collect(1.0)
    points = {(m.point.x, m.point.y) for _, _, m in plant.messages('ground_truth', window)}
    assert points == {tuple(Rig.default()['initial.end_effector_m'])}
    status = {}

    def reported():
        s = plant.status('torque')
        if s is not None:
            status.update(s)
        return bool(status)

    assert plant.poll_until(reported, 5.0)
    assert status['brake'] == 'true' and status['watchdog'] == 'waiting'
