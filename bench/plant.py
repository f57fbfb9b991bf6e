#!/usr/bin/env python3
"""Benchmark of ``plant_node`` at full rates; prints ONE JSON object on stdout.

Starts the node in its own process (own process group, its own ROS_DOMAIN_ID, discovery on the
local host) with ``config/rig.yaml`` and the load torque overridden to zero, so that with no
``motor_torques`` (zero torque) the end effector must stay put.  This process subscribes to its
streams and, over a ``--duration`` s window after a warm-up, measures:

- ``rates_hz``: messages per second of ``joint_states``, ``ground_truth``,
  ``joint_states_absolute`` and ``camera/image_raw`` received here (another process), with the
  acceptance of issue 3 (``joint_states`` >= 1990 Hz, image 200 +- 2 Hz, absolute 66.7 +- 1 Hz);
- ``joint_states_interarrival_us``: p50/p99/max of the receive-time differences (middleware
  receive stamps) and ``joint_states_lost`` (gaps in the publication sequence numbers);
- ``image_latency_us``: receive time minus the image stamp (the exposure);
- ``cpu_percent``: the node's CPU time (``/proc/<pid>/stat`` utime + stime, all threads) over
  the window, in % of one core;
- ``node_diagnostics``: the node's own figures from its last ``/diagnostics`` (tick period,
  tick and step compute time p50/p99, overruns, stalls, its CPU %);
- ``ground_truth_drift_m`` / ``_px``: largest distance of the ground truth from its first sample.

``--subscriber-priority p`` runs this measuring process (and its DDS threads) at SCHED_FIFO p, so
that on a loaded machine the instrument does not drop samples the node sent (``joint_states_lost``
tells).  ``--repeats n`` runs it n times and prints the run of median CPU with every run's key figures.
``--commands`` adds a helper process publishing zero ``motor_torques`` at 2 kHz (the node then
also takes and validates a command every tick).  ``--param name:=value`` passes node parameters.

Needs: the project's .venv (scripts/setup.sh).  Exit code 0 when the acceptance holds, 1 when it
does not, 2 on a setup failure.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchproc import StealWindow, cpu_s as _cpu_s, stop as _stop  # bench/ is on sys.path

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent

ACCEPT = {'joint_states': (1990.0, None), 'camera_image': (198.0, 202.0),
          'joint_states_absolute': (1000.0 / 15.0 - 1.0, 1000.0 / 15.0 + 1.0)}

_TORQUE_PUBLISHER = r'''
from pprobot_interfaces.realtime import sleep_until
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from pprobot_interfaces import ACTIVE_JOINTS, MOTOR_TORQUES, NAMESPACE, command_qos, \
    fill_joint_state, make_joint_state
rclpy.init()
node = Node('bench_torques', namespace=NAMESPACE)
pub = node.create_publisher(JointState, MOTOR_TORQUES, command_qos())
msg = make_joint_state(0, ACTIVE_JOINTS, effort=(0.0, 0.0, 0.0))
clock = node.get_clock()
period = 500_000
deadline = time.monotonic_ns()
end = deadline + int(float(sys.argv[1]) * 1e9)
try:
    while deadline < end:
        deadline += period
        sleep_until(deadline)
        pub.publish(fill_joint_state(msg, clock.now().nanoseconds, effort=(0.0, 0.0, 0.0)))
except KeyboardInterrupt:
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
'''


def _percentiles(values, qs=(50, 99)) -> dict:
    import numpy as np
    if len(values) == 0:
        return {f'p{q}': None for q in qs} | {'max': None}
    a = np.asarray(values, dtype=float)
    out = {f'p{q}': round(float(np.percentile(a, q)), 1) for q in qs}
    out['max'] = round(float(a.max()), 1)
    return out


def _number(text):
    """A diagnostics value as a float (None stays None)."""
    try:
        return None if text is None else round(float(text), 1)
    except ValueError:
        return text


def measure(args, env) -> dict:
    """Run the node, subscribe, and return the figures."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image, JointState

    from pprobot_interfaces import (ALL_JOINTS, CAMERA_IMAGE, DIAGNOSTICS, GROUND_TRUTH,
                                    IMAGE_ENCODING, JOINT_STATES, JOINT_STATES_ABSOLUTE, NAMESPACE,
                                    diagnostics_qos, stamp_to_ns)

    overrides = tempfile.NamedTemporaryFile('w', suffix='.yaml', delete=False)
    overrides.write('/**/plant:\n  ros__parameters:\n    load:\n'
                    '      active_torque_nm: [0.0, 0.0, 0.0]\n')
    overrides.close()
    argv = shlex.split(args.node_cmd) if args.node_cmd else [str(VENV_BIN / 'plant_node')]
    argv += ['--ros-args', '--params-file', str(ROOT / 'config/rig.yaml'),
            '--params-file', overrides.name]
    for p in args.param:
        argv += ['-p', p]
    procs = []
    node_proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
    procs.append(node_proc)
    rclpy.init(domain_id=int(env['ROS_DOMAIN_ID']))
    node = Node('plant_bench', namespace=NAMESPACE)
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.BEST_EFFORT)
    topics = {'joint_states': (JointState, JOINT_STATES), 'ground_truth': (PointStamped, GROUND_TRUTH),
              'joint_states_absolute': (JointState, JOINT_STATES_ABSOLUTE),
              'camera_image': (Image, CAMERA_IMAGE)}
    subs = {name: node.create_subscription(t, topic, lambda m: None, deep, raw=True)
            for name, (t, topic) in topics.items()}
    diag_sub = node.create_subscription(DiagnosticArray, DIAGNOSTICS, lambda m: None, diagnostics_qos())
    received = {name: [] for name in topics}   # (receive ns, publication seq, raw bytes or None)
    keep_raw = {'ground_truth', 'joint_states_absolute', 'camera_image'}
    diagnostics = []
    try:
        if args.commands:
            procs.append(subprocess.Popen(
                [sys.executable, '-c', _TORQUE_PUBLISHER, str(args.warmup + args.duration + 30.0)],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                stdin=subprocess.DEVNULL, start_new_session=True))
        t_first = None
        deadline_start = time.monotonic() + 30.0
        window = None
        cpu0 = cpu1 = None
        while True:
            got = False
            for name, sub in subs.items():
                take = sub.handle.take_message
                while (r := take(topics[name][0], True)) is not None:
                    got = True
                    info = r[1]
                    received[name].append((info['received_timestamp'], info['publication_sequence_number'],
                                           r[0] if name in keep_raw else None))
            while (r := diag_sub.handle.take_message(DiagnosticArray, False)) is not None:
                diagnostics.append(r[0])
            now = time.monotonic()
            if t_first is None:
                if got and received['joint_states']:
                    t_first = now
                elif now > deadline_start or node_proc.poll() is not None:
                    err = node_proc.stderr.read().decode(errors='replace') if node_proc.poll() is not None else ''
                    raise RuntimeError(f'no joint_states from plant_node within 30 s {err}')
            elif window is None and now >= t_first + args.warmup:
                window = (time.time_ns(), time.time_ns() + int(args.duration * 1e9))
                cpu0, wall0 = _cpu_s(node_proc.pid), time.monotonic()
                steal = StealWindow()
            elif window is not None and time.time_ns() >= window[1]:
                cpu1, wall1 = _cpu_s(node_proc.pid), time.monotonic()
                steal_percent = steal.percent()
                break
            if not got:
                time.sleep(0.0005)
        # one more diagnostics message fully inside the window
        end_wait = time.monotonic() + 1.5
        n_diag = len(diagnostics)
        while time.monotonic() < end_wait and len(diagnostics) == n_diag:
            while (r := diag_sub.handle.take_message(DiagnosticArray, False)) is not None:
                diagnostics.append(r[0])
            time.sleep(0.01)
    finally:
        codes = [_stop(p) for p in reversed(procs)]
        node.destroy_node()
        rclpy.try_shutdown()
        os.unlink(overrides.name)

    t0, t1 = window
    duration_s = (t1 - t0) * 1e-9
    inwin = {name: [m for m in msgs if t0 <= m[0] < t1] for name, msgs in received.items()}
    rates = {name: round(len(m) / duration_s, 2) for name, m in inwin.items()}
    js = inwin['joint_states']
    arrivals = [(b[0] - a[0]) * 1e-3 for a, b in zip(js, js[1:])]
    seqs = [m[1] for m in js]
    lost = sum(max(0, b - a - 1) for a, b in zip(seqs, seqs[1:]))
    images = [deserialize_message(m[2], Image) for m in inwin['camera_image']]
    image_latency = [(m[0] - stamp_to_ns(img.header.stamp)) * 1e-3
                     for m, img in zip(inwin['camera_image'], images)]
    image_stamp_period = [(stamp_to_ns(b.header.stamp) - stamp_to_ns(a.header.stamp)) * 1e-3
                          for a, b in zip(images, images[1:])]
    absolute = [deserialize_message(m[2], JointState) for m in inwin['joint_states_absolute']]
    truth = [deserialize_message(m[2], PointStamped) for m in inwin['ground_truth']]
    x0, y0 = truth[0].point.x, truth[0].point.y
    drift_m = max(((p.point.x - x0) ** 2 + (p.point.y - y0) ** 2) ** 0.5 for p in truth)
    diag = {}
    for status in diagnostics[-1].status if diagnostics else ():
        diag[status.name.split(': ', 1)[-1]] = {kv.key: kv.value for kv in status.values}
    loop = diag.get('loop', {})
    checks = {}
    for name, (lo, hi) in ACCEPT.items():
        checks[name] = rates[name] >= lo and (hi is None or rates[name] <= hi)
    checks['no_drift'] = drift_m < 1e-6
    checks['images_mono8_128x128'] = all(
        i.encoding == IMAGE_ENCODING and i.width == 128 and i.height == 128 and len(i.data) == 128 * 128
        for i in images)
    checks['absolute_names'] = all(tuple(a.name) == ALL_JOINTS for a in absolute)
    return {
        'bench': 'plant_node', 'duration_s': round(duration_s, 3), 'warmup_s': args.warmup,
        'commands_hz': 2000 if args.commands else 0, 'params': args.param,
        'subscriber_priority': args.subscriber_priority,
        'node_cmd': args.node_cmd or 'plant_node',
        'load_avg_1min': float(Path('/proc/loadavg').read_text().split()[0]),
        'steal_percent': steal_percent,
        'rates_hz': rates,
        'joint_states_interarrival_us': _percentiles(arrivals), 'joint_states_lost': lost,
        'image_latency_us': _percentiles(image_latency),
        'image_stamp_period_us': _percentiles(image_stamp_period),
        'cpu_percent': round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 1),
        'node_diagnostics': {k: _number(loop.get(k)) for k in (
            'tick_rate_hz', 'tick_period_p50_us', 'tick_period_p99_us', 'tick_period_max_us',
            'lateness_p50_us', 'lateness_p99_us', 'tick_compute_p50_us', 'tick_compute_p99_us',
            'step_compute_p50_us', 'step_compute_p99_us', 'overruns', 'stalls', 'skipped_ticks',
            'cpu_percent')},
        'ground_truth_drift_m': drift_m, 'ground_truth_drift_px': drift_m * 600.0,
        'node_exit_codes': codes,
        'acceptance': checks, 'accepted': all(checks.values()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=10.0, help='measurement window [s]')
    parser.add_argument('--warmup', type=float, default=2.0, help='time before the window [s]')
    parser.add_argument('--commands', action='store_true',
                        help='also publish zero motor_torques at 2 kHz from a helper process')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='node parameter for plant_node (repeatable)')
    parser.add_argument('--repeats', type=int, default=1,
                        help='runs; the JSON is the run of median CPU, with every run\'s key figures')
    parser.add_argument('--subscriber-priority', type=int, default=0,
                        help='SCHED_FIFO priority of this measuring process (and its DDS threads), '
                             '0 = normal; keeps the instrument from dropping samples on a loaded machine')
    parser.add_argument('--node-cmd', default=None,
                        help='command running the node instead of plant_node (e.g. an installed one)')
    parser.add_argument('--domain', type=int, default=None, help='ROS_DOMAIN_ID (default: from the pid)')
    args = parser.parse_args(argv)
    env = dict(os.environ)
    env.pop('ROS_LOCALHOST_ONLY', None)
    env['ROS_DOMAIN_ID'] = str(args.domain if args.domain is not None else 101 + os.getpid() % 100)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    if args.subscriber_priority > 0:
        # reset on fork: the node and the torque publisher keep their own scheduling
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                              os.sched_param(args.subscriber_priority))
    runs = []
    try:
        for _ in range(max(1, args.repeats)):
            runs.append(measure(args, env))
    except RuntimeError as exc:
        print(json.dumps({'bench': 'plant_node', 'error': str(exc)}))
        return 2
    result = sorted(runs, key=lambda r: r['cpu_percent'])[len(runs) // 2]
    if len(runs) > 1:
        result['repeats'] = {
            'cpu_percent': [r['cpu_percent'] for r in runs],
            'joint_states_hz': [r['rates_hz']['joint_states'] for r in runs],
            'camera_image_hz': [r['rates_hz']['camera_image'] for r in runs],
            'joint_states_absolute_hz': [r['rates_hz']['joint_states_absolute'] for r in runs],
            'interarrival_p99_us': [r['joint_states_interarrival_us']['p99'] for r in runs],
            'joint_states_lost': [r['joint_states_lost'] for r in runs],
            'node_tick_period_p99_us': [r['node_diagnostics']['tick_period_p99_us'] for r in runs],
            'node_step_compute_p50_us': [r['node_diagnostics']['step_compute_p50_us'] for r in runs],
            'load_avg_1min': [r['load_avg_1min'] for r in runs],
            'steal_percent': [r['steal_percent'] for r in runs],
            'accepted': [r['accepted'] for r in runs],
        }
        result['accepted'] = all(r['accepted'] for r in runs)
    print(json.dumps(result))
    return 0 if result['accepted'] else 1


if __name__ == '__main__':
    sys.exit(main())
