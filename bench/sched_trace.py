#!/usr/bin/env python3
"""Where the SCHED_FIFO loops' wake-ups go, from the kernel's scheduler trace; prints ONE JSON
object on stdout.

Runs a command (by default ``graph.py --duration 20 --platform-duration 5``, the rig and the
empty loop before and after it) with four tracefs events recorded in a trace instance of its
own (``sched_switch``, ``sched_wakeup``, ``hrtimer_start``, ``hrtimer_expire_entry``, with the
process id of each thread), then follows every thread that ran at SCHED_FIFO and slept on a
timer at least ``--min-sleeps`` times: the plant's and the controller's loops, the empty loops.
Per such thread, from ``--settle`` s after its first timer sleep to its last:

- ``late_wakeups``: the switch-ins more than ``--late-us`` after the timer the thread slept on
  was due, by cause: ``timer delivered late`` when the timer interrupt itself came at least half
  the lateness late (the virtual CPU halted or not running, or interrupts off), else ``behind
  <comm>``, the task that held the CPU until the switch (under a ``preempt=none`` kernel a
  kernel thread such as ``kdamond.0`` is not preempted by a woken SCHED_FIFO thread);
- ``blocks``: the waits that were not a tick's sleep (a sleep with no timer, or one due more than
  ``--max-sleep-us`` ahead: a lock), by the thread that woke it, marked ``(own)`` when that
  thread is of the loop's process: a lock one of its middleware threads held;
- ``preempted``: the times it was switched out still runnable, by the task that took the CPU.

Each figure has ``count``, ``over_500us`` (what can make a period > 1 ms: an overrun),
``total_ms`` and ``max_us``.  The command's own JSON (if it printed one) is under
``command_result``; ``lost_events`` > 0 says the ring buffers (``--buffer-kb`` per CPU) were too
small for the run.  Needs root and tracefs (mounted at /sys/kernel/tracing if it is not).  Exit
0 when the command did, else its exit code (a measurement, no target).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

BENCH = Path(__file__).resolve().parent
TRACEFS = Path('/sys/kernel/tracing')
INSTANCE = 'pprobot_sched_trace'
EVENTS = ('sched/sched_switch', 'sched/sched_wakeup', 'timer/hrtimer_start',
          'timer/hrtimer_expire_entry')
DEFAULT_COMMAND = [sys.executable, str(BENCH / 'graph.py'), '--duration', '20',
                   '--platform-duration', '5']

# "  comm-tid  (  tgid) [cpu] flags  12.345678: event: fields" (options/record-tgid on)
_LINE = re.compile(r'^\s*(?P<comm>.+?)-(?P<tid>\d+)\s+\(\s*(?P<tgid>[\d-]+)\)\s+\[(?P<cpu>\d+)\]'
                   r'\s+\S+\s+(?P<ts>[\d.]+): (?P<event>\w+): (?P<rest>.*)$')
_KV = re.compile(r'(\w+)=(\S+)')
OVERRUN_S = 500e-6
"""A delay this long can make one period of a 0.5 ms loop longer than 1 ms (an overrun)."""


@dataclass
class Event:
    """One trace line: the running task (``comm``, ``tid``, its process ``tgid``), its CPU, the
    time [s] on the trace clock, the event's name and its fields."""
    comm: str
    tid: int
    tgid: int
    cpu: int
    t: float
    name: str
    fields: dict[str, str]


def parse_line(line: str) -> Event | None:
    """An :class:`Event`, or None for a comment or a line of another format."""
    m = _LINE.match(line)
    if m is None:
        return None
    rest = m['rest']
    if m['event'] == 'sched_switch':
        prev, _, nxt = rest.partition('==>')
        fields = dict(_KV.findall(prev))           # prev_comm=... prev_state=...
        fields.update(_KV.findall(nxt))            # next_comm=... next_prio=...
    else:
        fields = dict(_KV.findall(rest))
    tgid = int(m['tgid']) if m['tgid'].isdigit() else -1
    return Event(m['comm'], int(m['tid']), tgid, int(m['cpu']), float(m['ts']), m['event'],
                 fields)


@dataclass
class Tally:
    """Count, count over :data:`OVERRUN_S`, total and longest of a kind of delay."""
    count: int = 0
    over_500us: int = 0
    total_s: float = 0.0
    max_s: float = 0.0

    def add(self, seconds: float) -> None:
        self.count += 1
        self.over_500us += seconds > OVERRUN_S
        self.total_s += seconds
        self.max_s = max(self.max_s, seconds)

    def as_dict(self) -> dict:
        return {'count': self.count, 'over_500us': self.over_500us,
                'total_ms': round(self.total_s * 1e3, 3), 'max_us': round(self.max_s * 1e6, 1)}


def _grouped(groups: dict[str, Tally]) -> dict:
    total = Tally()
    for tally in groups.values():
        total.count += tally.count
        total.over_500us += tally.over_500us
        total.total_s += tally.total_s
        total.max_s = max(total.max_s, tally.max_s)
    by = sorted(groups.items(), key=lambda kv: (-kv[1].over_500us, -kv[1].total_s))
    return {**total.as_dict(), 'by': {k: v.as_dict() for k, v in by}}


@dataclass
class Thread:
    """What one thread did, as the trace shows it (see the module's docstring)."""
    comm: str
    tid: int
    tgid: int = -1
    kernel_prio: int = 120
    cpus: set[int] = field(default_factory=set)
    state: str = 'run'               # run | sleep | blocked | preempted
    since: float = 0.0
    due: float | None = None         # the tick sleep's timer [s]
    timer: str | None = None         # its hrtimer, to find its expiry
    fired: float | None = None       # when that timer's interrupt ran
    woken: str | None = None         # who woke it from its last wait (comm, '(own)')
    sleeps: list[float] = field(default_factory=list)     # times of the tick sleeps' switch-ins
    records: list[tuple] = field(default_factory=list)    # (t, kind, key, seconds)


def follow(events: Iterable[Event | None], max_sleep_s: float = 1.5e-3) -> dict[int, Thread]:
    """Every thread that ran at SCHED_FIFO (kernel priority below 100, above the kernel's own
    0) in ``events`` (None, a line :func:`parse_line` did not read, is skipped), with its timer
    sleeps and delays (:class:`Thread`); ``max_sleep_s``: a timer due further ahead than this is
    a lock's timeout, not a tick's sleep."""
    threads: dict[int, Thread] = {}
    tgids: dict[int, int] = {}

    def switched_in(th: Thread, t: float, before: str) -> None:
        if th.state == 'sleep' and th.due is not None:
            th.sleeps.append(t)
            late = t - th.due
            fired_late = (th.fired - th.due) if th.fired is not None else 0.0
            cause = 'timer delivered late' if fired_late >= late / 2 else f'behind {before}'
            th.records.append((t, 'late', cause, late))
        elif th.state == 'blocked' and th.woken is not None:
            th.records.append((t, 'block', th.woken, t - th.since))
        elif th.state == 'preempted':
            th.records.append((t, 'preempted', before, t - th.since))
        th.state, th.since, th.due, th.timer, th.fired, th.woken = 'run', t, None, None, None, None

    for ev in events:
        if ev is None:
            continue
        tgids[ev.tid] = ev.tgid
        running = threads.get(ev.tid)
        if running is not None and running.state != 'run':
            # a switch-in the trace did not show (seen on this VM): the thread runs now
            switched_in(running, ev.t, '?')
        if ev.name == 'sched_switch':
            f = ev.fields
            prev, nxt = int(f['prev_pid']), int(f['next_pid'])
            nprio = int(f['next_prio'])
            if prev in threads:
                th = threads[prev]
                st = f['prev_state']
                if st.startswith('R'):
                    th.state = 'preempted'
                elif th.due is not None:
                    th.state = 'sleep'
                else:
                    th.state = 'blocked'
                th.since = ev.t
            if 0 < nprio < 100 and nxt not in threads:
                threads[nxt] = Thread(f['next_comm'], nxt)
            if nxt in threads:
                th = threads[nxt]
                th.kernel_prio = min(th.kernel_prio, nprio)
                th.cpus.add(ev.cpu)
                th.tgid = tgids.get(nxt, th.tgid)
                if th.state != 'run':
                    switched_in(th, ev.t, f['prev_comm'])
        elif ev.name == 'hrtimer_start' and ev.tid in threads \
                and ev.fields.get('function') == 'hrtimer_wakeup':
            due = int(ev.fields['expires']) * 1e-9
            th = threads[ev.tid]
            if due - ev.t <= max_sleep_s:
                th.due, th.timer, th.fired = due, ev.fields['hrtimer'], None
            else:
                th.due = th.timer = None
        elif ev.name == 'hrtimer_expire_entry':
            for th in threads.values():
                if th.state == 'sleep' and th.timer == ev.fields.get('hrtimer'):
                    th.fired = ev.t
        elif ev.name == 'sched_wakeup':
            th = threads.get(int(ev.fields.get('pid', -1)))
            if th is not None and th.state in ('blocked', 'sleep'):
                own = ev.tgid == th.tgid and ev.tgid > 0
                th.woken = ev.comm + (' (own)' if own else '')
    for th in threads.values():
        th.tgid = tgids.get(th.tid, th.tgid)
    return threads


def summarise(threads: dict[int, Thread], settle_s: float = 3.0, late_s: float = 200e-6,
              min_sleeps: int = 1000, t0: float = 0.0) -> list[dict]:
    """The loops among ``threads`` (at least ``min_sleeps`` tick sleeps), each over its window
    (``settle_s`` after its first tick sleep to its last), as the module's docstring says;
    times in the result are relative to ``t0`` [s]."""
    out = []
    for th in threads.values():
        if len(th.sleeps) < min_sleeps:
            continue
        start, end = th.sleeps[0] + settle_s, th.sleeps[-1]
        late: dict[str, Tally] = {}
        blocks: dict[str, Tally] = {}
        preempted: dict[str, Tally] = {}
        for t, kind, key, seconds in th.records:
            if not start <= t <= end:
                continue
            if kind == 'late':
                if seconds > late_s:
                    late.setdefault(key, Tally()).add(seconds)
            else:
                (blocks if kind == 'block' else preempted).setdefault(key, Tally()).add(seconds)
        out.append({
            'comm': th.comm, 'tid': th.tid, 'pid': th.tgid,
            'sched_fifo_priority': 99 - th.kernel_prio, 'cpus': sorted(th.cpus),
            'window_s': [round(start - t0, 3), round(end - t0, 3)],
            'tick_sleeps': sum(1 for t in th.sleeps if start <= t <= end),
            'late_wakeups': {'threshold_us': round(late_s * 1e6, 1), **_grouped(late)},
            'blocks': _grouped(blocks),
            'preempted': _grouped(preempted),
        })
    return sorted(out, key=lambda d: d['window_s'][0])


def _write(path: Path, text: str) -> None:
    with open(path, 'w') as f:
        f.write(text)


def traced(command: list[str], buffer_kb: int) -> tuple[int, str, Path]:
    """Run ``command`` with the events recorded in the trace instance; returns its exit code,
    its stdout and the instance's directory (removed by the caller)."""
    if not (TRACEFS / 'events').is_dir():
        subprocess.run(['mount', '-t', 'tracefs', 'nodev', str(TRACEFS)], check=True)
    inst = TRACEFS / 'instances' / INSTANCE
    if inst.exists():
        inst.rmdir()
    inst.mkdir()
    _write(inst / 'trace_clock', 'mono')
    _write(inst / 'buffer_size_kb', str(buffer_kb))
    _write(inst / 'options' / 'record-tgid', '1')
    for event in EVENTS:
        _write(inst / 'events' / event / 'enable', '1')
    _write(inst / 'tracing_on', '1')
    try:
        proc = subprocess.run(command, stdout=subprocess.PIPE, text=True)
    finally:
        _write(inst / 'tracing_on', '0')
    return proc.returncode, proc.stdout, inst


def lost_events(inst: Path) -> int:
    """Events the instance's ring buffers overwrote (0: the trace is whole)."""
    lost = 0
    for stats in sorted((inst / 'per_cpu').glob('cpu*/stats')):
        for line in stats.read_text().splitlines():
            if line.startswith('overrun:'):
                lost += int(line.split()[1])
    return lost


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--settle', type=float, default=3.0,
                        help='skip this long after a loop\'s first timer sleep [s]')
    parser.add_argument('--late-us', type=float, default=200.0,
                        help='a wake-up later than this after its timer is late [µs]')
    parser.add_argument('--max-sleep-us', type=float, default=1500.0,
                        help='a timer due further ahead is a lock\'s timeout, not a tick [µs]')
    parser.add_argument('--min-sleeps', type=int, default=1000,
                        help='a SCHED_FIFO thread with fewer timer sleeps is not a loop')
    parser.add_argument('--buffer-kb', type=int, default=400_000,
                        help='trace ring buffer per CPU [KiB] (lost_events > 0: too small)')
    parser.add_argument('--keep-trace', type=Path, default=None,
                        help='also write the text trace to this file')
    parser.add_argument('command', nargs=argparse.REMAINDER,
                        help='-- COMMAND ... (default: graph.py --duration 20 '
                             '--platform-duration 5)')
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ['--'] else args.command
    command = command or DEFAULT_COMMAND
    if os.geteuid() != 0:
        print(json.dumps({'bench': 'sched_trace', 'error': 'needs root (tracefs)'}))
        return 2
    rc, stdout, inst = traced(command, args.buffer_kb)
    try:
        lost = lost_events(inst)
        t0 = None
        keep = open(args.keep_trace, 'w') if args.keep_trace else None

        def events():
            nonlocal t0
            with open(inst / 'trace') as f:
                for line in f:
                    if keep is not None:
                        keep.write(line)
                    ev = parse_line(line)
                    if ev is not None and t0 is None:
                        t0 = ev.t
                    yield ev
        try:
            threads = follow(events(), max_sleep_s=args.max_sleep_us * 1e-6)
        finally:
            if keep is not None:
                keep.close()
    finally:
        inst.rmdir()
    try:
        result = json.loads(stdout)
    except ValueError:
        result = stdout[-2000:]
    print(json.dumps({
        'bench': 'sched_trace', 'command': command, 'exit_code': rc, 'lost_events': lost,
        'loops': summarise(threads, args.settle, args.late_us * 1e-6, args.min_sleeps,
                           t0 or 0.0),
        'command_result': result}, indent=1))
    return rc


if __name__ == '__main__':
    sys.exit(main())
