"""The closed loop of the rig: plant + tracker + controller + reference, each in its own process on
the test's own ROS domain, regulates the end effector to a constant image set-point.

The set-point is ``config/experiments/constant.yaml``'s (76, 54) px, 14 px from where the robot
starts; offline (:func:`pprobot_model.experiment.run_experiment`) the error is under 2 px after
1.9 s and 0.01 px after 6 s.  The convergence is judged on the ground truth projected by the
camera model (the controller never sees it), over the last 0.5 s of a 6 s run.
"""
import math
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from pprobot_control.controller_node import parse_point_stamped
from pprobot_interfaces import DIAGNOSTICS, GROUND_TRUTH, diagnostics_qos
from pprobot_model.camera import project
from pprobot_model.rig import Rig

pytestmark = pytest.mark.node

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
EXPERIMENT = CONFIG / 'experiments' / 'constant.yaml'
SET_POINT = (76.0, 54.0)
RUN_S = 6.0


def argv(exe, *files, params=()):
    out = [exe, '--ros-args']
    for f in files:
        out += ['--params-file', f]
    for p in params:
        out += ['-p', p]
    return out


def controller_mode(diags):
    for array in reversed(diags):
        for status in array.status:
            if status.name == 'pprobot/controller: control':
                return {kv.key: kv.value for kv in status.values}
    return {}


def test_given_the_four_nodes_then_the_end_effector_converges_to_the_set_point(
        node_procs, ros_probe):
    probe = ros_probe()
    diags = probe.collect(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=400,
                      reliability=ReliabilityPolicy.BEST_EFFORT)
    truth_sub = probe.node.create_subscription(PointStamped, GROUND_TRUTH, lambda m: None, deep,
                                               raw=True)
    controller = node_procs(argv('controller_node', CONFIG / 'rig.yaml', CONFIG / 'controller.yaml',
                                 EXPERIMENT, params=['check_gains_at_start:=false',
                                                     'diagnostics_period_s:=0.5']),
                            name='controller')
    # the controller's loop runs (waiting) before the plant starts moving under its load torque
    assert probe.spin_until(lambda: controller_mode(diags).get('mode') == 'waiting', 10.0), \
        node_procs.log(controller)
    plant = node_procs(argv('plant_node', CONFIG / 'rig.yaml', CONFIG / 'plant.yaml', EXPERIMENT),
                       name='plant')
    tracker = node_procs(argv('tracker_node', CONFIG / 'rig.yaml', CONFIG / 'vision.yaml'),
                         name='tracker')
    reference = node_procs(argv('reference_node', CONFIG / 'reference.yaml', EXPERIMENT),
                           name='reference')
    truth = []                       # (stamp ns, x m, y m), from the plant's first tick on

    def pump_until(done, timeout_s):
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            while (taken := truth_sub.handle.take_message(PointStamped, True)) is not None:
                m = parse_point_stamped(taken[0])
                truth.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                              m.point.x, m.point.y))
            probe.executor.spin_once(timeout_sec=0.01)
            if done():
                return True
        return False

    assert pump_until(lambda: controller_mode(diags).get('mode') == 'running', 10.0), (
        controller_mode(diags), node_procs.log(plant)[-2000:], node_procs.log(tracker)[-2000:])
    pump_until(lambda: False, RUN_S)
    values = controller_mode(diags)
    for proc in (reference, tracker, plant, controller):
        assert proc.poll() is None, node_procs.log(proc)[-2000:]

    rig = Rig.from_file(CONFIG / 'rig.yaml')
    t = np.array([s for s, _, _ in truth]) * 1e-9
    px = np.array([project(rig, (x, y)) for _, x, y in truth])
    # a starved test process may miss samples (best effort, depth 400): enough remain to judge
    assert len(t) > 100 and t[-1] - t[0] > RUN_S, (len(t), t[-1] - t[0], node_procs.log(plant)[-1500:])
    start_error = np.linalg.norm(px[0] - SET_POINT)
    last = t >= t[-1] - 0.5
    assert np.count_nonzero(last) >= 10, np.count_nonzero(last)
    final_error = float(np.mean(np.linalg.norm(px[last] - SET_POINT, axis=1)))
    assert start_error > 5.0, start_error        # it had to move
    assert final_error < 0.5, (final_error, values)
    assert values['mode'] == 'running', values
    assert all(math.isfinite(float(values[k])) for k in ('tau1_nm', 'tau2_nm', 'tau3_nm'))
    for proc in (reference, tracker, plant, controller):
        assert node_procs.stop(proc) == 0, node_procs.log(proc)[-2000:]
