"""The pprobot command's offline sub-commands: experiment and check-gains."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PPROBOT = Path(sys.executable).parent / 'pprobot'


def run(*args, cwd=None):
    return subprocess.run([str(PPROBOT), *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_experiment_writes_metrics_and_plots(tmp_path):
    out = tmp_path / 'run'
    proc = run('experiment', '--config', str(ROOT / 'config/experiments/paper.yaml'), '--duration', '8.75',
               '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / 'metrics.json').read_text())
    for key in ('steady_state_error_px', 'steady_state_error_measured_px', 'settling_time_s', 'overshoot_px',
                'peak_torque_nm', 'rms_error_px', 'duration_s', 'segments'):
        assert key in metrics
    assert abs(metrics['duration_s'] - 8.75) < 1e-2
    assert metrics['segments'] == 3          # changes at 5.0, 6.25, 7.5 s after the 5 s warm-up
    for png in ('positions.png', 'errors.png', 'torques.png'):
        data = (out / png).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000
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
