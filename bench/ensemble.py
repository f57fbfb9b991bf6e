#!/usr/bin/env python3
"""Benchmark: simulated run-seconds per wall second, ensemble engine against the scalar experiment.

Prints one JSON object with, in the same session:

- ``scalar``: ``run_experiment`` of the paper's experiment (one run of ``--duration`` s, the
  median of ``--repeats``): its real-time factor, which is also its run-seconds per wall second;
- ``ensemble``: :func:`pprobot_model.ensemble.run_ensemble` in this process, for each ensemble
  size of ``--sizes`` (runs of the paper's experiment with different seeds): run-seconds per wall
  second and per CPU second (the CPU figure is less sensitive to other work on the machine);
- ``sweep``: the whole ``pprobot sweep`` command (process start to exit, ``--sweep-runs`` x
  ``--duration`` s over ``--workers`` local processes), timed from outside, median of
  ``--sweep-repeats``; the issue's goal is >= 1000 run-seconds per wall second for 256 x 10 s.

Usage: .venv/bin/python bench/ensemble.py [--duration 10] [--repeats 3] [--sizes 16,64,128,256]
                                          [--sweep-runs 256] [--sweep-repeats 1] [--workers 2]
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchproc import Machine  # noqa: E402

from pprobot_model.ensemble import run_ensemble  # noqa: E402
from pprobot_model.experiment import load_experiment, run_experiment  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / 'config/experiments/paper.yaml'


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=10.0, help='simulated time per run [s]')
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--sizes', default='16,64,128,256', help='ensemble sizes to time in process')
    ap.add_argument('--ensemble-duration', type=float, default=2.0,
                    help='simulated time per run of the in-process ensemble timings [s]')
    ap.add_argument('--sweep-runs', type=int, default=256, help='runs of the timed pprobot sweep (0: skip)')
    ap.add_argument('--sweep-repeats', type=int, default=1)
    ap.add_argument('--workers', type=int, default=os.cpu_count() or 1)
    a = ap.parse_args()
    machine = Machine()
    setup = load_experiment(PAPER)

    walls = [_timed(lambda: run_experiment(setup, a.duration)) for _ in range(a.repeats)]
    w = statistics.median(x[0] for x in walls)
    c = statistics.median(x[1] for x in walls)
    scalar = {'simulated_s': a.duration, 'repeats': a.repeats, 'wall_s_median': w, 'cpu_s_median': c,
              'real_time_factor_median': a.duration / w, 'run_seconds_per_cpu_second': a.duration / c}

    ensemble = []
    for n in (int(s) for s in a.sizes.split(',') if s):
        setups = [setup.replace(seed=i) for i in range(n)]
        t = [_timed(lambda: run_ensemble(setups, a.ensemble_duration)) for _ in range(a.repeats)]
        w = statistics.median(x[0] for x in t)
        c = statistics.median(x[1] for x in t)
        ensemble.append({'runs': n, 'simulated_s_per_run': a.ensemble_duration, 'wall_s_median': w,
                         'run_seconds_per_wall_second': n * a.ensemble_duration / w,
                         'run_seconds_per_cpu_second': n * a.ensemble_duration / c,
                         'us_per_tick_cpu': c / (a.ensemble_duration / 5e-4) * 1e6})

    sweep = None
    if a.sweep_runs > 0:
        pprobot = Path(sys.executable).parent / 'pprobot'
        # 16 values of K_P x (runs / 16) seeds: a realistic sweep of the paper's experiment
        k = max(1, a.sweep_runs // 16)
        values = a.sweep_runs // k
        walls = []
        summary = {}
        for _ in range(a.sweep_repeats):
            with tempfile.TemporaryDirectory() as out:
                cmd = [str(pprobot), 'sweep', '--config', str(PAPER), '--grid',
                       f'controller:gains.kp=0.15:0.3:{values}', '--seeds', str(k), '--duration', str(a.duration),
                       '--workers', str(a.workers), '--out', out]
                t0 = time.perf_counter()
                proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, CI='true'))
                walls.append(time.perf_counter() - t0)
                if proc.returncode != 0:
                    raise SystemExit(f'pprobot sweep failed: {proc.stderr}')
                summary = json.loads((Path(out) / 'summary.json').read_text())
        w = statistics.median(walls)
        runs = summary['runs']
        sweep = {'runs': runs, 'simulated_s_per_run': a.duration, 'workers': summary['workers'],
                 'chunks': summary['chunks'], 'whole_command_wall_s_median': w, 'repeats': a.sweep_repeats,
                 'run_seconds_per_wall_second': runs * a.duration / w,
                 'inside_command_run_seconds_per_wall_second': summary['simulated_run_seconds_per_wall_second'],
                 'goal_run_seconds_per_wall_second': 1000.0,
                 'projected_wall_s_for_1000_runs_x_20_s': 1000 * 20.0 / (runs * a.duration / w)}

    print(json.dumps({'benchmark': 'ensemble', 'config': PAPER.name, 'scalar': scalar, 'ensemble': ensemble,
                      'sweep': sweep, 'machine': machine.finish()}, indent=2))


if __name__ == '__main__':
    main()
