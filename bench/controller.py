#!/usr/bin/env python3
"""Benchmark of ``controller_node`` fed at full rates; prints ONE JSON object on stdout.

Two set-ups, each on its own ROS_DOMAIN_ID with discovery on the local host, every process in
its own process group and stopped by id (SIGINT, SIGTERM, SIGKILL) at the end:

- ``synthetic``: the controller and a feeder process publishing ``joint_states`` at 2 kHz,
  ``joint_states_absolute`` at 66.7 Hz, ``end_effector_px`` at 200 Hz and one latched
  ``reference_px`` (a regular pose moving slightly, so the controller runs eq. 44 every tick);
- ``graph``: the four nodes of the rig (plant, tracker, reference, controller) from the default
  configuration (``config/*.yaml`` and ``config/experiments/<--experiment>.yaml``), started
  controller first so it is waiting when the plant starts.

A set-up whose domain carries a second publisher of ``joint_states`` or ``end_effector_px``
(another graph on the same ROS_DOMAIN_ID) is aborted.  Over a ``--duration`` s window after
``--warmup`` s the figures are:

- ``loop``: from the controller's own ``/diagnostics`` (one status per second, each over its
  second): ``mean_rate_hz`` (ticks counted / time), the period deviation ``|period - 0.5 ms|``
  [µs] (``p50``, ``p99``, ``p99_9``: medians over the 1 s windows; ``max``: the largest;
  ``worst_window_p99_9``), ``overruns`` (periods > 1 ms; ``overruns_after_long_tick``: those
  that followed a tick whose own work took longer than 0.5 ms, the rest woke up late) and
  ``skipped_ticks`` in the window,
  the compute time per tick [µs] (tick start to torque published: median p50 and p99, max),
  the wake-up lateness [µs], the modes of the 1 s statuses and the mode transitions and
  rejected messages counted in the window;
- ``cpu_percent``: CPU time of every process of the set-up over the window
  (``/proc/<pid>/stat`` utime + stime, all threads), in % of one core;
- graph only, ``closed_loop``: from ``ground_truth`` (polled as raw CDR, cheap) projected by
  the camera model and the received ``reference_px``, over the experiment's ``duration_s``
  from the reference's first message (the run lasts long enough): ``steady_state_error_px``
  and the other docs/ARCHITECTURE.md §6 metrics, and ``rms_vs_offline_px``, the RMS distance after the
  warm-up between the true image trajectory and the offline experiment's for the same
  configuration, both on the reference's time base (its start, from its diagnostics: the
  controller's first torque with the default ``start_on_first_command``).

``--acceptance`` (issue 5): ``graph.loop.mean_rate_hz >= 1995``.  ``--repeats n`` runs each
set-up n times and reports the run of median rate, with every run's rate.  Exit code 0 when
the acceptance holds (or is not asked), 1 when it does not, 2 on a set-up failure.
Needs the project's .venv (scripts/setup.sh).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from benchproc import Machine, cpu_s as _cpu_s, stop as _stop  # bench/ is on sys.path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
VENV_BIN = Path(sys.executable).parent
ACCEPT_RATE_HZ = 1995.0

_FEEDER = r'''
from pprobot_interfaces.realtime import sleep_until
import math, sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from geometry_msgs.msg import PointStamped
from pprobot_interfaces import *
rclpy.init()
node = Node('bench_feeder', namespace=NAMESPACE)
js = node.create_publisher(JointState, JOINT_STATES, sensor_qos())
ab = node.create_publisher(JointState, JOINT_STATES_ABSOLUTE, sensor_qos())
vi = node.create_publisher(PointStamped, END_EFFECTOR_PX, sensor_qos())
rf = node.create_publisher(PointStamped, REFERENCE_PX, latched_qos())
TH, AL = (-2.0, 0.1, 2.1), (-1.2, -1.3, -1.1)
mj = make_joint_state(0, ACTIVE_JOINTS, position=TH)
ma = make_joint_state(0, ALL_JOINTS, position=TH + AL)
mv = pixel_to_point((60.0, 70.0), 0, CAMERA_FRAME)
rf.publish(pixel_to_point((64.0, 64.0), time.time_ns(), CAMERA_FRAME))
T = 500_000
t0, ros0, k = time.monotonic_ns(), time.time_ns(), 0
end = t0 + int(float(sys.argv[1]) * 1e9)
try:
    while True:
        due, now = t0 + k * T, time.monotonic_ns()
        if now >= end:
            break
        sleep_until(due)
        stamp = ros0 + k * T
        a = 1e-3 * math.sin(k * 0.001)
        theta = (TH[0] + a, TH[1] - a, TH[2] + a)
        js.publish(fill_joint_state(mj, stamp, position=theta))
        if k % 30 == 0:
            ab.publish(fill_joint_state(ma, stamp, position=theta + AL))
        if k % 10 == 0:
            vi.publish(fill_point(mv, (60.0 + 3.0 * a, 70.0), stamp - 10 * T))
        k += 1
except KeyboardInterrupt:
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
'''


# --- processes -------------------------------------------------------------------------------

class Processes:
    """Started processes by name; all stopped (newest first) by :meth:`stop_all`."""

    def __init__(self, env, log_dir: Path):
        self.env, self.log_dir, self.procs = env, log_dir, {}

    def start(self, name: str, argv) -> subprocess.Popen:
        log = open(self.log_dir / f'{name}.log', 'wb')
        proc = subprocess.Popen([str(a) for a in argv], env=self.env, stdout=log, stderr=log,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()
        self.procs[name] = proc
        return proc

    def stop_all(self) -> dict:
        return {name: _stop(p) for name, p in reversed(list(self.procs.items()))}

    def log(self, name: str) -> str:
        return (self.log_dir / f'{name}.log').read_text(errors='replace')


def _node(exe: str, *files, params=()):
    argv = [VENV_BIN / exe, '--ros-args']
    for f in files:
        argv += ['--params-file', f]
    for p in params:
        argv += ['-p', p]
    return argv


# --- measurement -----------------------------------------------------------------------------

def _point_from_cdr(raw: bytes) -> tuple[int, float, float]:
    """(stamp ns, x, y) of a serialized geometry_msgs/PointStamped, read as the controller reads
    it (:func:`pprobot_interfaces.cdr.read_point_stamped`)."""
    from pprobot_interfaces.cdr import read_point_stamped

    m = read_point_stamped(raw)
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m.point.x, m.point.y


def _median(values):
    values = sorted(v for v in values if v is not None and math.isfinite(v))
    if not values:
        return None
    n = len(values)
    return values[n // 2] if n % 2 else 0.5 * (values[n // 2 - 1] + values[n // 2])


def _round(x, nd=1):
    return None if x is None else round(x, nd)


def loop_figures(statuses: list[dict]) -> dict:
    """Aggregate the controller's 'loop' and 'control' statuses of the window (see module doc)."""
    loops = [s for s in statuses if s['name'].endswith('loop')]
    controls = [s for s in statuses if s['name'].endswith('control')]
    if len(loops) < 2:
        return {'error': f'{len(loops)} controller loop statuses in the window'}
    f = lambda s, k: float(s['values'][k])     # noqa: E731
    first, last = loops[0], loops[-1]
    ticks = f(last, 'ticks_total') - f(first, 'ticks_total')
    span_s = (last['stamp_ns'] - first['stamp_ns']) * 1e-9
    body = loops[1:]
    modes = {}
    for c in controls:
        modes[c['values']['mode']] = modes.get(c['values']['mode'], 0) + 1
    transitions = {}
    if len(controls) >= 2:
        c0, c1 = controls[0]['values'], controls[-1]['values']
        for key in c1:
            if key.startswith('transitions_') or key.startswith('rejected_') and key.endswith('_total'):
                n = int(c1[key]) - int(c0.get(key, 0))
                if n:
                    transitions[key] = n
    return {
        'mean_rate_hz': _round(ticks / span_s, 2) if span_s > 0 else None,
        'windows': len(body),
        'period_deviation_us': {
            'p50': _round(_median(f(s, 'period_dev_p50_us') for s in body)),
            'p99': _round(_median(f(s, 'period_dev_p99_us') for s in body)),
            'p99_9': _round(_median(f(s, 'period_dev_p99_9_us') for s in body)),
            'max': _round(max(f(s, 'period_dev_max_us') for s in body)),
            'worst_window_p99_9': _round(max(f(s, 'period_dev_p99_9_us') for s in body)),
        },
        'overruns_period_gt_1ms': int(f(last, 'overruns_total') - f(first, 'overruns_total')),
        'overruns_after_long_tick': int(f(last, 'overruns_long_tick_total') - f(first, 'overruns_long_tick_total')),
        'skipped_ticks': int(f(last, 'skipped_ticks_total') - f(first, 'skipped_ticks_total')),
        'compute_us': {
            'p50': _round(_median(f(s, 'compute_p50_us') for s in body)),
            'p99': _round(_median(f(s, 'compute_p99_us') for s in body)),
            'max': _round(max(f(s, 'compute_max_us') for s in body)),
        },
        'lateness_us': {
            'p50': _round(_median(f(s, 'lateness_p50_us') for s in body)),
            'p99': _round(_median(f(s, 'lateness_p99_us') for s in body)),
        },
        'controller_cpu_percent_own': _round(_median(f(s, 'cpu_percent') for s in body)),
        'modes_seen': modes,
        'mode_transitions_and_rejects': transitions,
    }


def run_setup(kind: str, args, domain_id: int) -> dict:
    """Start one set-up, measure over the window, stop everything; return its figures."""
    import tempfile

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from pprobot_interfaces import (DIAGNOSTICS, END_EFFECTOR_PX, GROUND_TRUTH, JOINT_STATES,
                                    NAMESPACE, REFERENCE_PX, diagnostics_qos, latched_qos,
                                    stamp_to_ns)

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    log_dir = Path(tempfile.mkdtemp(prefix=f'bench_controller_{kind}_'))
    procs = Processes(env, log_dir)
    exp = CONFIG / 'experiments' / f'{args.experiment}.yaml'
    ctl_params = ['check_gains_at_start:=false'] + list(args.param)
    total_s = args.warmup + args.duration + 10.0
    rclpy.init(domain_id=domain_id)
    node = Node('controller_bench', namespace=NAMESPACE)
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                      reliability=ReliabilityPolicy.BEST_EFFORT)
    diag_sub = node.create_subscription(DiagnosticArray, DIAGNOSTICS, lambda m: None,
                                        diagnostics_qos())
    truth_sub = node.create_subscription(PointStamped, GROUND_TRUTH, lambda m: None, deep,
                                         raw=True) if kind == 'graph' else None
    ref_sub = node.create_subscription(PointStamped, REFERENCE_PX, lambda m: None,
                                       latched_qos()) if kind == 'graph' else None
    statuses, truth, refs = [], [], []
    ref_t0 = None        # the reference's start [ns], from its diagnostics
    scored_s = _experiment_duration(args)
    out: dict = {'log_dir': str(log_dir)}
    try:
        procs.start('controller', _node('controller_node', CONFIG / 'rig.yaml',
                                        CONFIG / 'controller.yaml', exp, params=ctl_params))
        if kind == 'synthetic':
            procs.start('feeder', [sys.executable, '-c', _FEEDER, str(total_s)])
        else:
            time.sleep(2.0)           # the controller is up and waiting before the plant moves
            procs.start('plant', _node('plant_node', CONFIG / 'rig.yaml', CONFIG / 'plant.yaml', exp,
                                       params=args.plant_param))
            procs.start('tracker', _node('tracker_node', CONFIG / 'rig.yaml', CONFIG / 'vision.yaml'))
            procs.start('reference', _node('reference_node', CONFIG / 'reference.yaml', exp))
        t_start = time.monotonic()
        t_window = t_start + args.warmup
        t_end = t_window + args.duration
        cpu0 = cpu1 = None
        while True:
            now = time.monotonic()
            while (r := diag_sub.handle.take_message(DiagnosticArray, False)) is not None:
                for st in r[0].status:
                    values = {kv.key: kv.value for kv in st.values}
                    if (st.name == 'pprobot/reference: reference' and ref_t0 is None
                            and values.get('waiting_for_loop') != 'true'):
                        since = float(values['time_since_start_s'])
                        ref_t0 = stamp_to_ns(r[0].header.stamp) - int(since * 1e9)
                    if st.name.startswith('pprobot/controller') and cpu0 is not None:
                        statuses.append({'name': st.name, 'stamp_ns': stamp_to_ns(r[0].header.stamp),
                                         'values': values})
            if truth_sub is not None:
                while (r := truth_sub.handle.take_message(PointStamped, True)) is not None:
                    truth.append(_point_from_cdr(r[0]))
                while (r := ref_sub.handle.take_message(PointStamped, False)) is not None:
                    refs.append((stamp_to_ns(r[0].header.stamp), r[0].point.x, r[0].point.y))
            dead = [n for n, p in procs.procs.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f'{dead[0]} exited with {procs.procs[dead[0]].returncode}: '
                                   f'{procs.log(dead[0])[-2000:]}')
            if cpu0 is None and now >= t_window:
                foreign = {t: node.count_publishers(t) for t in (JOINT_STATES, END_EFFECTOR_PX)}
                if any(n > 1 for n in foreign.values()):
                    raise RuntimeError(f'domain {domain_id} is shared with another graph '
                                       f'(publishers: {foreign}); pass another --domain-id')
                cpu0 = {n: _cpu_s(p.pid) for n, p in procs.procs.items()}
                wall0 = now
            elif cpu0 is not None and now >= t_end and (kind == 'synthetic' or (
                    ref_t0 is not None and time.time_ns() > ref_t0 + (scored_s + 0.5) * 1e9)):
                cpu1 = {n: _cpu_s(p.pid) for n, p in procs.procs.items()}
                wall1 = now
                break
            time.sleep(0.01)
    finally:
        codes = procs.stop_all()
        node.destroy_node()
        rclpy.try_shutdown()
    out['loop'] = loop_figures(statuses)
    out['cpu_percent'] = {n: round(100.0 * (cpu1[n] - cpu0[n]) / (wall1 - wall0), 1) for n in cpu1}
    out['exit_codes'] = codes
    if kind == 'graph':
        out['closed_loop'] = closed_loop_figures(truth, refs, ref_t0, args)
    return out


def _experiment_duration(args) -> float:
    from pprobot_model.experiment import load_experiment
    return load_experiment(CONFIG / 'experiments' / f'{args.experiment}.yaml').duration_s


def closed_loop_figures(truth, refs, ref_t0, args) -> dict:
    """docs/ARCHITECTURE.md §6 metrics from ground truth, and the RMS distance to the offline experiment."""
    import numpy as np

    from pprobot_model.experiment import load_experiment, run_experiment
    from pprobot_model.metrics import compute_metrics
    from pprobot_model.rig import Rig

    if len(truth) < 100 or not refs or ref_t0 is None:
        return {'error': f'{len(truth)} ground_truth samples, {len(refs)} references, '
                         f'reference start {"unknown" if ref_t0 is None else "known"}'}
    setup = load_experiment(CONFIG / 'experiments' / f'{args.experiment}.yaml')
    rig: Rig = setup.rig
    k = rig['camera.scale_px_per_m']
    c, s = math.cos(rig['camera.rotation_rad']), math.sin(rig['camera.rotation_rad'])
    (ox, oy), (cx, cy) = rig['camera.optical_axis_m'], rig['camera.image_centre_px']
    # t = 0 of the offline run is the reference's start: from its diagnostics (stamp minus
    # time_since_start_s), as its first message may be gone when this subscriber matches
    # (depth-1 transient-local keeps only the current set-point)
    t0 = ref_t0
    tr = np.array(truth, dtype=float)
    t_true = (tr[:, 0] - t0) * 1e-9
    dx, dy = tr[:, 1] - ox, tr[:, 2] - oy
    true_px = np.stack([k * (c * dx - s * dy) + cx, k * (s * dx + c * dy) + cy], axis=1)
    keep = (t_true >= 0.0) & (t_true <= setup.duration_s)     # the experiment's span, as offline
    t_true, true_px = t_true[keep], true_px[keep]
    rf = np.array(refs, dtype=float)
    metrics = compute_metrics((rf[:, 0] - t0) * 1e-9, rf[:, 1:3], t_true, true_px,
                              warmup_s=setup.warmup_s)
    out = {key: (round(v, 3) if isinstance(v, float) else v) for key, v in metrics.items()
           if key in ('steady_state_error_px', 'settling_time_s', 'overshoot_px', 'rms_error_px',
                      'segments', 'duration_s')}
    offline = run_experiment(setup)
    off_true = np.stack([np.interp(t_true, offline.t_s, offline.Xi_true_px[:, j]) for j in (0, 1)], axis=1)
    after = t_true >= setup.warmup_s
    if after.any():
        d = np.linalg.norm(true_px[after] - off_true[after], axis=1)
        out['rms_vs_offline_px'] = round(float(np.sqrt(np.mean(d ** 2))), 3)
    out['offline_steady_state_error_px'] = _round(offline.metrics['steady_state_error_px'], 3)
    out['ground_truth_samples'] = len(t_true)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--mode', choices=('synthetic', 'graph', 'both'), default='both')
    parser.add_argument('--duration', type=float, default=20.0, help='measurement window [s]')
    parser.add_argument('--warmup', type=float, default=3.0, help='before the window [s]')
    parser.add_argument('--experiment', default='paper', help='config/experiments/<name>.yaml')
    parser.add_argument('--param', action='append', default=[],
                        help='controller parameter name:=value (repeatable)')
    parser.add_argument('--plant-param', action='append', default=[],
                        help='plant parameter name:=value in the graph set-up (repeatable)')
    parser.add_argument('--repeats', type=int, default=1)
    parser.add_argument('--acceptance', action='store_true', help='exit 1 unless graph rate >= 1995 Hz')
    # 215-232: outside the test suite's 1-100 and run_graph.sh's default 42 (valid on Linux)
    parser.add_argument('--domain-id', type=int, default=215 + os.getpid() % 17)
    args = parser.parse_args(argv)
    kinds = ('synthetic', 'graph') if args.mode == 'both' else (args.mode,)
    machine = Machine()
    result = {'machine': machine.figures,
              'duration_s': args.duration, 'experiment': args.experiment, 'params': args.param,
              'plant_params': args.plant_param}
    try:
        for i, kind in enumerate(kinds):
            runs = [run_setup(kind, args, args.domain_id + i) for _ in range(args.repeats)]
            rates = [r['loop'].get('mean_rate_hz') or 0.0 for r in runs]
            median_run = sorted(zip(rates, range(len(runs))))[len(runs) // 2][1]
            result[kind] = dict(runs[median_run], all_rates_hz=rates)
    except (RuntimeError, OSError) as exc:
        result['error'] = str(exc)
        print(json.dumps(result, indent=2))
        return 2
    machine.finish()
    ok = True
    if 'graph' in result:
        rate = result['graph']['loop'].get('mean_rate_hz') or 0.0
        ok = rate >= ACCEPT_RATE_HZ
        result['acceptance'] = {'graph_mean_rate_hz': rate, 'required_hz': ACCEPT_RATE_HZ, 'holds': ok}
    print(json.dumps(result, indent=2))
    return 0 if ok or not args.acceptance else 1


if __name__ == '__main__':
    sys.exit(main())
