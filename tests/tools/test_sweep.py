"""pprobot sweep: NODE:NAME overrides, the plan of runs, local and Dask engines, the outputs."""
import csv
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pprobot_model.ensemble import run_ensemble
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_tools.sweep import METRIC_COLUMNS, plan_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / 'config/experiments/paper.yaml'
PPROBOT = Path(sys.executable).parent / 'pprobot'


def run(*args):
    return subprocess.run([str(PPROBOT), *args], capture_output=True, text=True, timeout=300,
                          env={'PATH': '/usr/bin:/bin', 'CI': 'true'})


@pytest.fixture(scope='module')
def base():
    return load_experiment(PAPER).replace(warmup_s=0.5)


def test_plan_is_grid_times_samples_times_seeds(base):
    plan = plan_sweep(base, ['controller:gains.ki=0'], ['controller:gains.kp=0.1:0.3:3'],
                      ['rig:camera.rotation_rad=-0.1:0.1'], samples=2, seeds=2, duration_s=1.0)
    assert len(plan.setups) == 3 * 2 * 2
    assert [r['controller:gains.kp'] for r in plan.rows[::4]] == [0.1, 0.2, 0.3]
    assert [r['seed'] for r in plan.rows[:2]] == [0, 1]
    assert all(s.controller.ki == (0.0, 0.0) and s.duration_s == 1.0 for s in plan.setups)
    rot = {r['rig:camera.rotation_rad'] for r in plan.rows}
    assert len(rot) == 2 and all(-0.1 <= v < 0.1 for v in rot)
    with pytest.raises(ValueError, match='--samples'):
        plan_sweep(base, randoms=['rig:camera.rotation_rad=0:0.1'])
    with pytest.raises(ValueError, match='COUNT'):
        plan_sweep(base, grids=['controller:gains.kp=0.1:0.3:2.5'])
    with pytest.raises(ValueError, match='--duration'):
        plan_sweep(base, grids=['experiment:duration_s=1:2:2'])


def test_experiment_set_equals_the_changed_setup(tmp_path, base):
    proc = run('experiment', '--config', str(PAPER), '--duration', '1.0', '--set', 'controller:gains.ki=0',
               '--set', 'experiment:warmup_s=0.5', '--out', str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    got = json.loads((tmp_path / 'metrics.json').read_text())
    want = run_experiment(base.replace(controller=base.controller.replace(gains__ki=[0.0, 0.0])), 1.0).as_dict()
    assert got['set'] == ['controller:gains.ki=0', 'experiment:warmup_s=0.5']
    assert got['rms_error_px'] == pytest.approx(want['rms_error_px'], abs=1e-12)


def test_sweep_command_writes_results_summary_and_plots(tmp_path, base):
    out = tmp_path / 'sw'
    proc = run('sweep', '--config', str(PAPER), '--set', 'experiment:warmup_s=0.5',
               '--grid', 'controller:gains.kp=0.15:0.3:2', '--grid', 'controller:gains.kd[0]=0.004:0.02:2',
               '--seeds', '2', '--duration', '1.0', '--workers', '2', '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ''                       # no progress bar without a terminal / in CI
    rows = list(csv.DictReader(open(out / 'results.csv')))
    assert len(rows) == 8
    assert list(rows[0])[:3] == ['controller:gains.kp', 'controller:gains.kd[0]', 'seed']
    assert set(METRIC_COLUMNS) | {'stable', 'reason'} <= set(rows[0])
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['runs'] == 8 and summary['workers'] == 2 and summary['engine'] == 'ensemble (local processes)'
    assert summary['simulated_run_seconds_per_wall_second'] == pytest.approx(8 * 1.0 / summary['wall_s'])
    for png in ('heatmap.png', 'line_controller_gains.kp.png', 'line_controller_gains.kd_0_.png'):
        assert (out / png).read_bytes()[:4] == b'\x89PNG'
    # each row is the ensemble's run of that point (the chunking does not change a run)
    plan = plan_sweep(base, grids=['controller:gains.kp=0.15:0.3:2', 'controller:gains.kd[0]=0.004:0.02:2'],
                      seeds=2, duration_s=1.0)
    direct = run_ensemble(plan.setups, 1.0)
    for row, d in zip(rows, direct):
        assert float(row['rms_error_px']) == pytest.approx(d.metrics['rms_error_px'], abs=1e-9)
        assert row['stable'] == 'True'


def test_a_sweep_that_ends_within_the_warm_up_says_its_metrics_will_be_empty(tmp_path):
    proc = run('sweep', '--config', str(PAPER), '--grid', 'controller:gains.kp=0.15:0.3:2',
               '--duration', '0.3', '--workers', '1', '--out', str(tmp_path / 'sw'))
    assert proc.returncode == 0, proc.stderr
    assert 'WARNING' in proc.stderr and 'experiment:warmup_s = 5 s' in proc.stderr
    rows = list(csv.DictReader(open(tmp_path / 'sw' / 'results.csv')))
    assert len(rows) == 2 and all(r['steady_state_error_px'] == '' for r in rows)


def test_dask_local_cluster_gives_the_in_process_results(base):
    pytest.importorskip('distributed')
    plan = plan_sweep(base, grids=['controller:gains.kp=0.1:0.4:3'], seeds=2, duration_s=0.6)
    local, eng_local = run_sweep(plan, workers=1, chunk_size=2)
    dask, eng_dask = run_sweep(plan, scheduler='local:2', chunk_size=2)
    assert eng_local['chunks'] == eng_dask['chunks'] == 3 and eng_dask['workers'] == 2
    assert 'LocalCluster' in eng_dask['engine']
    for a, b in zip(local, dask):
        assert a.keys() == b.keys()
        for k in a:
            assert a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])), k


def test_while_waiting_runs_beside_worker_processes_and_never_in_process(base):
    plan = plan_sweep(base, grids=['controller:gains.kp=0.1:0.4:2'], seeds=1, duration_s=0.2)
    calls = []

    def note():
        calls.append(threading.current_thread().name)
    inproc, _ = run_sweep(plan, workers=1, while_waiting=note)
    assert calls == []
    pooled, engine = run_sweep(plan, workers=2, while_waiting=note)
    assert engine['workers'] == 2
    deadline = time.monotonic() + 10.0
    while not calls and time.monotonic() < deadline:
        time.sleep(0.01)
    assert calls == ['while-waiting']
    for a, b in zip(inproc, pooled):
        assert a.keys() == b.keys()
        assert all(a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])) for k in a)
