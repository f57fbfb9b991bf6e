"""Benchmark of ``pprobot record`` at the graph's full rates; prints ONE JSON object.

A synthetic graph (:mod:`pprobot_tools.synthetic`: joint_states, ground_truth and motor_torques at
2 kHz, 16 KiB images and end_effector_px at 200 Hz, joint_states_absolute at 66.7 Hz, reference_px,
/diagnostics) publishes for ``--duration`` s into a recorder process; repeated ``--repeat`` times
on a DDS domain of its own.  Reported per run and as medians (the machine is shared):

- ``cpu_percent_of_one_core``: the recorder's user + system CPU time over the publishing window
  (from /proc/<pid>/stat), as a percentage of one core (target <= 25);
- ``messages``: per topic, sent by the publisher, in the bag, and the ratio;
- ``drops``: sent minus recorded, and the recorder's own count from sequence-number gaps.

Usage: ``.venv/bin/python bench/recorder.py [--duration 10] [--repeat 3] [--storage mcap]``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchproc import cpu_s as _cpu_s  # bench/ is on sys.path

BIN = Path(sys.executable).parent


def _wait_text(path: Path, text: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors='replace'):
            return True
        time.sleep(0.02)
    return False


def run_once(duration_s: float, storage: str, domain: int, work: Path) -> dict:
    """One recording of the synthetic graph; returns its figures."""
    from pprobot_tools.bagfile import open_reader

    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'PYTHONUNBUFFERED': '1'}
    env.pop('ROS_LOCALHOST_ONLY', None)
    bag = work / f'bag{domain}'
    rec_log = work / f'recorder{domain}.log'
    procs = []
    try:
        with open(rec_log, 'wb') as out:
            recorder = subprocess.Popen([str(BIN / 'pprobot'), 'record', str(bag), '--storage', storage,
                                         '--progress', '0'], env=env, stdout=out, stderr=subprocess.STDOUT,
                                        start_new_session=True)
        procs.append(recorder)
        if not _wait_text(rec_log, 'topics subscribed', 30):
            raise RuntimeError(f'recorder did not start: {rec_log.read_text()}')
        time.sleep(1.5)   # let the recorder's participant settle before the publisher appears
        synthetic = subprocess.Popen([sys.executable, '-m', 'pprobot_tools.synthetic', '--duration',
                                      str(duration_s)], env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, start_new_session=True, text=True)
        procs.append(synthetic)
        # the publishing window starts once the recorder receives (its first-message lines)
        if not _wait_text(rec_log, 'first message on', 60):
            raise RuntimeError(f'recorder received nothing: {rec_log.read_text()}')
        t0, c0 = time.monotonic(), _cpu_s(recorder.pid)
        while synthetic.poll() is None and time.monotonic() - t0 < duration_s - 0.2:
            time.sleep(0.05)
        t1, c1 = time.monotonic(), _cpu_s(recorder.pid)
        stdout, stderr = synthetic.communicate(timeout=duration_s + 60)
        if synthetic.returncode != 0:
            raise RuntimeError(f'synthetic graph failed: {stderr}')
        sent = json.loads(stdout)['sent']
        os.killpg(recorder.pid, signal.SIGINT)
        recorder.wait(timeout=30)
        reader = open_reader(bag)
        try:
            got = {t: info.msgcount for t, info in reader.topics.items()}
        finally:
            reader.close()
        log = rec_log.read_text()
        own_drops = sum(int(line.rsplit('drops', 1)[1]) for line in log.splitlines()
                        if line.startswith('  /') and 'drops' in line)
        return {
            'cpu_percent_of_one_core': round(100.0 * (c1 - c0) / (t1 - t0), 1),
            'window_s': round(t1 - t0, 2),
            'messages': {t: {'sent': n, 'recorded': got.get(t, 0),
                             'ratio': round(got.get(t, 0) / n, 5) if n else None}
                         for t, n in sent.items()},
            'drops': {'sent_minus_recorded': sum(sent.values()) - sum(got.get(t, 0) for t in sent),
                      'recorder_sequence_gaps': own_drops},
            'bag_mb': round(sum(f.stat().st_size for f in bag.iterdir()) / 1e6, 1),
        }
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def main() -> int:
    """Run the benchmark and print the JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=10.0, help='seconds of publishing per run')
    ap.add_argument('--repeat', type=int, default=3, help='runs (medians are reported)')
    ap.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    a = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory(prefix='bench-recorder-') as tmp:
        for i in range(a.repeat):
            runs.append(run_once(a.duration, a.storage, 180 + (os.getpid() + i) % 40, Path(tmp)))
    topics = runs[0]['messages'].keys()
    print(json.dumps({
        'benchmark': 'recorder', 'storage': a.storage, 'duration_s': a.duration, 'repeat': a.repeat,
        'cpu_percent_of_one_core_median': statistics.median(r['cpu_percent_of_one_core'] for r in runs),
        'target_cpu_percent': 25.0,
        'ratio_recorded_median': {t: statistics.median(r['messages'][t]['ratio'] for r in runs)
                                  for t in topics},
        'drops_median': statistics.median(r['drops']['sent_minus_recorded'] for r in runs),
        'load_avg_1min': os.getloadavg()[0],
        'runs': runs,
    }, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
