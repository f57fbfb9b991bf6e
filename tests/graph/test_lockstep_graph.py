"""Lockstep on the DDS graph: the four nodes and the recorder compute what the offline experiment
computes, bit for bit, on a quiet machine and with both cores kept busy.

Each test runs ``scripts/run_graph.sh --lockstep`` (its own ROS domain, every process stopped by
its process group at the end) on ``config/experiments/paper.yaml`` with a short warm-up, records
the run, scores the bag with ``pprobot report`` and compares with
``run_experiment(vision='rendered')`` on the same files: every metric and every torque of every
tick.  A controller that stops answering makes the plant say what it waits for and stop.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState

from pprobot_interfaces.contract import END_EFFECTOR_PX, MOTOR_TORQUES, lockstep_qos
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_model.lockstep import SIM_EPOCH_NS

from lockstepcheck import assert_bag_ticks_equal_offline
from scriptlib import DEFAULT_SIGINT

pytestmark = [pytest.mark.node, pytest.mark.lockstep, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / 'scripts' / 'run_graph.sh'
PAPER = ROOT / 'config' / 'experiments' / 'paper.yaml'
RUN_S = 2.5


def _experiment_file(tmp_path: Path, extra: str = '') -> Path:
    """paper.yaml with a 0.5 s warm-up, so a 2.5 s run scores the segment from 1.25 s (and
    ``extra`` sections appended)."""
    f = tmp_path / 'paper_short.yaml'
    text = PAPER.read_text()
    assert text.count('warmup_s: 5.0') == 1
    f.write_text(text.replace('warmup_s: 5.0', 'warmup_s: 0.5') + extra)
    return f


def _run_graph(env, tmp_path, *args, timeout_s=240.0):
    argv = [*DEFAULT_SIGINT, 'bash', str(SCRIPT), '--lockstep', '--domain-id', env['ROS_DOMAIN_ID'],
            '--log-dir', str(tmp_path / 'logs'), '--health-timeout', '60', *args]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
        pytest.fail(f'run_graph.sh did not end in {timeout_s} s:\n{out.decode(errors="replace")}')
    return proc.returncode, out.decode(errors='replace')


@pytest.fixture
def busy_cores():
    """Two processes spinning at normal priority: both cores busy while they run."""
    procs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'], start_new_session=True)
             for _ in range(2)]
    yield procs
    for p in procs:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


def _compare(tmp_path, exp_file, bag):
    from pprobot_tools.report import make_report, read_series
    report, _ = make_report(bag, tmp_path / 'report', [ROOT / 'config' / 'rig.yaml'], warmup_s=0.5,
                            pictures=False)
    setup = load_experiment(exp_file, ROOT / 'config').replace(vision='rendered')
    offline = run_experiment(setup, duration_s=RUN_S)
    keys = [k for k in offline.metrics if k != 'per_segment']
    assert report['segments'] >= 1
    for key in keys:
        a, b = report[key], offline.metrics[key]
        if b is None or a is None:
            assert a == b, key
        else:
            assert abs(a - b) <= 1e-9, (key, a, b)
    for sa, sb in zip(report['per_segment'], offline.metrics['per_segment'], strict=True):
        for key, b in sb.items():
            assert (sa[key] == b) if b is None or isinstance(b, str) else abs(sa[key] - b) <= 1e-9
    # every tick of simulated time is in the bag, its torque and its ground truth the offline ones
    assert_bag_ticks_equal_offline(read_series(bag), offline, int(round(RUN_S / 0.0005)), setup)
    return report


def _record_and_compare(ros_env, tmp_path, extra: str = '') -> str:
    """A recorded lockstep run of the short paper experiment (plus ``extra`` sections), compared
    with the offline one; returns run_graph.sh's output."""
    exp = _experiment_file(tmp_path, extra)
    rc, out = _run_graph(ros_env, tmp_path, '--experiment', str(exp), '--duration', str(RUN_S),
                         '--record', str(tmp_path / 'bag'))
    assert rc == 0, out
    _compare(tmp_path, exp, tmp_path / 'bag')
    return out


def test_given_the_lockstep_graph_then_metrics_and_torques_equal_the_offline_experiment(
        ros_env, ros_probe, tmp_path):
    assert 'real-time factor' in _record_and_compare(ros_env, tmp_path)
    # the lockstep bag plays back: every measured pixel, with its simulated-time stamp
    probe = ros_probe()
    points = probe.collect(PointStamped, END_EFFECTOR_PX, lockstep_qos())
    play = subprocess.run([str(Path(sys.executable).parent / 'pprobot'), 'play', str(tmp_path / 'bag'),
                           '--topics', END_EFFECTOR_PX, '--rate', '4', '--delay', '1', '--wait', '30'],
                          env=ros_env,
                          capture_output=True, timeout=120)
    assert play.returncode == 0, play.stderr.decode(errors='replace')
    n = int(round(RUN_S / 0.005))
    assert probe.wait_for_messages(points, n, timeout_s=10), len(points)
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in points]
    assert stamps == [SIM_EPOCH_NS + 5_000_000 * j for j in range(n)]


BELIEF = """/**/controller:
  ros__parameters:
    law: joint_pid
    camera: {optical_axis_m: [0.003, 0.02], rotation_rad: 0.03}
    belief: {base_offset_m: [0.002, 0.0, 0.0, 0.0, 0.0, 0.0]}
"""


def test_given_joint_pid_with_a_belief_in_the_controller_section_then_the_graph_equals_the_offline_experiment(
        ros_env, tmp_path):
    """law: joint_pid and a calibration error in the controller's own section: on the graph it
    reaches the controller and not the plant, exactly as offline (every torque, every metric)."""
    setup = load_experiment(_experiment_file(tmp_path, BELIEF), ROOT / 'config')
    assert setup.controller.law == 'joint_pid' and setup.controller.rotation_rad == 0.03
    assert setup.rig['camera.rotation_rad'] == 0.0 and setup.rig['camera.optical_axis_m'] == (0.0, 0.02)
    report = _compare_belief(ros_env, tmp_path)
    # the calibration error shows: the same joint PID with the exact belief (the rig) ends the
    # scored segment much closer to the set-point (measured: 2.31 px against 1.10 px)
    exact = setup.replace(controller=setup.controller.replace(
        camera__optical_axis_m=list(setup.rig['camera.optical_axis_m']), camera__rotation_rad=0.0,
        belief__base_offset_m=[0.0] * 6), vision='rendered')
    assert report['steady_state_error_px'] > 1.5 * run_experiment(exact, RUN_S).metrics['steady_state_error_px']


def _compare_belief(ros_env, tmp_path):
    exp = _experiment_file(tmp_path, BELIEF)
    rc, out = _run_graph(ros_env, tmp_path, '--experiment', str(exp), '--duration', str(RUN_S),
                         '--record', str(tmp_path / 'bag'))
    assert rc == 0, out
    return _compare(tmp_path, exp, tmp_path / 'bag')


def test_given_both_cores_busy_then_the_lockstep_graph_still_equals_the_offline_experiment(
        ros_env, tmp_path, busy_cores):
    _record_and_compare(ros_env, tmp_path)


def test_given_a_controller_that_stops_answering_then_the_plant_says_what_it_waits_for_and_stops(
        node_procs, ros_probe, tmp_path):
    overlay = tmp_path / 'timeout.yaml'
    overlay.write_text('/**/plant:\n  ros__parameters:\n    lockstep_timeout_s: 1.0\n'
                       '    lockstep_on_timeout: stop\n/**/controller:\n  ros__parameters:\n'
                       '    check_gains_at_start: false\n')
    config = ROOT / 'config'
    files = [config / f for f in ('rig.yaml', 'plant.yaml', 'controller.yaml', 'reference.yaml',
                                  'vision.yaml', 'lockstep.yaml')] + [PAPER, overlay]
    args = ['--ros-args'] + [x for f in files for x in ('--params-file', str(f))]
    plant = node_procs(['plant_node', *args], name='plant')
    node_procs(['tracker_node', *args], name='tracker')
    node_procs(['reference_node', *args], name='reference')
    controller = node_procs(['controller_node', *args], name='controller')
    probe = ros_probe()
    torques = probe.collect(JointState, MOTOR_TORQUES, lockstep_qos())
    # the loop runs: the controller answers tick after tick
    assert probe.wait_for_messages(torques, 200, timeout_s=60), node_procs.log(plant, 'stderr')
    assert plant.poll() is None, node_procs.log(plant, 'stderr')
    os.killpg(controller.pid, signal.SIGKILL)
    assert node_procs.wait(plant, 30) == 1
    text = node_procs.log(plant, 'stderr')
    assert 'no answer for 1 s, waiting for motor_torques stamped' in text, text
    assert 'stopping the run' in text
