#!/usr/bin/env python3
"""The machine's own timing floor: an empty 2 kHz loop; prints ONE JSON object on stdout.

What no node can beat on this machine: a Python loop that does nothing but wait for absolute
0.5 ms deadlines (the rig's master clock) with the nodes' settings (timer slack 1 ns,
SCHED_FIFO ``--priority`` when permitted, else normal scheduling), for ``--duration`` s in each
``--mode``:

- ``sleep``: sleeps to each deadline (the plant's and the controller's default);
- ``spin``: sleeps to ``--spin-us`` before it, then spins (the nodes' ``busy_wait_s``).

Per mode: ``lateness_us`` (wake-up minus deadline: p50, p99, p99_9, max), ``period_deviation_us``
(``|period - 0.5 ms|``, as the controller reports it), ``periods_gt_1ms`` and
``periods_gt_1ms_per_1e5`` (what the graph bench counts as overruns), the longest gaps
(``worst_gaps``: time into the run [s], length [µs]), ``cpu_percent`` of the loop and
``steal_percent``: the hypervisor's steal time over the run, in % of all CPUs.  Run it on a
quiet machine next to ``graph.py``: a figure the empty loop cannot reach is the platform's, not
the rig's.  Exit 0 (a measurement, no target).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from benchproc import StealWindow  # bench/ is on sys.path
from pprobot_model.timing import percentile, set_timer_slack_ns, sleep_until

PERIOD_NS = 500_000


def run(duration_s: float, spin_ns: int) -> dict:
    """One loop of ``duration_s`` with a spin tail of ``spin_ns`` (0: sleep only)."""
    clock = time.monotonic_ns
    steal = StealWindow()
    cpu0 = time.process_time()
    start = clock()
    deadline = start
    end = start + int(duration_s * 1e9)
    late, dev, gaps = [], [], []
    prev = None
    while deadline < end:
        deadline += PERIOD_NS
        now = sleep_until(deadline, spin_ns, clock)
        late.append(now - deadline)
        if prev is not None:
            period = now - prev
            dev.append(abs(period - PERIOD_NS))
            if period > 2 * PERIOD_NS:
                gaps.append((round((now - start) * 1e-9, 3), round(period * 1e-3)))
        prev = now
        if now - deadline >= PERIOD_NS:          # skip what was missed, as the controller does
            deadline += (now - deadline) // PERIOD_NS * PERIOD_NS
    wall_s = (clock() - start) * 1e-9
    cpu = 100.0 * (time.process_time() - cpu0) / wall_s

    def pct(values):
        values = sorted(values)
        return {'p50': round(percentile(values, 50) * 1e-3, 1),
                'p99': round(percentile(values, 99) * 1e-3, 1),
                'p99_9': round(percentile(values, 99.9) * 1e-3, 1),
                'max': round(values[-1] * 1e-3, 1)}

    return {'ticks': len(late), 'lateness_us': pct(late), 'period_deviation_us': pct(dev),
            'periods_gt_1ms': len(gaps),
            'periods_gt_1ms_per_1e5': round(1e5 * len(gaps) / max(len(dev), 1), 2),
            'worst_gaps': sorted(gaps, key=lambda g: -g[1])[:5],
            'cpu_percent': round(cpu, 1), 'steal_percent': steal.percent()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='per mode [s]')
    parser.add_argument('--mode', choices=('sleep', 'spin', 'both'), default='both')
    parser.add_argument('--spin-us', type=float, default=100.0, help='spin tail of --mode spin [µs]')
    parser.add_argument('--priority', type=int, default=50,
                        help='SCHED_FIFO priority (0: normal scheduling; the nodes use 50)')
    args = parser.parse_args(argv)
    set_timer_slack_ns(1)
    scheduling = 'normal'
    if args.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            scheduling = f'SCHED_FIFO {args.priority}'
        except PermissionError:
            scheduling = 'normal (SCHED_FIFO refused)'
    out = {'bench': 'platform', 'period_us': PERIOD_NS / 1e3, 'scheduling': scheduling,
           'machine': {'cpus': os.cpu_count(), 'load_avg_before': round(os.getloadavg()[0], 2)}}
    modes = ('sleep', 'spin') if args.mode == 'both' else (args.mode,)
    for mode in modes:
        spin_ns = int(args.spin_us * 1e3) if mode == 'spin' else 0
        out[mode] = dict(run(args.duration, spin_ns), spin_us=spin_ns / 1e3)
    out['machine']['load_avg_after'] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
