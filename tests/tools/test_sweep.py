"""pprobot sweep: NODE:NAME overrides, the plan of runs, local and Dask engines, the outputs."""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from pprobot_model.ensemble import run_ensemble
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_model.params import ParameterError
from pprobot_tools.overrides import apply_overrides, overrides_from_text, parse_name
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


def test_an_element_a_whole_array_and_the_rig_section(base):
    s = apply_overrides(base, overrides_from_text(['controller:gains.kp[1]=0.3']))
    assert s.controller.kp == (0.22, 0.3) and s.controller.ki == base.controller.ki
    s = apply_overrides(base, overrides_from_text(['controller:gains.ki=0', 'experiment:seed=4',
                                                   'reference:amplitude_px=[10, 12]']))
    assert s.controller.ki == (0.0, 0.0) and s.seed == 4 and s.reference.amplitude_px == (10.0, 12.0)
    # rig: is the /** section: the controller's copy of camera.rotation_rad follows it
    s = apply_overrides(base, overrides_from_text(['rig:camera.rotation_rad=0.1']))
    assert s.rig['camera.rotation_rad'] == 0.1 and s.controller.rotation_rad == 0.1
    assert base.rig['camera.rotation_rad'] == 0.0          # the original is untouched


def test_unknown_or_bad_names_are_refused_with_the_nearest_valid_ones(base):
    with pytest.raises(ParameterError, match='controller:gains.kp'):
        parse_name('controller:gains.kpp')
    with pytest.raises(ParameterError, match='rig:camera.rotation_rad'):
        parse_name('rig:camera.rotaton_rad')
    with pytest.raises(ParameterError, match='out of range'):
        parse_name('controller:gains.kp[2]')
    with pytest.raises(ParameterError, match='not an array'):
        parse_name('experiment:seed[0]')
    with pytest.raises(ParameterError, match='gains.kd'):
        apply_overrides(base, overrides_from_text(['controller:gains.kd=-1']))
    proc = run('sweep', '--config', str(PAPER), '--grid', 'controler:gains.kp=0.1:0.3:2', '--out', '/nonexistent/x')
    assert proc.returncode == 2 and 'controller:gains.kp' in proc.stderr, proc.stderr
    proc = run('experiment', '--config', str(PAPER), '--set', 'rig:frction.active_viscous_nms=0', '--out', '/nonexistent/x')
    assert proc.returncode == 2 and 'rig:friction.active_viscous_nms' in proc.stderr, proc.stderr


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


def test_study_gains_maps_stability_against_proposition_2(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import numpy as np

    from pprobot_tools import study_gains
    # one K_P, two K_D (one where eq. 47 holds: K_D > lambda_max(M) + k_C2, about 28 N s/m), one K_I
    monkeypatch.setattr(study_gains, 'gain_points',
                        lambda quick: (np.array([0.5]), np.array([0.004, 40.0]), np.array([1.0])))
    a = SimpleNamespace(config=str(PAPER), config_dir=None, set=['experiment:warmup_s=1'], out=str(tmp_path),
                        quick=True, duration=2.0, workers=1)
    assert study_gains.cmd_study_gains(a) == 0
    rows = list(csv.DictReader(open(tmp_path / 'gains.csv')))
    assert len(rows) == 2 * (2 + 1)
    paper_like = [r for r in rows if r['map'] == 'kp_kd' and r['kd'] == '0.004']
    assert all(r['eq47'] == 'False' and r['guaranteed'] == 'False' for r in paper_like)
    strong = [r for r in rows if r['map'] == 'kp_kd' and r['kp'] == '0.5' and r['kd'] == '40.0']
    assert len(strong) == 2 and all(r['guaranteed'] == 'True' and r['stable'] == 'True' for r in strong)
    # the paper's K_D is stable only thanks to the joint viscous friction
    with_f = [r for r in paper_like if r['friction'].startswith('with ') and r['kp'] == '0.5']
    without = [r for r in paper_like if r['friction'].startswith('without') and r['kp'] == '0.5']
    assert with_f[0]['stable'] == 'True' and without[0]['stable'] == 'False'
    for png in ('gains_kp_kd.png', 'gains_ki.png'):
        assert (tmp_path / png).read_bytes()[:4] == b'\x89PNG'
