"""``pprobot sweep``: many offline closed loops over parameter-file names, as ensembles.

::

    pprobot sweep --config config/experiments/paper.yaml [--set NODE:NAME=VALUE ...]
                  [--grid NODE:NAME=START:STOP:COUNT ...] [--random NODE:NAME=LOW:HIGH ... --samples N]
                  [--seeds K] [--duration S] --out DIR [--workers N | --scheduler ADDRESS]

The runs are the Cartesian product of the grid axes (``numpy.linspace``), the random samples
(``--samples`` joint uniform draws of every ``--random`` axis, from ``--sample-seed``) and
``--seeds`` noise seeds (the file's seed + 0 .. K-1).  They are cut into chunks, each stepped as one
:func:`~pprobot_model.ensemble.run_ensemble`, on local processes (``--workers``, default the
machine's cores), or on a Dask cluster (``--scheduler tcp://HOST:8786``, or ``local:N`` for a
LocalCluster of N worker processes).  The chunks are the same whatever runs them, so the results
are too.

Writes ``DIR/results.csv`` (one row a run: the swept values under their ``NODE:NAME`` names,
``seed``, every metrics.json key, ``stable`` and ``reason``), ``DIR/summary.json`` and PNGs of
the swept axes (``heatmap.png`` for two grid axes, ``line_<axis>.png`` per axis, ``scatter.png``
for random samples).
"""
from __future__ import annotations

import csv
import itertools
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pprobot_model.experiment import ExperimentSetup, load_experiment

from .figures import preload
from .overrides import ParamName, apply_overrides, overrides_from_text, parse_assignment

__all__ = ['Axis', 'SweepPlan', 'plan_sweep', 'run_chunk', 'run_sweep', 'write_results', 'add_arguments',
           'cmd_sweep', 'METRIC_COLUMNS']

METRIC_COLUMNS = ('steady_state_error_px', 'steady_state_error_measured_px', 'settling_time_s', 'overshoot_px',
                  'peak_torque_nm', 'rms_error_px', 'duration_s', 'segments', 'warmup_s', 'min_abs_sin_alpha',
                  'stops', 'faults')
"""Columns of results.csv after the swept ones: every metrics.json key but ``per_segment``."""


@dataclass(frozen=True)
class Axis:
    """One swept parameter: its name and its values (grid) or bounds (random)."""

    name: ParamName
    values: tuple            # grid values, or () for a random axis
    low: float | None = None
    high: float | None = None

    @property
    def random(self) -> bool:
        return not self.values


def _numbers(text: str, count: int, what: str) -> list[float]:
    parts = text.split(':')
    if len(parts) != count:
        raise ValueError(f'{what}: expected {count} numbers separated by ":", got {text!r}')
    try:
        return [float(p) for p in parts]
    except ValueError:
        raise ValueError(f'{what}: not a number in {text!r}') from None


def parse_grid(text: str) -> Axis:
    """``NODE:NAME=START:STOP:COUNT`` -> a grid :class:`Axis` (COUNT values, ends included)."""
    p, rest = parse_assignment(text)
    start, stop, count = _numbers(rest, 3, f'--grid {p.label}')
    if not (count >= 1 and float(count).is_integer()):
        raise ValueError(f'--grid {p.label}: COUNT must be an integer >= 1, got {count:g}')
    values = np.linspace(start, stop, int(count))
    if p.is_int:
        if not np.all(values == np.round(values)):
            raise ValueError(f'--grid {p.label}: an integer parameter needs integer grid values, got {values.tolist()}')
        return Axis(p, tuple(int(v) for v in values))
    return Axis(p, tuple(float(v) for v in values))


def parse_random(text: str) -> Axis:
    """``NODE:NAME=LOW:HIGH`` -> a random :class:`Axis` (uniform in [LOW, HIGH))."""
    p, rest = parse_assignment(text)
    low, high = _numbers(rest, 2, f'--random {p.label}')
    if not high >= low:
        raise ValueError(f'--random {p.label}: HIGH must be >= LOW, got {low:g}:{high:g}')
    if p.is_int:
        raise ValueError(f'--random {p.label}: integer parameters take --grid, not --random')
    return Axis(p, (), low, high)


@dataclass(frozen=True)
class SweepPlan:
    """The runs of a sweep: one ExperimentSetup each, with the values that made it."""

    setups: tuple            # ExperimentSetup per run
    rows: tuple              # per run: {label: value} of the swept axes plus 'seed'
    axes: tuple              # Axis
    duration_s: float


def plan_sweep(base: ExperimentSetup, sets: Sequence[str] = (), grids: Sequence[str] = (),
               randoms: Sequence[str] = (), samples: int = 0, seeds: int = 1, sample_seed: int = 0,
               duration_s: float | None = None) -> SweepPlan:
    """Expand the command line's axes into runs (ParameterError / ValueError on bad input)."""
    if seeds < 1:
        raise ValueError(f'--seeds must be >= 1, got {seeds}')
    base = apply_overrides(base, overrides_from_text(sets))
    axes = [parse_grid(g) for g in grids] + [parse_random(r) for r in randoms]
    labels = [a.name.label for a in axes]
    if any(a.name.node == 'experiment' and a.name.name == 'duration_s' for a in axes):
        raise ValueError('experiment:duration_s cannot be swept (the runs of an ensemble share it): use --duration')
    dup = {x for x in labels if labels.count(x) > 1}
    if dup:
        raise ValueError(f'swept twice: {sorted(dup)}')
    rand = [a for a in axes if a.random]
    if rand and samples < 1:
        raise ValueError('--random needs --samples N (N >= 1)')
    if samples and not rand:
        raise ValueError('--samples needs at least one --random axis')
    rng = np.random.default_rng(sample_seed)
    draws = [tuple(float(rng.uniform(a.low, a.high)) for a in rand) for _ in range(samples)] or [()]
    grid = [a for a in axes if not a.random]
    duration = base.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f'--duration must be > 0 s, got {duration!r}')
    setups, rows = [], []
    for point in itertools.product(*(a.values for a in grid)):
        for draw in draws:
            values = list(zip(grid, point)) + list(zip(rand, draw))
            s = apply_overrides(base, [(a.name, v) for a, v in values])
            for j in range(seeds):
                run = s.replace(seed=s.seed + j, duration_s=duration)
                setups.append(run)
                rows.append(dict({a.name.label: v for a, v in values}, seed=run.seed))
    return SweepPlan(tuple(setups), tuple(rows), tuple(axes), duration)


def run_chunk(setups: Sequence[ExperimentSetup], duration_s: float,
              options=None) -> list[dict]:
    """One chunk of runs as one ensemble -> a row of metrics per run (picklable, for workers).

    The ensemble (numba, the compiled kernel) is imported here, in the process that steps the
    runs: a local sweep's parent never imports it, and its worker processes, forked before
    they import it, pay for it in parallel (about 0.5 s each: ``import numba`` and its first
    cache load) instead of the parent before the fork."""
    from pprobot_model.ensemble import EnsembleOptions, run_ensemble
    return [r.as_row() for r in run_ensemble(setups, duration_s, options or EnsembleOptions())]


def _chunks(n: int, size: int) -> list[range]:
    return [range(i, min(n, i + size)) for i in range(0, n, size)]


def _timing_key(s: ExperimentSetup) -> tuple:
    from pprobot_model.ensemble_dynamics import COMMON_TIMING
    return tuple(s.rig[n] for n in COMMON_TIMING)


def chunk_plan(plan: SweepPlan, chunk_size: int) -> list[list[int]]:
    """Run indices per chunk: consecutive runs of the same timing, at most ``chunk_size`` each."""
    if chunk_size < 1:
        raise ValueError(f'--chunk must be >= 1, got {chunk_size}')
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(plan.setups):
        groups.setdefault(_timing_key(s), []).append(i)
    out = []
    for idx in groups.values():
        out += [[idx[j] for j in r] for r in _chunks(len(idx), chunk_size)]
    return out


def run_sweep(plan: SweepPlan, workers: int = 1, scheduler: str | None = None, chunk_size: int | None = None,
              progress: Callable[[int], None] | None = None,
              while_waiting: Callable[[], None] | None = None) -> tuple[list[dict], dict]:
    """Run every chunk; returns (rows in plan order, engine info for summary.json).

    ``workers`` local processes (1: in this process), or a Dask ``scheduler`` address
    (``tcp://HOST:PORT``, or ``local:N`` to start a LocalCluster of N processes).
    ``progress(runs_done)`` is called as chunks finish.  ``while_waiting()`` runs in a thread
    of this process once every chunk has gone to the worker processes (so never while they are
    forked), overlapping e.g. the plots' imports with the runs; not with ``workers=1``, where it
    would take the interpreter from the runs.
    """
    n = len(plan.setups)
    if workers < 1:
        raise ValueError(f'--workers must be >= 1, got {workers}')
    if chunk_size is None:
        chunk_size = max(1, min(512, math.ceil(n / workers)))
    chunks = chunk_plan(plan, chunk_size)
    results: list[dict | None] = [None] * n

    def done(idx, rows):
        for i, r in zip(idx, rows):
            results[i] = r
        if progress is not None:
            progress(len(idx))

    args = [([plan.setups[i] for i in idx], plan.duration_s) for idx in chunks]
    def submitted():
        if while_waiting is not None:
            threading.Thread(target=while_waiting, name='while-waiting', daemon=True).start()

    if scheduler:
        engine = _run_dask(scheduler, chunks, args, done, submitted)
    elif workers == 1 or len(chunks) == 1:
        for idx, a in zip(chunks, args):
            done(idx, run_chunk(*a))
        engine = {'engine': 'ensemble (in process)', 'workers': 1}
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        with ProcessPoolExecutor(max_workers=min(workers, len(chunks))) as pool:
            futs = {pool.submit(run_chunk, *a): idx for idx, a in zip(chunks, args)}
            submitted()
            for f in as_completed(futs):
                done(futs[f], f.result())
        engine = {'engine': 'ensemble (local processes)', 'workers': min(workers, len(chunks))}
    engine.update(chunks=len(chunks), chunk_size=chunk_size)
    return results, engine


def _run_dask(scheduler: str, chunks, args, done, submitted) -> dict:
    from distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler.startswith('local:'):
        try:
            nw = int(scheduler.split(':', 1)[1])
        except ValueError:
            nw = 0
        if nw < 1:
            raise ValueError(f'--scheduler local:N needs N >= 1 worker processes, got {scheduler!r}')
        cluster = LocalCluster(n_workers=nw, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    elif scheduler.startswith('tcp://'):
        client = Client(scheduler, timeout=30)
    else:
        raise ValueError(f'--scheduler: expected tcp://HOST:PORT or local:N, got {scheduler!r}')
    try:
        nworkers = len(client.scheduler_info().get('workers', {}))
        futs = [client.submit(run_chunk, *a, pure=False) for a in args]
        submitted()
        where = {f.key: idx for f, idx in zip(futs, chunks)}
        for f in as_completed(futs):
            done(where[f.key], f.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return {'engine': f'ensemble (dask {"LocalCluster" if cluster else scheduler})', 'workers': nworkers}


def _csv_value(v: Any) -> Any:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ''
    return v


def write_results(out: Path, plan: SweepPlan, rows: Sequence[dict], summary: dict) -> list[Path]:
    """results.csv, summary.json and the plots; returns the PNG paths."""
    out.mkdir(parents=True, exist_ok=True)
    swept = [a.name.label for a in plan.axes]
    columns = swept + ['seed'] + list(METRIC_COLUMNS) + ['stable', 'reason']
    with open(out / 'results.csv', 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for meta, row in zip(plan.rows, rows):
            full = dict(row, **meta)
            w.writerow([_csv_value(full.get(c)) for c in columns])
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    from .sweep_plots import plot_sweep
    return plot_sweep(out, plan, rows)


def add_arguments(ap, default_config: str) -> None:
    ap.add_argument('--config', default=default_config, help='experiment parameter file')
    ap.add_argument('--config-dir', default=None, help='folder of the base parameter files')
    ap.add_argument('--set', action='append', default=[], metavar='NODE:NAME=VALUE',
                    help='fixed override, e.g. controller:gains.kd=0.01 (NODE: rig, controller, reference, experiment)')
    ap.add_argument('--grid', action='append', default=[], metavar='NODE:NAME=START:STOP:COUNT',
                    help='grid axis, COUNT values from START to STOP')
    ap.add_argument('--random', action='append', default=[], metavar='NODE:NAME=LOW:HIGH',
                    help='random axis, uniform in [LOW, HIGH) (with --samples)')
    ap.add_argument('--samples', type=int, default=0, help='random samples (joint draws of every --random axis)')
    ap.add_argument('--sample-seed', type=int, default=0, help='seed of the random samples')
    ap.add_argument('--seeds', type=int, default=1, help='noise seeds per point (the file\'s seed + 0..K-1)')
    ap.add_argument('--duration', type=float, default=None, help='simulated time per run [s] (default: the file\'s)')
    ap.add_argument('--out', required=True, help='output folder')
    ap.add_argument('--workers', type=int, default=os.cpu_count() or 1, help='local worker processes')
    ap.add_argument('--scheduler', default=None, help='Dask scheduler tcp://HOST:8786, or local:N for a LocalCluster')
    ap.add_argument('--chunk', type=int, default=None, help='runs per ensemble (default: runs / workers, <= 512)')


def _progress_bar(total: int):
    quiet = not sys.stderr.isatty() or os.environ.get('CI', '').lower() == 'true'
    if quiet:
        return None, lambda: None
    from tqdm import tqdm
    bar = tqdm(total=total, unit='run', file=sys.stderr)
    return bar.update, bar.close


def cmd_sweep(a) -> int:
    t0 = time.perf_counter()
    base = load_experiment(a.config, a.config_dir)
    plan = plan_sweep(base, a.set, a.grid, a.random, a.samples, a.seeds, a.sample_seed, a.duration)
    warmup = min(s.warmup_s for s in plan.setups)
    if plan.duration_s <= warmup:
        print(f'pprobot sweep: WARNING: {plan.duration_s:g} s per run ends within the warm-up '
              f'(experiment:warmup_s = {warmup:g} s): no segment is scored, the steady-state, settling '
              f'and overshoot columns and the plots will be empty', file=sys.stderr)
    update, close = _progress_bar(len(plan.setups))
    try:
        rows, engine = run_sweep(plan, a.workers, a.scheduler, a.chunk, update, while_waiting=preload)
    finally:
        close()
    wall = time.perf_counter() - t0
    n = len(rows)
    stable = sum(1 for r in rows if r['stable'])
    summary = dict(runs=n, stable_runs=stable, duration_s=plan.duration_s, wall_s=wall, **engine,
                   simulated_run_seconds_per_wall_second=n * plan.duration_s / wall,
                   config=str(a.config), axes=[x.name.label for x in plan.axes], seeds=a.seeds,
                   load_average=list(os.getloadavg()))
    pngs = write_results(Path(a.out), plan, rows, summary)
    print(f'sweep {Path(a.config).stem}: {n} runs x {plan.duration_s:g} s, {stable} stable, '
          f'{wall:.1f} s wall ({summary["simulated_run_seconds_per_wall_second"]:.0f} simulated run-s per s, '
          f'{engine["engine"]}, {engine["workers"]} workers)')
    print(f'  results: {Path(a.out) / "results.csv"}')
    for p in pngs:
        print(f'  plot:    {p}')
    return 0
