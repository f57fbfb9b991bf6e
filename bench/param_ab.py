#!/usr/bin/env python3
"""A/B of one runtime parameter inside one run of the rig; prints ONE JSON object on stdout.

The host's speed moves the graph's CPU by 2-3x within hours (bench/README.md, "The host's
speed"), more than most changes are worth, so two runs compared minutes apart often disagree
by more than the change.  This bench compares the two values of a parameter that the node
accepts at runtime in alternate windows of one run instead: the same processes, the same
minute, the host's drift shared by both sides.

Starts ``pprobot record`` and the four nodes as ``bench/graph.py`` does; once the controller
runs eq. 44 and ``--warmup`` s have passed, sets ``NODE``'s parameter ``NAME`` to ``A``, ``B``,
``A``, ... through the node's ``set_parameters`` service, one value per ``--window`` s window,
``--windows`` windows in all.  Each window's first ``--settle`` s are not counted (the change
takes effect between two ticks; the middleware's queues drain); over the rest, each process's
CPU (``/proc/<pid>/stat`` utime + stime, all threads, % of one core).  The figures:

- ``per_value``: per process and in total, the median and quartiles over the windows of each
  value, and how many windows;
- ``paired``: ``B - A`` of each window against the mean of its two neighbours (the other value:
  a drift of the host linear over three windows cancels), per process and in total: median,
  quartiles and how many; ``total_share`` the median total difference as a fraction of the
  median A total;
- ``controller``: whether it reported ``running`` in every window, and the refused changes;
- ``machine``: the speed and steal of ``bench/graph.py``'s ``machine``.

Usage: ``.venv/bin/python bench/param_ab.py plant:cpu_affinity 0 -1
[--window 3] [--windows 30]``.  Values are YAML scalars: ``0.005`` a float, ``5`` an integer,
``true`` a boolean (the parameter's declared type must match, ``0.0`` not ``0`` for a float).
Exit code 0 after a complete run, 2 when a process failed, a change was refused or a figure
could not be measured.  Needs the project's .venv (scripts/setup.sh).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from benchproc import Machine, StealWindow  # noqa: E402

NODE_NAMES = ('plant', 'controller', 'tracker', 'reference')


def parse_value(text: str):
    """A YAML scalar (the parameter files' syntax): bool, int, float or str."""
    import yaml
    value = yaml.safe_load(text)
    if not isinstance(value, (bool, int, float, str)):
        raise ValueError(f'{text!r} is not a scalar parameter value')
    return value


def parameter_value(value):
    """``value`` as an ``rcl_interfaces/ParameterValue``."""
    from rcl_interfaces.msg import ParameterType, ParameterValue

    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)


def _quartiles(values) -> dict:
    v = sorted(values)
    if not v:
        return {'median': None, 'q25': None, 'q75': None, 'n': 0}
    q = statistics.quantiles(v, n=4, method='inclusive') if len(v) > 1 else [v[0]] * 3
    return {'median': round(statistics.median(v), 2), 'q25': round(q[0], 2),
            'q75': round(q[2], 2), 'n': len(v)}


def summarize(windows: list[tuple[int, dict[str, float]]]) -> dict:
    """The figures of alternate windows ``[(side 0 or 1, {process: % of a core}), ...]``.

    ``per_value`` groups the windows by side.  ``paired`` compares each window but the first and
    the last with the mean of its two neighbours, the other side (``side 1 - side 0``): a drift
    of the host that is linear over three windows cancels exactly.  A window whose processes
    differ from a neighbour's (one died) is left out of every comparison it is part of.
    """
    names = sorted({n for _, cpu in windows for n in cpu})

    def with_total(cpu):
        return {**cpu, 'total': sum(cpu.values())}

    per_value = {}
    for side in (0, 1):
        rows = [with_total(cpu) for s, cpu in windows if s == side]
        per_value[side] = {n: _quartiles([r[n] for r in rows if n in r]) for n in names + ['total']}
    diffs: dict[str, list[float]] = {n: [] for n in names + ['total']}
    for (sp, cp), (s, c), (sn, cn) in zip(windows, windows[1:], windows[2:]):
        if not sp == sn != s or not set(cp) == set(c) == set(cn):
            continue
        p, w, nx = with_total(cp), with_total(c), with_total(cn)
        sign = 1.0 if s == 1 else -1.0
        for n in diffs:
            diffs[n].append(sign * (w[n] - 0.5 * (p[n] + nx[n])))
    paired = {n: _quartiles(d) for n, d in diffs.items()}
    base = per_value[0]['total']['median']
    share = paired['total']['median']
    paired['total_share'] = round(share / base, 4) if base and share is not None else None
    return {'per_value': per_value, 'paired': paired}


def parse_target(spec: str) -> tuple[str, str]:
    """``NODE:NAME`` -> (node, parameter); raises ValueError."""
    node, sep, name = spec.partition(':')
    if not sep or node not in NODE_NAMES or not name:
        raise ValueError(f'{spec!r}: want NODE:NAME with NODE one of {", ".join(NODE_NAMES)}')
    return node, name


class Setter:
    """Sets one parameter of a running node through its ``set_parameters`` service."""

    def __init__(self, run, node: str, name: str):
        from rcl_interfaces.srv import SetParameters

        from pprobot_interfaces import NAMESPACE

        self.run, self.name = run, name
        self._srv = SetParameters
        self.client = run.node.create_client(SetParameters, f'{NAMESPACE}/{node}/set_parameters')

    def set(self, value, timeout_s: float = 10.0) -> None:
        """Raises RuntimeError when the change is refused or not answered."""
        import rclpy
        from rcl_interfaces.msg import Parameter

        if not self.client.wait_for_service(timeout_sec=timeout_s):
            raise RuntimeError(f'{self.client.srv_name} not available')
        req = self._srv.Request(parameters=[Parameter(name=self.name, value=parameter_value(value))])
        future = self.client.call_async(req)
        executor = rclpy.executors.SingleThreadedExecutor(context=self.run.context)
        executor.add_node(self.run.node)
        try:
            executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        finally:
            executor.remove_node(self.run.node)
            executor.shutdown()
        result = future.result()
        if result is None:
            raise RuntimeError(f'{self.name} := {value!r}: no answer within {timeout_s} s')
        if not result.results[0].successful:
            raise RuntimeError(f'{self.name} := {value!r} refused: {result.results[0].reason}')


def measure(args, node: str, name: str, values: tuple) -> dict:
    from graph import GraphRun, node_params

    work = Path(tempfile.mkdtemp(prefix='bench_param_ab_'))
    run = GraphRun(args.experiment, args.domain_id, work, work / 'bag', node_params=node_params([]))
    windows: list[tuple[int, dict[str, float]]] = []
    running: list[bool] = []
    steal = StealWindow()
    out: dict = {'log_dir': str(work)}
    try:
        run.start()
        run.wait_running(60.0)
        run.run_for(args.warmup)
        run.check_alone()
        setter = Setter(run, node, name)
        steal.start()
        for i in range(args.windows):
            side = i % 2
            setter.set(values[side])
            run.run_for(args.settle)
            cpu0, t0, rx0 = run.cpu(), time.monotonic(), time.time_ns()
            run.run_for(args.window - args.settle)
            cpu1, t1 = run.cpu(), time.monotonic()
            windows.append((side, {n: 100.0 * (cpu1[n] - cpu0[n]) / (t1 - t0) for n in cpu1}))
            running.append(any(s['name'] == 'pprobot/controller: control' and s['rx_ns'] >= rx0 and
                               s['values'].get('mode') == 'running' for s in run.statuses))
        run.check_alive()
        run.check_alone()
    finally:
        out['exit_codes'] = run.stop()
    out['steal_percent'] = steal.percent()
    out.update(summarize(windows))
    out['per_value'] = {repr(values[s]): v for s, v in out['per_value'].items()}
    out['controller'] = {'running_in_every_window': all(running), 'windows_running': sum(running)}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('target', help="NODE:NAME, e.g. plant:cpu_affinity")
    parser.add_argument('a', help='value A (a YAML scalar)')
    parser.add_argument('b', help='value B (a YAML scalar)')
    parser.add_argument('--window', type=float, default=3.0, help='length of one window [s]')
    parser.add_argument('--windows', type=int, default=30, help='windows in all (A, B, A, ...)')
    parser.add_argument('--settle', type=float, default=0.3,
                        help='first part of each window not counted [s]')
    parser.add_argument('--warmup', type=float, default=3.0,
                        help='after the controller runs, before the first window [s]')
    parser.add_argument('--experiment', default='paper', help='config/experiments/<name>.yaml')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain (default: a free one of 150-214)')
    args = parser.parse_args(argv)
    try:
        node, name = parse_target(args.target)
        values = (parse_value(args.a), parse_value(args.b))
    except ValueError as exc:
        parser.error(str(exc))
    if not 0.0 <= args.settle < args.window or args.windows < 2:
        parser.error('want 0 <= --settle < --window and --windows >= 2')
    from graph import claim_domain_or_report
    args.domain_id = claim_domain_or_report('param_ab', args.domain_id)
    if args.domain_id is None:
        return 2
    machine = Machine()
    result = {'bench': 'param_ab', 'parameter': f'{node}:{name}', 'values': [repr(v) for v in values],
              'window_s': args.window, 'settle_s': args.settle, 'windows': args.windows,
              'experiment': args.experiment, 'domain_id': args.domain_id,
              'machine': machine.figures}
    try:
        result.update(measure(args, node, name, values))
    except RuntimeError as exc:
        result['error'] = str(exc)
    machine.finish()
    result['machine'] = machine.figures
    print(json.dumps(result, indent=2))
    return 2 if 'error' in result else 0


if __name__ == '__main__':
    sys.exit(main())
