"""pprobot report: on a bag of a known run (the offline experiment written as the graph would
publish it), the metrics equal the experiment's own, the plots and loop statistics are written,
and the independent mcap reader agrees."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from pprobot_interfaces.contract import ACTIVE_JOINTS, CONTROLLER_NODE, DIAGNOSTICS, \
    END_EFFECTOR_PX, GROUND_TRUTH, MOTOR_TORQUES, REFERENCE_PX, TOPICS
from pprobot_interfaces import diagnostic_name, make_diagnostic_array, \
    make_diagnostic_status, make_joint_state, pixel_to_point, position_to_point
from pprobot_model.metrics import reference_changes
from pprobot_model.schedule import Schedule
from pprobot_tools.bagfile import CheckpointWriter, msgdef_of, msgtype_of, qos_to_bag
from pprobot_tools.report import make_report

PPROBOT = str(Path(sys.executable).parent / 'pprobot')
ROOT = Path(__file__).resolve().parents[2]
T0_NS = 1_750_000_000 * 10**9
DURATION_S = 11.0


@pytest.fixture(scope='module')
def run_result():
    """(setup, result) of the paper's experiment, 11 s."""
    from pprobot_model.experiment import load_experiment, run_experiment

    setup = load_experiment(ROOT / 'config' / 'experiments' / 'paper.yaml')
    return setup, run_experiment(setup, DURATION_S)


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory, run_result):
    """(bag path, experiment result): the paper's experiment, 11 s, written as a bag."""
    setup, result = run_result
    bag = tmp_path_factory.mktemp('report') / 'bag'
    write_run_bag(bag, setup, result)
    return bag, result


def write_run_bag(bag, setup, result, first_reference: bool = True, missed_s: float = 0.0):
    """Write ``result`` as the graph would publish it; ``first_reference=False`` leaves out the
    reference's first value, ``missed_s`` the first seconds of torques (a recorder that
    discovered ``reference_px`` or the controller late)."""
    writer = CheckpointWriter(bag, 'mcap')
    writer.open()
    conns = {}
    for name in (GROUND_TRUTH, END_EFFECTOR_PX, REFERENCE_PX, MOTOR_TORQUES, DIAGNOSTICS):
        spec = TOPICS[name]
        msgtype = msgtype_of(spec.msg_type)
        msgdef, digest = msgdef_of(msgtype)
        conns[name] = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef, rihs01=digest,
                                            offered_qos_profiles=[qos_to_bag(spec.qos)])

    def ns(t_s):
        return T0_NS + int(round(t_s * 1e9))

    T = setup.rig['timing.control_period_s']
    t_tick = result.t_s - T
    rows = []
    for i in reference_changes(t_tick, result.Xi_ref_px)[0 if first_reference else 1:]:
        rows.append((ns(t_tick[i]), REFERENCE_PX, pixel_to_point(result.Xi_ref_px[i], ns(t_tick[i]))))
    for k in Schedule.from_rig(setup.rig, setup.plant).truth_ticks(len(result.t_s)):
        t = result.t_s[k]                  # the plant's ground truth: every ground_truth_period_s
        rows.append((ns(t), GROUND_TRUTH, position_to_point(result.X_m[k], ns(t))))
    for t, tau in zip(t_tick, result.tau_nm):
        if t < missed_s:
            continue
        rows.append((ns(t), MOTOR_TORQUES, make_joint_state(ns(t), ACTIVE_JOINTS, effort=tau)))
    for t, xi in zip(result.t_exposure_s, result.Xi_meas_px):
        rows.append((ns(t + 0.005), END_EFFECTOR_PX, pixel_to_point(xi, ns(t))))
    for k in range(1, int(DURATION_S)):
        status = make_diagnostic_status(diagnostic_name(CONTROLLER_NODE, 'loop'), 'OK',
                                        {'rate_hz': 2000.0 - k, 'deadline_misses': k,
                                         'mode': 'running', 'loop_start_stamp_ns': ns(t_tick[0])})
        rows.append((ns(k), DIAGNOSTICS, make_diagnostic_array(ns(k), [status])))
    rows.sort(key=lambda r: r[0])
    for t, name, msg in rows:
        writer.write(conns[name], t, serialize_message(msg))
    writer.close()


def test_given_a_bag_of_a_known_run_when_reported_then_metrics_equal_the_runs(run_bag, tmp_path):
    bag, result = run_bag
    metrics, plots = make_report(bag, tmp_path / 'out', [ROOT / 'config' / 'rig.yaml'],
                                 warmup_s=5.0, verify_mcap=True)
    expected = result.metrics
    assert metrics['segments'] == expected['segments'] >= 3
    for key in ('steady_state_error_px', 'steady_state_error_measured_px', 'settling_time_s',
                'overshoot_px', 'peak_torque_nm', 'rms_error_px'):
        assert metrics[key] == pytest.approx(expected[key], abs=1e-6), key
    assert metrics['time_origin'].startswith('closed-loop start')
    assert metrics['bag_check']['agrees_with_rosbags'] is True
    written = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert written['steady_state_error_px'] == pytest.approx(expected['steady_state_error_px'])
    streams = written['streams']
    assert streams['/pprobot/ground_truth']['count'] == len(result.t_s) // 10     # 5 ms
    assert streams['/pprobot/ground_truth']['fraction_of_nominal'] == pytest.approx(1.0, abs=1e-3)
    loop = written['controller_loop']['pprobot/controller: loop']
    assert loop['messages'] == int(DURATION_S) - 1
    assert loop['values']['rate_hz'] == {'last': 2000.0 - 10, 'min': 1990.0,
                                         'median': 1994.5, 'max': 1999.0}
    assert loop['values']['mode'] == {'last': 'running'}
    assert loop['levels'] == {'OK': 10}
    assert {p.name for p in plots} - {'robot.mp4'} == {
        'positions.png', 'errors.png', 'errors_true.png', 'torques.png', 'robot.png', 'robot.gif'}
    assert all(p.stat().st_size > 10_000 for p in plots)


def test_given_a_bag_missing_the_loop_start_then_the_origin_is_the_controllers_first_torque(
        run_result, tmp_path):
    setup, result = run_result
    bag = tmp_path / 'bag'
    write_run_bag(bag, setup, result, first_reference=False, missed_s=1.5)
    metrics, _ = make_report(bag, tmp_path / 'out', [ROOT / 'config' / 'rig.yaml'], warmup_s=5.0,
                             pictures=False)      # the pictures: the first test
    assert metrics['time_origin_ns'] == T0_NS                  # from the controller's diagnostics
    assert 'loop_start_stamp_ns' in metrics['time_origin']
    expected = result.metrics
    assert metrics['segments'] == expected['segments']
    assert metrics['steady_state_error_px'] == pytest.approx(expected['steady_state_error_px'],
                                                             abs=1e-6)


def test_given_the_cli_when_reporting_then_it_prints_the_metrics_and_paths(run_bag, tmp_path):
    bag, result = run_bag
    out = tmp_path / 'cli'
    proc = subprocess.run([PPROBOT, 'report', str(bag), '--out', str(out), '--warmup', '5',
                           '--no-pictures'], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert 'steady_state_error_px' in proc.stdout
    assert str(out / 'metrics.json') in proc.stdout
    assert str(out / 'positions.png') in proc.stdout
    assert 'robot.png' not in proc.stdout and not (out / 'robot.png').exists()
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['steady_state_error_px'] == pytest.approx(
        result.metrics['steady_state_error_px'], abs=1e-6)


def test_given_a_bag_without_ground_truth_when_reported_then_exit_2_naming_it(tmp_path):
    writer = CheckpointWriter(tmp_path / 'bag', 'mcap')
    writer.open()
    spec = TOPICS[REFERENCE_PX]
    msgtype = msgtype_of(spec.msg_type)
    msgdef, digest = msgdef_of(msgtype)
    conn = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef, rihs01=digest)
    writer.write(conn, T0_NS, serialize_message(pixel_to_point(np.array([64.0, 64.0]), T0_NS)))
    writer.close()
    proc = subprocess.run([PPROBOT, 'report', str(tmp_path / 'bag'), '--out',
                           str(tmp_path / 'out')], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert 'ground_truth' in proc.stderr


def test_given_messages_of_every_header_type_then_their_stamp_is_read_from_the_bytes():
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import Image, JointState

    from pprobot_tools.bagfile import msgtype_of
    from pprobot_tools.report import HEADER_TYPES, raw_stamp_ns

    classes = (JointState, Image, PointStamped, DiagnosticArray)
    assert {msgtype_of(c) for c in classes} == HEADER_TYPES
    assert {msgtype_of(spec.msg_type) for spec in TOPICS.values()} <= HEADER_TYPES
    for cls in classes:
        msg = cls()
        msg.header.frame_id = 'camera'
        msg.header.stamp = Time(sec=1_797_868_158, nanosec=155_915_355)
        assert raw_stamp_ns(serialize_message(msg)) == 1_797_868_158_155_915_355, cls
    assert raw_stamp_ns(b'\x00\x01\x00\x00\x01') is None            # truncated
    assert raw_stamp_ns(b'\x00\x02\x00\x00' + bytes(8)) is None      # not plain CDR


def test_given_a_lockstep_bag_then_the_streams_are_scored_on_the_stamps_not_the_receive_times():
    """A lockstep graph stamps simulated time and runs at a real-time factor (0.076 seen on a
    slow host): every tick is in the bag, but the receive times (wall time) span 13x as long."""
    from pprobot_tools.report import stream_summary

    topic = TOPICS['joint_states'].full_name
    rtf = 0.076
    sim_ns = np.arange(4001, dtype=np.int64) * 500_000                  # 2 s at 2 kHz
    sim_ns = np.insert(sim_ns, 1000, sim_ns[1000])                      # one tick sent twice
    receive_ns = T0_NS + (sim_ns / rtf).astype(np.int64) + np.arange(len(sim_ns))
    types = {topic: 'sensor_msgs/msg/JointState'}

    by_stamps = stream_summary({topic: receive_ns}, types, {topic: sim_ns})[topic]
    assert by_stamps['clock'] == 'header stamps'
    assert by_stamps['distinct_stamps'] == 4001 and by_stamps['count'] == 4002
    assert by_stamps['stamp_span_s'] == pytest.approx(2.0)
    assert by_stamps['fraction_of_nominal'] == pytest.approx(1.0, abs=1e-12)
    assert by_stamps['rate_hz'] == pytest.approx(2000 * rtf, rel=1e-3)  # wall-clock throughput

    by_receive = stream_summary({topic: receive_ns}, types)[topic]
    assert by_receive['clock'] == 'receive times'
    assert by_receive['fraction_of_nominal'] == pytest.approx(rtf, rel=1e-3)

    kept = np.delete(np.arange(len(sim_ns)), np.arange(2000, 2020))      # 20 ticks lost
    lossy = stream_summary({topic: receive_ns[kept]}, types, {topic: sim_ns[kept]})[topic]
    assert lossy['fraction_of_nominal'] == pytest.approx(3981 / 4001, abs=1e-12)
