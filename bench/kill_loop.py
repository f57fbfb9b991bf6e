#!/usr/bin/env python3
"""Kill loop of the controller in the running rig (not in CI): what a SIGKILL does to the plant;
ONE JSON object.

Starts the four nodes as ``bench/graph.py`` does (:class:`graph.GraphRun`: own process groups,
own ROS_DOMAIN_ID, discovery on the local host; ``--udp``: over UDP on the loopback alone,
``config/fastdds-udp.xml``), every node with ``diagnostics_period_s`` 0.2 s, and once the
controller runs, ``--kills`` times:

1. SIGKILLs the controller's process group;
2. waits up to 6 s for the plant's ``torque`` status to say ``tripped`` (the watchdog), and for
   the ``loop`` status after it;
3. starts a new controller and waits up to 15 s for it to run (``running`` with every input
   heard); one that does not is killed and started once more (a restart left deaf by Fast DDS's
   shared memory, README.md), then ``--between`` s more.

Per kill: ``trip_ms``, when the tripped status arrived after the kill (null: not within 6 s);
``skipped_ticks``, how many ticks the plant stepped without publishing between the newest
``loop`` status before the kill and the one after the trip (the plant does so after a stall
longer than its ``max_catchup_s``, 20 ms) and ``stall_ms``, those ticks' time; ``starts``, 1 or
2.  The summary: the kills after which the plant skipped ticks, their stalls, the trip delays'
median and largest, the second starts.  README.md's SIGKILL paragraph has the figures this
measured and how to read them.

Usage: ``.venv/bin/python bench/kill_loop.py [--kills 20] [--udp] [--experiment constant]
[--param plant:middleware_priority:=0 ...]`` (``--param`` as graph.py's).  Run it beside two
``python3 -c "while True: pass"`` to see stalls: on an idle host they are rarer.  Exit code 0
after a complete run, 2 when a process failed.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from benchproc import Machine  # noqa: E402
from graph import NODES, GraphRun, claim_domain_or_report, node_params  # noqa: E402

DIAG_PERIOD_S = 0.2
TRIP_TIMEOUT_S = 6.0
"""How long a kill waits for the tripped status [s] (after a plant stall it came 3.1 s late)."""
RUNNING_TIMEOUT_S = 15.0
"""How long a new controller may take to run before it is started once more [s]."""


def _num(values: dict | None, key: str) -> float:
    try:
        return float(values[key])
    except (TypeError, KeyError, ValueError):
        return float('nan')


class KillLoop:
    """The kills and restarts of one controller after the other in ``run``."""

    def __init__(self, run: GraphRun):
        self.run = run

    def newest(self, part: str, after_ns: int = 0, where=lambda v: True) -> dict | None:
        name = f'pprobot/{part}'
        return next((s for s in reversed(self.run.statuses)
                     if s['name'] == name and s['rx_ns'] > after_ns and where(s['values'])), None)

    def kill_controller(self) -> int:
        """SIGKILL the controller's process group; it leaves ``run``'s processes, so that
        ``run.wait`` fails only on another one's exit.  Returns the kill's time [ns]."""
        proc = self.run.procs.procs.pop('controller')
        t_ns = time.time_ns()
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        return t_ns

    def start_controller(self) -> int:
        """Start a controller; once more if it does not run within RUNNING_TIMEOUT_S.  Returns
        the number of starts; RuntimeError when the second one does not run either."""
        heard = lambda v: v.get('mode') == 'running' and all(
            _num(v, k) >= 0.0 for k in v if k.endswith('_age_ms'))
        for start in (1, 2):
            t_ns = time.time_ns()
            self.run.start_node('controller')
            if self.run.wait(lambda: self.newest('controller: control', t_ns, heard) is not None,
                             RUNNING_TIMEOUT_S):
                return start
            if start == 1:
                self.kill_controller()
        raise RuntimeError('a controller started twice did not run')

    def kill_once(self) -> dict:
        before = self.newest('plant: loop')
        t_kill = self.kill_controller()
        tripped = lambda v: v.get('watchdog') == 'tripped'
        self.run.wait(lambda: self.newest('plant: torque', t_kill, tripped) is not None,
                       TRIP_TIMEOUT_S)
        trip = self.newest('plant: torque', t_kill, tripped)
        row: dict = {'trip_ms': None if trip is None else round((trip['rx_ns'] - t_kill) * 1e-6, 1)}
        after_ns = trip['rx_ns'] - 1 if trip is not None else t_kill
        self.run.wait(lambda: self.newest('plant: loop', after_ns) is not None, 3.0)
        after = (self.newest('plant: loop', after_ns) or {}).get('values')
        skipped = _num(after, 'skipped_ticks') - _num(before and before['values'], 'skipped_ticks')
        period_s = _num(after, 'sim_time_s') / _num(after, 'ticks')
        row['skipped_ticks'] = None if skipped != skipped else int(skipped)
        row['stall_ms'] = None if skipped != skipped else round(skipped * period_s * 1e3, 1)
        return row


def summarize(rows: list[dict]) -> dict:
    stalled = [r for r in rows if r['skipped_ticks']]
    trips = [r['trip_ms'] for r in rows if r['trip_ms'] is not None]
    return {'kills': len(rows),
            'kills_with_skipped_ticks': len(stalled),
            'stall_ms': sorted(r['stall_ms'] for r in stalled),
            'trip_not_seen': sum(r['trip_ms'] is None for r in rows),
            'trip_ms': {'p50': statistics.median(trips) if trips else None,
                        'max': max(trips, default=None)},
            'second_starts': sum(r['starts'] == 2 for r in rows)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--kills', type=int, default=20, help='controllers to kill')
    parser.add_argument('--between', type=float, default=1.5,
                        help='after a new controller runs, before the next kill [s]')
    parser.add_argument('--experiment', default='constant', help='config/experiments/<name>.yaml')
    parser.add_argument('--udp', action='store_true',
                        help='every process over UDP on the loopback alone '
                             '(config/fastdds-udp.xml)')
    parser.add_argument('--param', action='append', default=[], metavar='NODE:NAME:=VALUE',
                        help='a node parameter (-p), as graph.py\'s (repeatable)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain (default: a free one of 150-214)')
    args = parser.parse_args(argv)
    if args.kills < 1 or args.between < 0:
        parser.error('--kills must be >= 1 and --between >= 0')
    params = node_params(args.param)
    args.domain_id = claim_domain_or_report('kill_loop', args.domain_id, args.udp)
    if args.domain_id is None:
        return 2
    work = Path(tempfile.mkdtemp(prefix='bench_kill_loop_'))
    overlay = work / 'diagnostics.yaml'
    overlay.write_text(''.join(f'/**/{n}:\n  ros__parameters:\n    diagnostics_period_s: '
                               f'{DIAG_PERIOD_S}\n' for n in NODES))
    machine = Machine()
    result = {'bench': 'kill_loop', 'experiment': args.experiment, 'domain_id': args.domain_id,
              'transport': 'udp loopback' if args.udp else 'shared memory and udp loopback',
              'params': args.param, 'log_dir': str(work), 'machine': machine.figures}
    run = GraphRun(args.experiment, args.domain_id, work, None, node_params=params,
                   overlays=[overlay])
    loop = KillLoop(run)
    rows: list[dict] = []
    code = 0
    try:
        run.start()
        run.wait_running(60.0)
        run.run_for(3.0)
        run.check_alone()
        for _ in range(args.kills):
            row = loop.kill_once()
            row['starts'] = loop.start_controller()
            rows.append(row)
            run.run_for(args.between)
            run.statuses = run.statuses[-2000:]
        run.check_alone()
    except (RuntimeError, OSError) as exc:
        result['error'] = str(exc)
        code = 2
    finally:
        result['exit_codes'] = run.stop()
    result['summary'] = summarize(rows) if rows else None
    result['kills'] = rows
    machine.finish()
    print(json.dumps(result, indent=2))
    return code


if __name__ == '__main__':
    sys.exit(main())
