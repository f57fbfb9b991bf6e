"""reference_node in its own process: transient-local set-points, one message per change at the
change instants, runtime changes published at once or refused with the reason, exit 2 on a bad
parameter."""
import math
import time
from pathlib import Path

import pytest
from geometry_msgs.msg import PointStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter

from pprobot_control.reference_node import segment_value
from sensor_msgs.msg import JointState

from pprobot_interfaces import (ACTIVE_JOINTS, CAMERA_FRAME, MOTOR_TORQUES, REFERENCE_PX,
                                command_qos, latched_qos, make_joint_state)
from pprobot_model.params import merge_params_files
from pprobot_model.reference import Reference, ReferenceConfig

pytestmark = pytest.mark.node

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
NS = 1_000_000_000


def overlay(tmp_path, **params):
    """A parameter file for /**/reference with ``params`` (lists and scalars as YAML)."""
    lines = ['/**/reference:', '  ros__parameters:']
    for k, v in params.items():
        lines.append(f'    {k}: {v!r}' if not isinstance(v, str) else f'    {k}: {v}')
    path = tmp_path / 'reference_overlay.yaml'
    path.write_text('\n'.join(lines) + '\n')
    return path


def reference_argv(*files):
    argv = ['reference_node', '--ros-args', '--params-file', CONFIG / 'reference.yaml']
    for f in files:
        argv += ['--params-file', f]
    return argv


def stamp_ns(msg):
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def xy(msg):
    return msg.point.x, msg.point.y


def set_params(probe, **values):
    client = probe.node.create_client(SetParameters, '/pprobot/reference/set_parameters')
    assert client.wait_for_service(timeout_sec=5.0)
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in values.items()])
    future = client.call_async(req)
    assert probe.spin_until(future.done, 5.0)
    probe.node.destroy_client(client)
    return future.result().results


def wait_ready(probe, node_procs, proc, timeout_s=8.0):
    assert probe.spin_until(lambda: 'reference_px' in node_procs.log(proc), timeout_s), \
        node_procs.log(proc)


def test_given_a_late_subscriber_then_it_receives_the_current_reference(node_procs, ros_probe):
    proc = node_procs(reference_argv(), name='reference')
    probe = ros_probe()
    wait_ready(probe, node_procs, proc)
    time.sleep(0.3)
    subscribed_ns = time.time_ns()
    got = probe.collect(PointStamped, REFERENCE_PX, latched_qos())
    assert probe.wait_for_messages(got, 1, 5.0)
    # the paper's square waves start at centre + amplitude and first change at 1.25 s
    assert xy(got[0]) == (80.0, 80.0) and got[0].header.frame_id == CAMERA_FRAME
    assert stamp_ns(got[0]) < subscribed_ns
    assert node_procs.stop(proc) == 0


def test_given_square_waves_then_one_message_per_change_stamped_at_the_change(
        node_procs, ros_probe, tmp_path):
    # timed from the node's start (no controller here)
    f = overlay(tmp_path, frequency_hz=[2.0, 4.0], start_on_first_command=False)   # every 0.125 s
    probe = ros_probe()
    got = probe.collect(PointStamped, REFERENCE_PX, latched_qos())
    proc = node_procs(reference_argv(f), name='reference')
    # discovery may take longer than a segment: the first message received is the latest one
    # published by then (depth-1 transient-local), the following ones arrive one per change
    assert probe.wait_for_messages(got, 10, 8.0), node_procs.log(proc)
    ref = Reference(ReferenceConfig.from_params(
        merge_params_files([CONFIG / 'reference.yaml', f], 'reference')))
    # the schedule of the node's start, read off the last message: every change on it exactly (no
    # drift, no repeats, nothing between), except a wake-up later than a whole segment (a starved
    # process: seen at load average 4 for the first message, and once on a quiet fresh-clone CI
    # for the second), which publishes the segment it wakes up in, stamped when it woke
    seg = NS // 8
    g = stamp_ns(got[9])

    def on_grid(m):
        return (stamp_ns(m) - g) % seg <= 2 or (stamp_ns(m) - g) % seg >= seg - 2
    late = [k for k, m in enumerate(got[:10]) if not on_grid(m)]
    assert len(late) <= 2 and 9 not in late, [stamp_ns(m) - g for m in got]
    phases = [k0 for k0 in range(4)
              if all(xy(m) == segment_value(ref, ((stamp_ns(m) - g) / NS + k0 * 0.125) % 0.5) for m in got[:10])]
    assert phases, [(xy(m), stamp_ns(m) - g) for m in got]        # both waves repeat in 0.5 s
    for k, (a, b) in enumerate(zip(got[:9], got[1:10])):
        d = stamp_ns(b) - stamp_ns(a)
        if k not in late and k + 1 not in late:
            assert d == pytest.approx(seg, abs=2), (k, d)          # the next change, on time
        elif k in late:
            assert 0 < d < seg, (k, d)                             # back on the schedule
        else:
            assert d > seg, (k, d)                                 # woke past a whole segment
    assert all(xy(a) != xy(b) for a, b in zip(got, got[1:]))
    assert node_procs.stop(proc) == 0


def test_given_a_step_then_two_messages_and_nothing_after(node_procs, ros_probe, tmp_path):
    f = overlay(tmp_path, kind='step', step_time_s=2.0, start_on_first_command=False)
    probe = ros_probe()
    proc = node_procs(reference_argv(f), name='reference')
    wait_ready(probe, node_procs, proc)
    got = probe.collect(PointStamped, REFERENCE_PX, latched_qos())   # late, before the step
    assert probe.wait_for_messages(got, 2, 5.0), node_procs.log(proc)
    probe.spin_until(lambda: False, 0.5)
    assert [xy(m) for m in got] == [(64.0, 64.0), (80.0, 80.0)], [(xy(m), stamp_ns(m)) for m in got]
    assert stamp_ns(got[1]) - stamp_ns(got[0]) == pytest.approx(2.0 * NS, abs=2)
    assert node_procs.stop(proc) == 0


def test_given_runtime_changes_then_published_at_once_or_refused_with_the_reason(
        node_procs, ros_probe, tmp_path):
    f = overlay(tmp_path, kind='constant', centre_px=[64.0, 64.0])
    probe = ros_probe()
    got = probe.collect(PointStamped, REFERENCE_PX, latched_qos())
    proc = node_procs(reference_argv(f), name='reference')
    assert probe.wait_for_messages(got, 1, 8.0), node_procs.log(proc)
    assert xy(got[0]) == (64.0, 64.0)

    for name, value, why in (('kind', 'triangle', "not one of"), ('amplitude_px', [16.0], 'expected 2'),
                             ('frequency_hz', [-1.0, 0.4], 'outside'),
                             ('centre_px', [math.nan, 1.0], 'finite')):
        (result,) = set_params(probe, **{name: value})
        assert not result.successful and result.reason.startswith(name) and why in result.reason, \
            result.reason
    probe.spin_until(lambda: False, 0.3)
    assert len(got) == 1                     # refused: nothing published, the old one holds

    (result,) = set_params(probe, centre_px=[70.0, 50.0])
    assert result.successful, result.reason
    assert probe.wait_for_messages(got, 2, 3.0)
    assert xy(got[1]) == (70.0, 50.0)

    # to square waves: a restart, published at once from the wave's first half-period
    (result,) = set_params(probe, kind='square')          # frequencies of reference.yaml
    assert result.successful, result.reason
    assert probe.wait_for_messages(got, 3, 3.0)
    assert xy(got[2]) == (86.0, 66.0)        # centre (70, 50) + amplitude (16, 16)
    late = probe.collect(PointStamped, REFERENCE_PX, latched_qos())
    assert probe.wait_for_messages(late, 1, 3.0) and xy(late[0]) == (86.0, 66.0)
    assert node_procs.stop(proc) == 0


def test_given_the_default_then_the_reference_starts_with_the_first_motor_torques(
        node_procs, ros_probe, tmp_path):
    f = overlay(tmp_path, frequency_hz=[2.0, 4.0])          # a change every 0.125 s
    probe = ros_probe()
    got = probe.collect(PointStamped, REFERENCE_PX, latched_qos())
    torques = probe.publisher(JointState, MOTOR_TORQUES, command_qos())
    proc = node_procs(reference_argv(f), name='reference')
    assert probe.wait_for_messages(got, 1, 8.0), node_procs.log(proc)
    assert xy(got[0]) == (80.0, 80.0)
    probe.spin_until(lambda: False, 0.6)
    assert len(got) == 1, [xy(m) for m in got]            # held: no loop yet
    assert probe.wait_for_match(torques, 1, 5.0)
    msg = make_joint_state(0, ACTIVE_JOINTS, effort=(0.0, 0.0, 0.0))
    # best effort: a command sent before the node's reader has matched the probe's writer (the
    # probe sees only its own side) is lost; sent again after 1 s without a change (more than
    # the 0.625 s bound below), the time of the one the node took is the last one sent
    for _ in range(5):
        sent_ns = time.time_ns()
        torques.publish(msg)
        if probe.wait_for_messages(got, 2, 1.0):
            break
    assert probe.wait_for_messages(got, 4, 3.0), node_procs.log(proc)
    ref = Reference(ReferenceConfig.from_params(
        merge_params_files([CONFIG / 'reference.yaml', f], 'reference')))
    assert [xy(m) for m in got[1:4]] == [segment_value(ref, k * 0.125) for k in (1, 2, 3)]
    # the first change comes half a period (0.125 s) after the command arrives (the hop and
    # the node's wake-up add to it: timing, bounded loosely), then exactly on the schedule
    assert 0.125 * NS <= stamp_ns(got[1]) - sent_ns <= 0.625 * NS
    for k, m in enumerate(got[1:4]):
        assert stamp_ns(m) - stamp_ns(got[1]) == pytest.approx(k * 0.125 * NS, abs=2)
    # a later command (a restarted controller) does not restart it
    torques.publish(msg)
    assert probe.wait_for_messages(got, 6, 3.0)
    assert (stamp_ns(got[5]) - stamp_ns(got[1])) == pytest.approx(4 * 0.125 * NS, abs=2)
    assert 'closed loop started' in node_procs.log(proc)
    assert node_procs.stop(proc) == 0


@pytest.mark.parametrize('content, name', [
    ('kind: ramp', 'kind'),
    ('centre_px: [64.0]', 'centre_px'),
    ('frequency_hz: [0.2, -0.4]', 'frequency_hz'),
])
def test_given_a_bad_parameter_file_then_exit_2_naming_the_parameter(node_procs, tmp_path,
                                                                      content, name):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(f'/**/reference:\n  ros__parameters:\n    {content}\n')
    proc = node_procs(reference_argv(bad), name='reference')
    assert node_procs.wait(proc, 30) == 2
    assert node_procs.log(proc).startswith(f'reference: {name}:'), node_procs.log(proc)
