#!/usr/bin/env python3
"""Benchmark of the marker tracker and of ``tracker_node``; prints ONE JSON object on stdout.

Measures (issue 4's acceptance figures):

- ``tracker``: per-frame time of the ROS-free :class:`MarkerTracker` on 128 x 128 frames
  (``time.perf_counter_ns`` around ``update``), p50/p99/max in µs over ``--frames`` frames,
  ``--repeats`` times, the median of each figure quoted (the machine has 2 cores and other work
  may run).  ``roi``: a marker moving on a Lissajous path (the ROI path, the normal case);
  ``full_frame``: frames at random positions with the ROI disabled (the re-acquisition path).
  Target p99 <= 100 µs.  ``roi_paced``: the ROI path again, sleeping ``1 / --rate`` s before
  each frame as the node does between images (cold caches: the cost the node really pays).
- ``accuracy``: RMS and largest error [px] over ``--accuracy-frames`` frames at uniform random
  sub-pixel positions, without noise and with Gaussian noise of 2 grey levels (targets 0.05 and
  0.1 px RMS), the rig's default blur.
- ``node``: for each executor, ``tracker_node`` in its own process fed by a camera process
  publishing pre-rendered images at ``--rate`` Hz (own loop sleeping to absolute deadlines),
  each stamped with its send time (``time.time_ns()``); this process receives
  ``end_effector_px`` (raw subscription, receive time ``time.time_ns()`` in the callback) and
  computes the image -> pixel latency = receive time - stamp, both on this machine's clock
  (p50/p99/max in ms over the ``--duration`` s window after a ``--warmup``); the node's CPU in
  % of one core from ``/proc/<pid>/stat`` (utime + stime, all threads) over the window; the
  frames lost (sent in the window, no pixel back); and the node's own ``/diagnostics``.
  Target latency p50 <= 1 ms.

Every child process runs in its own process group on its own ROS_DOMAIN_ID (discovery on the
local host) and is stopped by id (SIGINT, SIGTERM, SIGKILL) when the run ends or fails.

Needs: the project's .venv (scripts/setup.sh).  Usage: ``.venv/bin/python bench/tracker.py
[--duration 20] [--skip-node]``.  Exit code 0 when every target holds, 1 when one does not,
2 on a setup failure.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchproc import cpu_s as _cpu_s, stop as _stop_group  # bench/ is on sys.path
from pprobot_model.registry import TRACKER_EXECUTORS as EXECUTORS  # the node's choices

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
TARGETS = {'tracker_p99_us': 100.0, 'rms_noiseless_px': 0.05, 'rms_noise_sigma2_px': 0.1,
           'latency_p50_ms': 1.0}

_CAMERA = r'''
from pprobot_interfaces.realtime import sleep_until
import json, math, sys, time
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import Image
from pprobot_interfaces import CAMERA_IMAGE, NAMESPACE, fill_image, make_image_buffer, sensor_qos
from pprobot_model.camera import MarkerRenderer
from pprobot_model.rig import Rig

rate_hz, duration_s, stamps_path = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
render = MarkerRenderer(Rig.default(), seed=1).render
frames = [render((64.0 + 30.0 * math.sin(2 * math.pi * k / 400),
                  64.0 + 25.0 * math.sin(4 * math.pi * k / 400 + 0.3))) for k in range(400)]
rclpy.init()
node = Node('bench_camera', namespace=NAMESPACE)
pub = node.create_publisher(Image, CAMERA_IMAGE, sensor_qos())
msg = make_image_buffer()
deadline = time.monotonic() + 10.0
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
time.sleep(0.5)  # let the tracker's reader discover this writer too
stamps = []
period_ns = int(1e9 / rate_hz)
next_ns = time.monotonic_ns()
end_ns = next_ns + int(duration_s * 1e9)
try:
    while next_ns < end_ns:
        sleep_until(next_ns)
        stamp = time.time_ns()
        pub.publish(fill_image(msg, frames[len(stamps) % len(frames)], stamp))
        stamps.append(stamp)
        next_ns += period_ns
except KeyboardInterrupt:
    pass
finally:
    with open(stamps_path, 'w') as f:
        json.dump(stamps, f)
    node.destroy_node()
    rclpy.try_shutdown()
'''


# --- helpers ----------------------------------------------------------------------------------

def _summary(values_s, scale: float, digits: int = 1) -> dict:
    a = np.asarray(values_s, dtype=float) * scale
    if a.size == 0:
        return {'p50': None, 'p99': None, 'max': None}
    return {'p50': round(float(np.percentile(a, 50)), digits),
            'p99': round(float(np.percentile(a, 99)), digits),
            'max': round(float(a.max()), digits)}


def _median_of(runs: list[dict]) -> dict:
    return {k: round(statistics.median(r[k] for r in runs), 1) for k in runs[0]}


def _stop(proc: subprocess.Popen) -> int:
    """SIGINT, 3 s, SIGTERM, 2 s, SIGKILL to the process group of ``proc`` while it lives."""
    return _stop_group(proc, (3.0, 2.0, None))


def _start(argv, env, log_dir: Path, name: str) -> subprocess.Popen:
    out = open(log_dir / f'{name}.stdout.log', 'wb')
    err = open(log_dir / f'{name}.stderr.log', 'wb')
    proc = subprocess.Popen([str(a) for a in argv], env=env, stdout=out, stderr=err,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    out.close()
    err.close()
    return proc


# --- the ROS-free tracker ---------------------------------------------------------------------

def bench_tracker(n_frames: int, repeats: int, rate_hz: float) -> dict:
    from pprobot_model.camera import MarkerRenderer
    from pprobot_model.rig import Rig
    from pprobot_vision.tracker import MarkerTracker, TrackerConfig

    render = MarkerRenderer(Rig.default(), seed=2).render
    k = np.arange(n_frames)
    path = np.stack([64 + 30 * np.sin(2 * np.pi * k / 1000),
                     64 + 25 * np.sin(4 * np.pi * k / 1000 + 0.3)], axis=1)
    moving = [render(Xi) for Xi in path]
    rng = np.random.default_rng(2)
    scattered = [render(Xi) for Xi in rng.uniform(10.0, 118.0, size=(n_frames, 2))]
    out = {'frames': n_frames, 'repeats': repeats, 'image_px': [128, 128]}
    for name, frames, config in (('roi', moving, TrackerConfig()),
                                 ('full_frame', scattered, TrackerConfig(roi_half_size_px=0))):
        runs = []
        for _ in range(repeats):
            tracker = MarkerTracker(config)
            times = np.empty(n_frames)
            found = 0
            clock = time.perf_counter_ns
            for i, image in enumerate(frames):
                t0 = clock()
                result = tracker.update(image)
                times[i] = clock() - t0
                found += result.found
            if found != n_frames:
                raise RuntimeError(f'{name}: {n_frames - found} frames lost')
            runs.append(_summary(times, 1e-3))
        out[f'{name}_us'] = _median_of(runs)
    # the same ROI path paced like the camera: sleeping between frames leaves the caches cold
    # (and, on a loaded VM, the core to others), which is what the node sees at 200 Hz
    n_paced = min(n_frames, 1000)
    tracker = MarkerTracker()
    times = np.empty(n_paced)
    for i in range(n_paced):
        time.sleep(1.0 / rate_hz)
        t0 = time.perf_counter_ns()
        tracker.update(moving[i])
        times[i] = time.perf_counter_ns() - t0
    out['roi_paced_us'] = {'frames': n_paced, 'rate_hz': rate_hz, **_summary(times, 1e-3)}
    return out


def bench_accuracy(n_frames: int) -> dict:
    from pprobot_model.camera import MarkerRenderer
    from pprobot_model.rig import Rig
    from pprobot_vision.tracker import MarkerTracker

    out = {'frames': n_frames, 'positions': 'uniform in [10, 118]^2 px',
           'blur_sigma_px': Rig.default()['camera.blur_sigma_px']}
    for key, noise in (('noiseless', 0.0), ('noise_sigma2', 2.0)):
        render = MarkerRenderer(Rig.default(camera__noise_std=noise), seed=4).render
        rng = np.random.default_rng(4)
        tracker = MarkerTracker()
        errors = np.empty((n_frames, 2))
        for i in range(n_frames):
            Xi = rng.uniform(10.0, 118.0, size=2)
            result = tracker.update(render(Xi))
            errors[i] = result.Xi_px - Xi  # NaN (and a failed target) if lost
        norms = np.hypot(errors[:, 0], errors[:, 1])
        out[f'rms_{key}_px'] = round(float(np.sqrt(np.mean(norms ** 2))), 4)
        out[f'max_{key}_px'] = round(float(np.max(norms)), 4)
        out[f'mean_{key}_px'] = [round(float(v), 4) for v in errors.mean(axis=0)]
    return out


# --- the node ---------------------------------------------------------------------------------

def bench_node(executor: str, args, env, log_dir: Path) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import deserialize_message

    from pprobot_interfaces import (DIAGNOSTICS, END_EFFECTOR_PX, NAMESPACE, TRACKER_NODE,
                                    diagnostic_name, diagnostics_qos, sensor_qos, stamp_to_ns)

    tracker = _start([VENV_BIN / 'tracker_node', '--ros-args', '--params-file',
                      ROOT / 'config' / 'vision.yaml', '-p', f'executor:={executor}'],
                     env, log_dir, f'tracker_{executor}')
    camera = None
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    try:
        node = rclpy.create_node('bench_tracker', namespace=NAMESPACE, context=context)
        received: list[tuple[int, bytes]] = []
        statuses: list = []
        sub = node.create_subscription(
            PointStamped, END_EFFECTOR_PX, lambda data: received.append((time.time_ns(), data)),
            sensor_qos(), raw=True)
        node.create_subscription(DiagnosticArray, DIAGNOSTICS, statuses.append, diagnostics_qos())
        spinner = EventsExecutor(context=context)
        spinner.add_node(node)
        deadline = time.monotonic() + 15.0
        while sub.get_publisher_count() < 1:
            if time.monotonic() > deadline or tracker.poll() is not None:
                raise RuntimeError(f'tracker_node did not come up (exit {tracker.poll()}), '
                                   f'see {log_dir}')
            spinner.spin_once(timeout_sec=0.05)
        stamps_path = log_dir / f'stamps_{executor}.json'
        camera = _start([sys.executable, '-c', _CAMERA, args.rate, args.warmup + args.duration,
                         stamps_path], env, log_dir, f'camera_{executor}')
        # the window opens when the first pixel is back plus the warm-up
        while not received and camera.poll() is None:
            spinner.spin_once(timeout_sec=0.05)
        if not received:
            raise RuntimeError(f'no {END_EFFECTOR_PX} received, see {log_dir}')
        window_open = time.monotonic() + args.warmup
        while time.monotonic() < window_open and camera.poll() is None:
            spinner.spin_once(timeout_sec=0.05)
        t0_ns, cpu0, cam_cpu0, wall0 = time.time_ns(), _cpu_s(tracker.pid), \
            _cpu_s(camera.pid), time.monotonic()
        cpu1 = cam_cpu1 = None
        while camera.poll() is None:
            spinner.spin_once(timeout_sec=0.05)
            try:
                cpu1, cam_cpu1, wall1 = _cpu_s(tracker.pid), _cpu_s(camera.pid), time.monotonic()
            except (FileNotFoundError, ProcessLookupError):
                break
        t1_ns = time.time_ns()
        drain = time.monotonic() + 0.5
        while time.monotonic() < drain:
            spinner.spin_once(timeout_sec=0.05)
        sent = json.loads(stamps_path.read_text())
        window = [s for s in sent if t0_ns <= s <= t1_ns - 50_000_000]
        back = {}
        for recv_ns, data in received:
            back[stamp_to_ns(deserialize_message(data, PointStamped).header.stamp)] = recv_ns
        latencies = [back[s] - s for s in window if s in back]
        name = diagnostic_name(TRACKER_NODE, 'tracking')
        last = {}
        for array in statuses:
            for status in array.status:
                if status.name == name:
                    last = {kv.key: kv.value for kv in status.values}
        keep = ('frames', 'lost_frames', 'reacquisitions', 'rejected_total', 'processing_p50_us',
                'processing_p99_us', 'processing_max_us', 'image_age_p50_ms', 'image_age_p99_ms')
        spinner.shutdown()
        node.destroy_node()
        return {
            'rate_hz': args.rate, 'window_s': round(wall1 - wall0, 2),
            'frames_sent': len(window), 'frames_received': len(latencies),
            'frames_lost': len(window) - len(latencies),
            'latency_ms': _summary(latencies, 1e-6, 3),
            'cpu_percent': round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 1),
            'camera_process_cpu_percent': round(100.0 * (cam_cpu1 - cam_cpu0) / (wall1 - wall0), 1),
            'node_diagnostics': {k: float(last[k]) for k in keep if k in last},
            'tracker_exit_code': _stop(tracker),
        }
    finally:
        if camera is not None:
            _stop(camera)
        _stop(tracker)
        context.try_shutdown()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=6000, help='frames per timing run')
    parser.add_argument('--repeats', type=int, default=3, help='timing runs (median quoted)')
    parser.add_argument('--accuracy-frames', type=int, default=2000)
    parser.add_argument('--rate', type=float, default=200.0, help='camera rate [Hz]')
    parser.add_argument('--duration', type=float, default=20.0, help='node window [s]')
    parser.add_argument('--warmup', type=float, default=2.0, help='node warm-up [s]')
    parser.add_argument('--executors', default=','.join(EXECUTORS),
                        help='comma-separated executors of the node runs')
    parser.add_argument('--skip-node', action='store_true', help='only the ROS-free figures')
    parser.add_argument('--domain', type=int, default=None,
                        help='ROS_DOMAIN_ID (default 101 + pid %% 100)')
    args = parser.parse_args(argv)

    result = {'machine': {'cpus': os.cpu_count(), 'loadavg_1min_start': os.getloadavg()[0]}}
    result['tracker'] = bench_tracker(args.frames, args.repeats, args.rate)
    result['accuracy'] = bench_accuracy(args.accuracy_frames)
    ok = (result['tracker']['roi_us']['p99'] <= TARGETS['tracker_p99_us']
          and result['accuracy']['rms_noiseless_px'] <= TARGETS['rms_noiseless_px']
          and result['accuracy']['rms_noise_sigma2_px'] <= TARGETS['rms_noise_sigma2_px'])
    if not args.skip_node:
        env = dict(os.environ)
        env.pop('ROS_LOCALHOST_ONLY', None)
        env['ROS_DOMAIN_ID'] = str(args.domain if args.domain is not None
                                   else 101 + os.getpid() % 100)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env['PYTHONUNBUFFERED'] = '1'
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        result['node'] = {}
        with tempfile.TemporaryDirectory(prefix='bench_tracker_') as tmp:
            for executor in args.executors.split(','):
                try:
                    result['node'][executor] = bench_node(executor, args, env, Path(tmp))
                except Exception as exc:  # a setup failure: report it with the logs
                    logs = {p.name: p.read_text(errors='replace')[-2000:]
                            for p in Path(tmp).glob('*.log')}
                    print(json.dumps({'error': str(exc), 'logs': logs, **result}, indent=1))
                    return 2
                ok = ok and result['node'][executor]['latency_ms']['p50'] <= \
                    TARGETS['latency_p50_ms']
    result['machine']['loadavg_1min_end'] = os.getloadavg()[0]
    result['targets'] = TARGETS
    result['targets_met'] = ok
    print(json.dumps(result, indent=1))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
