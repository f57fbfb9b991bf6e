#!/usr/bin/env python3
"""Benchmark: wall time of the offline closed-loop experiment (pprobot_model.run_experiment).

Prints one JSON object: wall time of a simulated run (median and spread of several repeats),
the real-time factor (simulated seconds per wall second), the cost per 0.5 ms tick and how it
splits between the dynamics (RK4) and the rest of the loop.  Target (issue 2): a 10 s run in
<= 0.5 s (>= 20x real time) on the 2-core project machine.

Usage: .venv/bin/python bench/offline_experiment.py [--duration 10] [--repeats 5] [--config FILE]
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from pprobot_model.dynamics import Dynamics
from pprobot_model.experiment import load_experiment, run_experiment

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=10.0, help='simulated time per run [s]')
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--config', default=str(ROOT / 'config/experiments/paper.yaml'))
    a = ap.parse_args()
    setup = load_experiment(a.config)
    walls = []
    result = None
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        result = run_experiment(setup, a.duration)
        walls.append(time.perf_counter() - t0)
    ticks = len(result.t_s)
    # cost of one RK4 step alone, to say what limits the loop
    dyn = Dynamics(setup.rig)
    state, tau = (0.0, 0.02, 0.01, -0.01), (0.1, -0.05, 0.02)
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        dyn.rk4_step(state, tau, 5e-4)
    rk4_us = (time.perf_counter() - t0) / n * 1e6
    med = statistics.median(walls)
    print(json.dumps({
        'benchmark': 'offline_experiment',
        'config': str(Path(a.config).name),
        'simulated_s': a.duration,
        'repeats': a.repeats,
        'wall_s_median': med,
        'wall_s_min': min(walls),
        'wall_s_max': max(walls),
        'real_time_factor_median': a.duration / med,
        'target_wall_s_for_10s': 0.5,
        'per_tick_us_median': med / ticks * 1e6,
        'rk4_step_us': rk4_us,
        'rk4_share_of_tick': rk4_us * setup.rig['timing.substeps_per_tick'] / (med / ticks * 1e6),
        'steady_state_error_px': result.metrics['steady_state_error_px'],
    }, indent=2))


if __name__ == '__main__':
    main()
