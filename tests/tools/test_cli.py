"""The pprobot command's offline sub-commands: experiment and check-gains."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg

from pprobot_model import load_experiment

ROOT = Path(__file__).resolve().parents[2]
PPROBOT = Path(sys.executable).parent / 'pprobot'


def run(*args, cwd=None):
    return subprocess.run([str(PPROBOT), *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def colour_fraction(png, rgb, tol=0.02):
    img = mpimg.imread(png)[..., :3]
    return float(np.mean(np.all(np.abs(img - np.array(rgb)) < tol, axis=-1)))


def test_experiment_writes_metrics_of_its_trajectory_and_plots_of_it(tmp_path):
    out = tmp_path / 'run'
    proc = run('experiment', '--config', str(ROOT / 'config/experiments/paper.yaml'), '--duration', '8.75',
               '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    assert abs(metrics['duration_s'] - 8.75) < 1e-2
    assert metrics['segments'] == 3          # changes at 5.0, 6.25, 7.5 s after the 5 s warm-up
    # the metrics are those of the trajectory written beside them (docs/ARCHITECTURE.md §6, computed here)
    traj = np.load(out / 'trajectory.npz')
    t, tau = traj['t_s'], traj['tau_nm']
    ref_at = np.vstack([traj['Xi_ref_px'][1:], traj['Xi_ref_px'][-1:]])     # set-point in force at t_s
    e = np.linalg.norm(ref_at - traj['Xi_true_px'], axis=1)
    assert metrics['peak_torque_nm'] == pytest.approx(np.abs(tau).max(), rel=1e-12)
    # scored where the plant publishes ground truth: every ground_truth_period_s (config/plant.yaml)
    period = load_experiment(ROOT / 'config/experiments/paper.yaml').plant.ground_truth_period_s
    truth = np.isclose(t / period, np.round(t / period), rtol=0, atol=1e-6)
    assert truth.sum() == round(len(t) * (t[1] - t[0]) / period)
    t, e = t[truth], e[truth]
    assert metrics['rms_error_px'] == pytest.approx(np.sqrt(np.mean(e[t >= 5.0] ** 2)), rel=1e-9)
    # the mean error over the last 0.5 s of each scored segment (the last ends with the data)
    sse = max(e[(t >= t1 - 0.5 - 1e-9) & (t < t1 - 1e-9)].mean() for t1 in (6.25, 7.5, 8.75 + 2e-9))
    assert metrics['steady_state_error_px'] == pytest.approx(sse, rel=1e-9)
    # and behave as docs/ARCHITECTURE.md §5 says with the paper's gains: about 0.4 px, at most 0.6 px
    assert 0.0 < metrics['steady_state_error_px'] <= 0.6 and metrics['settling_time_s'] < 1.25
    assert 0.5 < metrics['peak_torque_nm'] < 2.0
    # the plots: documented sizes, with the measured (C0) and error (C3) curves drawn
    sizes = {'positions.png': (605, 880), 'errors.png': (605, 880), 'torques.png': (352, 880)}
    for png, size in sizes.items():
        data = (out / png).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and mpimg.imread(out / png).shape[:2] == size
    assert colour_fraction(out / 'positions.png', (0x1f / 255, 0x77 / 255, 0xb4 / 255)) > 5e-4
    assert colour_fraction(out / 'errors.png', (0xd6 / 255, 0x27 / 255, 0x28 / 255)) > 5e-4
    assert 'steady_state_error_px' in proc.stdout


def test_check_gains_reports_both_conditions():
    proc = run('check-gains', '--config', str(ROOT / 'config/experiments/paper.yaml'), '--json')
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d['eq47']['holds'] is False and d['eq48']['holds'] is True
    assert d['eq47']['lhs_lambda_min_KD'] == 0.004
    text = run('check-gains').stdout
    assert 'eq. 47' in text and 'FAILS' in text and 'eq. 48' in text and 'holds' in text


def test_bad_parameter_exits_2_naming_it(tmp_path):
    bad = tmp_path / 'experiments'
    bad.mkdir()
    for name in ('rig.yaml', 'controller.yaml', 'reference.yaml'):
        (tmp_path / name).write_text((ROOT / 'config' / name).read_text())
    (bad / 'bad.yaml').write_text('/**/controller:\n  ros__parameters:\n    gains:\n      kd: [0.004]\n')
    proc = run('experiment', '--config', str(bad / 'bad.yaml'), '--out', str(tmp_path / 'o'))
    assert proc.returncode == 2
    assert 'gains.kd' in proc.stderr and 'expected 2 values' in proc.stderr
    assert not (tmp_path / 'o').exists()


@pytest.mark.parametrize('command', ['experiment', 'sweep'])
def test_misspelt_names_exit_2_one_line_each_with_the_nearest_names(tmp_path, command):
    """The graph-wide registry offline: the names the nodes refuse, with the same message."""
    exp = tmp_path / 'experiments'
    exp.mkdir()
    for name in ('rig.yaml', 'controller.yaml', 'reference.yaml'):
        (tmp_path / name).write_text((ROOT / 'config' / name).read_text())
    bad = exp / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    geometry:\n      lnk_length_m: 0.15\n'
                   '/**/controller:\n  ros__parameters:\n    gains:\n      kpp: [0.22, 0.22]\n')
    args = ['--set', 'controller:gains.kp=0.2', '--out', str(tmp_path / 'o')] if command == 'sweep' \
        else ['--out', str(tmp_path / 'o')]
    proc = run(command, '--config', str(bad), *args)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"pprobot {command}: {bad}: section /**: unknown parameter 'geometry.lnk_length_m' (no node "
        'of the graph declares it); nearest: geometry.link_length_m',
        f"pprobot {command}: {bad}: section /**/controller: unknown parameter 'gains.kpp' (not "
        'declared by the controller); nearest: gains.kp'], proc.stderr
    assert not (tmp_path / 'o').exists()
