"""pprobot study gains: the simulated stable region of (K_P, K_D) and K_I against Proposition 2."""
import csv
from pathlib import Path

PAPER = Path(__file__).resolve().parents[2] / 'config/experiments/paper.yaml'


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
