#!/usr/bin/env python3
"""Lockstep graph against the offline experiment; prints ONE JSON object on stdout.

Runs ``scripts/run_graph.sh --lockstep --record`` for ``--duration`` simulated seconds of an
experiment (four nodes and the recorder, each in its own process group, on a free ROS domain,
all stopped by id), scores the bag with ``pprobot report`` and runs
``run_experiment(vision='rendered')`` on the same parameter files, then compares: every metric
(``max_metric_difference``), every torque of every tick (``torques_identical``), every measured
pixel (``pixels_identical``), and whether the bag holds every tick once.  ``--busy N`` keeps N
processes spinning at normal priority during the graph run (2 = both cores busy).  Also: the
real-time factor (simulated / wall seconds of the plant's run) and the wall time of the offline
run.  Exit code 0 after a complete run (equal or not), 2 when the graph failed.

Usage: ``.venv/bin/python bench/lockstep.py [--duration 20] [--experiment paper] [--busy 2]``
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchproc import Machine  # bench/ is on sys.path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent


T_NS = 500_000


def _pixels_equal(meas_ns, meas_px, offline) -> bool:
    from pprobot_model.lockstep import SIM_EPOCH_NS
    stamps, first = np.unique(np.asarray(meas_ns, dtype=np.int64), return_index=True)
    want = SIM_EPOCH_NS + np.round(offline.t_exposure_s * 1e9).astype(np.int64)
    return bool(np.array_equal(stamps, want) and
                np.array_equal(np.asarray(meas_px)[first], offline.Xi_meas_px, equal_nan=True))


def _compare(report: dict, offline, bag: Path, duration_s: float) -> dict:
    from pprobot_model.lockstep import SIM_EPOCH_NS
    from pprobot_tools.report import read_series

    diffs = {}
    for key, b in offline.metrics.items():
        if key == 'per_segment' or key not in report:
            continue
        a = report[key]
        diffs[key] = 0.0 if a == b else (abs(a - b) if None not in (a, b) else float('inf'))
    s = read_series(bag)
    n = int(round(duration_s / 0.0005))
    ticks = (np.asarray(s.tau_ns, dtype=np.int64) - SIM_EPOCH_NS) // T_NS
    every_tick = sorted(set(ticks.tolist())) == list(range(n))
    # a tick the plant sent again is answered again: same stamp, same torque
    same = every_tick and all(np.array_equal(row, offline.tau_nm[k])
                              for k, row in zip(ticks, np.asarray(s.tau_nm)))
    return {
        'metrics_compared': len(diffs),
        'max_metric_difference': max(diffs.values()) if diffs else None,
        'metrics_differing': sorted(k for k, d in diffs.items() if d > 1e-9),
        'bag_ticks': {'motor_torques': int(len(set(ticks.tolist()))),
                      'ground_truth': int(len(set(np.asarray(s.gt_ns).tolist()))), 'expected': n},
        'every_tick': bool(every_tick),
        'repeated_torques': int(len(ticks) - len(set(ticks.tolist()))),
        'torques_identical': bool(same),
        'pixels_identical': bool(_pixels_equal(s.meas_ns, s.meas_px, offline)),
        'steady_state_error_px': {'graph': report.get('steady_state_error_px'),
                                  'offline': offline.metrics.get('steady_state_error_px')},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=20.0, help='simulated seconds [s]')
    ap.add_argument('--experiment', default='paper', help='config/experiments/NAME.yaml')
    ap.add_argument('--busy', type=int, default=0, help='spinning processes during the run')
    ap.add_argument('--domain-id', type=int, default=None, help='ROS domain (default: 233-? free by pid)')
    a = ap.parse_args(argv)
    exp = ROOT / 'config' / 'experiments' / f'{a.experiment}.yaml'
    domain = a.domain_id if a.domain_id is not None else 150 + os.getpid() % 60
    machine = Machine()
    with tempfile.TemporaryDirectory(prefix='pprobot-lockstep-') as tmp:
        tmp = Path(tmp)
        bag = tmp / 'bag'
        busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'], start_new_session=True)
                for _ in range(a.busy)]
        t0 = time.monotonic()
        try:
            run = subprocess.run(['bash', str(ROOT / 'scripts' / 'run_graph.sh'), '--lockstep',
                                  '--experiment', str(exp), '--duration', str(a.duration),
                                  '--record', str(bag), '--domain-id', str(domain),
                                  '--log-dir', str(tmp / 'logs'), '--health-timeout', '120'],
                                 capture_output=True, text=True, timeout=3600)
        finally:
            for p in busy:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        graph_wall_s = time.monotonic() - t0
        if run.returncode != 0:
            print(json.dumps({'bench': 'lockstep', 'error': run.stdout[-3000:] + run.stderr[-2000:]}))
            return 2
        rtf = re.search(r'([0-9.]+) s simulated in ([0-9.]+) s of wall time: real-time factor ([0-9.]+)',
                        run.stdout)
        from pprobot_model.experiment import load_experiment, run_experiment
        from pprobot_tools.report import make_report
        report, _ = make_report(bag, tmp / 'report', [ROOT / 'config' / 'rig.yaml'], pictures=False)
        setup = load_experiment(exp).replace(vision='rendered')
        t1 = time.perf_counter()
        offline = run_experiment(setup, duration_s=a.duration)
        offline_wall_s = time.perf_counter() - t1
        out = {
            'bench': 'lockstep', 'experiment': a.experiment, 'duration_s': a.duration,
            'busy_processes': a.busy, 'machine': machine.finish(),
            'real_time_factor': float(rtf.group(3)) if rtf else None,
            'plant_wall_s': float(rtf.group(2)) if rtf else None,
            'graph_wall_s_including_start_and_stop': round(graph_wall_s, 2),
            'offline_rendered_wall_s': round(offline_wall_s, 3),
            **_compare(report, offline, bag, a.duration),
        }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
