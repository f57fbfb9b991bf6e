"""pprobot_tools.sweep_plots: a line per grid axis and a heatmap per pair, of made-up results whose
means are known, read back from the PNGs' sizes and the plotted data."""
from pathlib import Path

import matplotlib.image as mpimg
import pytest

from pprobot_model.experiment import load_experiment
from pprobot_tools.sweep import plan_sweep
from pprobot_tools.sweep_plots import _grouped, plot_sweep

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def base():
    return load_experiment(ROOT / 'config/experiments/paper.yaml')


def test_given_a_grid_and_seeds_then_the_mean_of_the_stable_runs_per_value(base):
    plan = plan_sweep(base, grids=['controller:gains.kp[0]=0.1:0.3:3'], seeds=2)
    label = plan.axes[0].name.label
    # a made-up metric per run: 10 x K_P plus the seed; the last run is unstable
    rows = [{'steady_state_error_px': 10 * m[label] + m['seed'], 'stable': True} for m in plan.rows]
    rows[-1]['stable'] = False
    g = _grouped(plan, rows, [label])
    kps = sorted({m[label] for m in plan.rows})
    assert kps == pytest.approx([0.1, 0.2, 0.3])
    seeds = sorted({m['seed'] for m in plan.rows})
    assert g[(kps[0],)] == (pytest.approx(1.0 + sum(seeds) / 2), False)
    assert g[(kps[2],)][1] is True                         # an unstable run at the last value
    assert g[(kps[2],)][0] == pytest.approx(3.0 + seeds[0])   # the stable one alone


def test_given_two_grid_axes_then_lines_and_a_heatmap_are_written(base, tmp_path):
    plan = plan_sweep(base, grids=['controller:gains.kp[0]=0.1:0.3:3',
                                   'controller:gains.kd[0]=0.002:0.006:2'])
    rows = [{'steady_state_error_px': 1.0, 'stable': True} for _ in plan.rows]
    paths = plot_sweep(tmp_path, plan, rows)
    names = sorted(p.name for p in paths)
    assert sum(n.startswith('line_') for n in names) == 2 and any('heat' in n for n in names), names
    for p in paths:
        img = mpimg.imread(p)
        assert img.shape[0] > 100 and img.shape[1] > 100


def test_given_no_swept_axis_then_no_picture(base, tmp_path):
    plan = plan_sweep(base, seeds=2)
    assert plot_sweep(tmp_path, plan, [{'stable': True}] * len(plan.rows)) == []
