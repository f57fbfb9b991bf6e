"""robot_markers_node: a bad joint state is rejected and counted, and the node keeps drawing the
MarkerArray of the core's forward kinematics."""
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from pprobot_interfaces import (ALL_JOINTS, DIAGNOSTICS, JOINT_STATES_ABSOLUTE, REFERENCE_PX,
                                diagnostics_qos, latched_qos, make_joint_state, pixel_to_point,
                                sensor_qos)
from pprobot_model import Rig, ik, passive_angles, project
from pprobot_tools.robot_markers import marker_points
from pprobot_tools.robot_markers_node import ROBOT_MARKERS, markers_qos


@pytest.fixture(scope='module')
def rig():
    return Rig.default()


def _rejected(diags):
    for array in reversed(diags):
        for s in array.status:
            if s.name.endswith('robot_markers: markers'):
                return {kv.key: kv.value for kv in s.values}
    return {}


def test_given_joint_states_when_one_is_bad_then_it_is_counted_and_drawing_goes_on(
        node_procs, ros_probe, rig):
    proc = node_procs(['robot_markers_node', '--ros-args', '-p', 'diagnostics_period_s:=0.2'],
                      name='robot_markers')
    probe = ros_probe()
    markers = probe.collect(MarkerArray, ROBOT_MARKERS, markers_qos())
    diags = probe.collect(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
    joints = probe.publisher(JointState, JOINT_STATES_ABSOLUTE, sensor_qos())
    ref = probe.publisher(PointStamped, REFERENCE_PX, latched_qos())
    assert probe.wait_for_match(joints), node_procs.log(proc)
    X = np.array([0.01, 0.03])
    theta = ik(rig, X)
    alpha = passive_angles(rig, theta, X)
    ref.publish(pixel_to_point((70.0, 60.0), time.time_ns()))
    bad = make_joint_state(time.time_ns(), ALL_JOINTS[:3], position=theta)      # no alpha

    def rejected():
        return int(_rejected(diags).get('rejected_missing_name', 0))
    # best effort: until the node's reader has matched the probe's writer (the probe sees only
    # its own side), a sample is lost, so the bad one is sent until one is counted ...
    deadline = time.monotonic() + 10.0
    while rejected() == 0 and time.monotonic() < deadline:
        joints.publish(bad)
        probe.spin_until(lambda: rejected() > 0, 0.5)
    assert rejected() > 0, node_procs.log(proc)
    # ... and then once more: one bad sample, counted once
    probe.spin_until(lambda: False, 0.5)      # a sample of the loop above still on its way
    n = rejected()
    joints.publish(bad)
    assert probe.spin_until(lambda: rejected() == n + 1, 5.0), (n, _rejected(diags))
    probe.spin_until(lambda: False, 0.5)
    assert rejected() == n + 1, _rejected(diags)
    assert markers == []                  # nothing to draw yet
    good = make_joint_state(time.time_ns(), ALL_JOINTS, position=np.concatenate([theta, alpha]))
    joints.publish(good)
    assert probe.wait_for_messages(markers, 3, timeout_s=5.0), node_procs.log(proc)
    np.testing.assert_allclose(marker_points(markers[-1], 'end_effector')[0, :2], X, atol=1e-12)
    np.testing.assert_allclose(project(rig, marker_points(markers[-1], 'set_point')[0, :2]),
                               (70.0, 60.0), atol=1e-9)
    assert proc.poll() is None
