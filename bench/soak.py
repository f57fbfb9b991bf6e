#!/usr/bin/env python3
"""Soak run of the whole rig (not in CI): memory growth per node and rate drift; ONE JSON object.

Starts the four nodes (and, with ``--record``, ``pprobot record``) as ``bench/graph.py`` does
(:class:`graph.GraphRun`: own process groups, own ROS_DOMAIN_ID, discovery on the local host),
lets the controller run for ``--warmup`` s, then for ``--duration`` s (default one hour) samples
every ``--every`` s:

- each process's resident memory (``VmRSS`` of ``/proc/<pid>/status``) and CPU time;
- from ``/diagnostics``: the controller's loop rate, ticks, overruns (periods > 1 ms) and
  skipped ticks, the plant's tick rate, the tracker's frames.

The JSON gives, per process, ``memory``: RSS at the start of the window, at its end, the largest,
the growth and the least-squares slope [MiB/h]; ``rates``: for the controller loop, the plant's
ticks and the tracker's frames, the mean over the first and the last ``--segment`` s, their
difference (the drift) and the slope over the run [Hz/h]; ``controller``: overruns per 10^5
ticks in the first and last segments; ``cpu_percent`` over the window; and ``series``, one row per
minute (time, RSS per process, rates), to plot.  ``bench/README.md`` says how to read them.

Usage: ``.venv/bin/python bench/soak.py [--duration 3600] [--every 10] [--record]``.  Recording
an hour writes about 12 GB (the 200 Hz images); the bag is deleted unless ``--keep-bag``.  Exit
code 0 after a complete run, 2 when a process failed.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from benchproc import Machine  # noqa: E402
from graph import NODES, GraphRun, claim_domain_or_report  # noqa: E402

MIB = 1024.0


def _slope_per_h(ts_s, values) -> float | None:
    """Least-squares slope of ``values`` against ``ts_s`` [s], per hour."""
    import numpy as np

    t = np.asarray(ts_s, dtype=float)
    v = np.asarray(values, dtype=float)
    keep = np.isfinite(v)
    if keep.sum() < 3 or np.ptp(t[keep]) <= 0:
        return None
    return float(np.polyfit(t[keep], v[keep], 1)[0] * 3600.0)


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


class Sampler:
    """Per-sample readings of a running :class:`GraphRun` (see the module doc)."""

    def __init__(self, run: GraphRun, t0_mono: float):
        self.run, self.t0 = run, t0_mono
        self.rows: list[dict] = []
        self._frames = None

    def __call__(self) -> None:
        run = self.run
        t = time.monotonic() - self.t0
        rss = {n: kib / MIB for n, kib in run.rss_kib().items()}
        row = {'t_s': t, 'rss_mib': rss, 'cpu_s': run.cpu(), 'controller_hz': [],
               'plant_hz': [], 'ticks': None, 'overruns': None, 'skipped': None,
               'tracker_frames': None}
        for s in run.statuses:
            v = s['values']
            if s['name'] == 'pprobot/controller: loop':
                row['controller_hz'].append(float(v['rate_hz']))
                row['ticks'] = float(v['ticks_total'])
                row['overruns'] = float(v['overruns_total'])
                row['skipped'] = float(v['skipped_ticks_total'])
            elif s['name'] == 'pprobot/plant: loop':
                row['plant_hz'].append(float(v['tick_rate_hz']))
            elif s['name'] == 'pprobot/tracker: tracking':
                row['tracker_frames'] = (float(v['frames']), s['rx_ns'])
        run.statuses.clear()          # an hour of statuses is not kept
        row['controller_hz'] = _mean(row['controller_hz'])
        row['plant_hz'] = _mean(row['plant_hz'])
        if row['tracker_frames'] is not None:
            frames, rx = row['tracker_frames']
            if self._frames is not None and rx > self._frames[1]:
                row['tracker_hz'] = (frames - self._frames[0]) / ((rx - self._frames[1]) * 1e-9)
            self._frames = (frames, rx)
        self.rows.append(row)


def summarize(rows: list[dict], segment_s: float) -> dict:
    """The JSON figures from the samples."""
    first = [r for r in rows if r['t_s'] <= segment_s]
    last = [r for r in rows if r['t_s'] >= rows[-1]['t_s'] - segment_s]
    out: dict = {'samples': len(rows)}
    memory = {}
    for name in rows[0]['rss_mib']:
        series = [(r['t_s'], r['rss_mib'].get(name)) for r in rows if name in r['rss_mib']]
        values = [v for _, v in series]
        memory[name] = {'rss_start_mib': round(values[0], 1), 'rss_end_mib': round(values[-1], 1),
                        'rss_max_mib': round(max(values), 1),
                        'growth_mib': round(values[-1] - values[0], 2),
                        'slope_mib_per_h': _round(_slope_per_h(*zip(*series)), 3)}
    out['memory'] = memory
    rates = {}
    for key, name in (('controller_hz', 'controller_loop_hz'), ('plant_hz', 'plant_tick_hz'),
                      ('tracker_hz', 'tracker_frames_hz')):
        a = _mean(r.get(key) for r in first)
        b = _mean(r.get(key) for r in last)
        series = [(r['t_s'], r[key]) for r in rows if r.get(key) is not None]
        rates[name] = {'first_segment': _round(a, 2), 'last_segment': _round(b, 2),
                       'drift': _round(None if a is None or b is None else b - a, 2),
                       'slope_per_h': _round(_slope_per_h(*zip(*series)) if len(series) > 2
                                             else None, 3)}
    out['rates'] = rates

    def per_1e5(rows_):
        have = [r for r in rows_ if r['ticks'] is not None]
        if len(have) < 2 or have[-1]['ticks'] <= have[0]['ticks']:
            return None
        return round((have[-1]['overruns'] - have[0]['overruns']) * 1e5
                     / (have[-1]['ticks'] - have[0]['ticks']), 2)

    have = [r for r in rows if r['ticks'] is not None]
    out['controller'] = {
        'overruns_per_1e5_ticks_first_segment': per_1e5(first),
        'overruns_per_1e5_ticks_last_segment': per_1e5(last),
        'overruns_per_1e5_ticks': per_1e5(rows),
        'skipped_ticks': int(have[-1]['skipped'] - have[0]['skipped']) if len(have) > 1 else None,
    }
    span = rows[-1]['t_s'] - rows[0]['t_s']
    out['cpu_percent'] = {n: round(100.0 * (rows[-1]['cpu_s'][n] - rows[0]['cpu_s'][n]) / span, 1)
                          for n in rows[-1]['cpu_s']} if span > 0 else {}
    minute, series = -1, []
    for r in rows:
        if int(r['t_s'] // 60) != minute:
            minute = int(r['t_s'] // 60)
            series.append({'t_s': round(r['t_s'], 1),
                           'rss_mib': {n: round(v, 1) for n, v in r['rss_mib'].items()},
                           'controller_hz': _round(r['controller_hz'], 1),
                           'plant_hz': _round(r['plant_hz'], 1),
                           'tracker_hz': _round(r.get('tracker_hz'), 1)})
    out['series'] = series
    return out


def _round(x, nd=1):
    return None if x is None else round(x, nd)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=3600.0, help='soak window [s]')
    parser.add_argument('--warmup', type=float, default=10.0,
                        help='after the controller runs, before the window [s]')
    parser.add_argument('--every', type=float, default=10.0, help='sampling period [s]')
    parser.add_argument('--segment', type=float, default=300.0,
                        help='length of the first and last segments compared for drift [s]')
    parser.add_argument('--experiment', default='paper', help='config/experiments/<name>.yaml')
    parser.add_argument('--record', action='store_true', help='run pprobot record too')
    parser.add_argument('--keep-bag', action='store_true', help='keep the bag (with --record)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain (default: a free one of 150-214)')
    args = parser.parse_args(argv)
    if not (args.duration > 0 and args.every > 0 and args.segment > 0):
        parser.error('--duration, --every and --segment must be > 0')
    args.domain_id = claim_domain_or_report('soak', args.domain_id)
    if args.domain_id is None:
        return 2
    work = Path(tempfile.mkdtemp(prefix='bench_soak_'))
    bag = work / 'bag' if args.record else None
    result = {'bench': 'soak', 'duration_s': args.duration, 'experiment': args.experiment,
              'recording': args.record, 'domain_id': args.domain_id, 'log_dir': str(work)}
    machine = Machine()
    result['machine'] = machine.figures
    run = GraphRun(args.experiment, args.domain_id, work, bag)
    code = 0
    try:
        run.start()
        run.wait_running(60.0)
        run.run_for(args.warmup)
        run.check_alone()
        run.statuses.clear()
        sampler = Sampler(run, time.monotonic())
        run.run_for(args.duration, args.every, sampler)      # samples at once, then every --every
        sampler()
        run.check_alive()
        run.check_alone()
    except (RuntimeError, OSError) as exc:
        result['error'] = str(exc)
        code = 2
    finally:
        result['exit_codes'] = run.stop()
    if code == 0:
        result.update(summarize(sampler.rows, min(args.segment, args.duration / 2)))
        expected = set(NODES) | ({'recorder'} if args.record else set())
        result['processes'] = sorted(expected)
    if bag is not None and not args.keep_bag:
        shutil.rmtree(bag, ignore_errors=True)
    machine.finish()
    print(json.dumps(result, indent=2))
    return code


if __name__ == '__main__':
    sys.exit(main())
