"""pprobot study calibration --quick: the files, and what each law keeps or loses with a wrong belief."""
import csv
import json
import math
import time
from pathlib import Path

import pytest

from pprobot_model.experiment import load_experiment
from pprobot_tools.cli import main
from pprobot_tools.study_calibration import COLUMNS, KINDS, believe, error_grid

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / 'config' / 'experiments' / 'paper.yaml'


def test_believe_changes_the_controller_only():
    base = load_experiment(PAPER)
    for kind in KINDS:
        s = believe(base, 'joint_pid', kind, 0.01)
        assert s.rig.params == base.rig.params and s.controller.law == "joint_pid"
        assert s.controller.belief != base.controller.belief, kind.name
    s = believe(base, 'visual_pid', KINDS[2], 0.05)
    assert s.controller.scale_px_per_m == pytest.approx(630.0)
    grid = error_grid(False)
    assert all(0.0 in v for v in grid.values()) and max(grid['camera_rotation']) > 0.9


@pytest.mark.timeout(400)
def test_quick_study_writes_the_table_and_the_figure_and_measures_each_law(tmp_path):
    t0 = time.perf_counter()
    assert main(['study', 'calibration', '--quick', '--out', str(tmp_path)]) == 0
    wall = time.perf_counter() - t0
    with open(tmp_path / 'calibration.csv') as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == COLUMNS
        rows = list(reader)
    assert (tmp_path / 'calibration.png').stat().st_size > 10_000
    summary = json.loads((tmp_path / 'summary.json').read_text())
    grid = error_grid(True)
    assert len(rows) == 2 * sum(len(v) for v in grid.values())

    def row(law, kind, value):
        (r,) = [r for r in rows if r['law'] == law and r['error_kind'] == kind and float(r['error_value']) == value]
        return {k: (None if v == '' else v == 'True' if k == 'stable' else v if k in ('law', 'error_kind')
                    else float(v)) for k, v in r.items()}

    exact_v, exact_j = row('visual_pid', 'camera_rotation', 0.0), row('joint_pid', 'camera_rotation', 0.0)
    assert exact_v['stable'] and exact_j['stable']
    assert exact_v['final_error_px'] < 0.1 and exact_j['final_error_px'] < 0.1     # both settle exactly
    # the visual PID keeps its accuracy with a 0.05 rad (3 degree) rotation error ...
    small = row('visual_pid', 'camera_rotation', 0.05)
    assert small['stable'] and small['steady_state_error_px'] < 1.1 * exact_v['steady_state_error_px']
    assert small['final_error_px'] < 0.1
    # ... and never uses eta*h, O or the base joints: the same runs as with the exact belief
    for kind in ('camera_scale', 'camera_offset', 'base_position'):
        wrong = row('visual_pid', kind, max(grid[kind]))
        assert {k: wrong[k] for k in COLUMNS[3:]} == {k: exact_v[k] for k in COLUMNS[3:]}, kind
    # the joint PID puts the end effector where its belief of the camera says: an offset error
    # dO [m] moves it by eta*h dO = 600 px/m x 3 mm = 1.8 px, and a scale error e by e / (1 + e) of
    # the set-point's distance to the image of O (the image centre): |(76, 54) - (64, 64)| x 0.05 / 1.05
    offset = row('joint_pid', 'camera_offset', 0.003)
    assert offset['final_error_px'] == pytest.approx(600.0 * 0.003, rel=0.15)
    assert offset['steady_state_error_px'] > 2 * exact_j['steady_state_error_px']
    scale = row('joint_pid', 'camera_scale', 0.05)
    assert scale['final_error_px'] == pytest.approx(math.hypot(12.0, 10.0) * 0.05 / 1.05, rel=0.15)
    assert row('joint_pid', 'camera_rotation', 0.05)['final_error_px'] > 5 * exact_j['final_error_px']
    # where beta breaks the visual PID: the square waves are lost at 0.95 rad
    assert not row('visual_pid', 'camera_rotation', 0.95)['stable']
    assert summary['visual_pid_rotation_unstable_from_rad'] == 0.95
    # a wrong base joint: the joint PID's integrals load an internal torque, the visual PID's do not
    internal = {(r['law'], r['error_kind'], r['error_value']): r['internal_torque_nm'] for r in summary['internal_torque']}
    assert internal[('joint_pid', 'base_position', 0.003)] > 10 * internal[('joint_pid', 'base_position', 0.0)]
    assert internal[('visual_pid', 'base_position', 0.003)] < 0.01
    print(f'quick study: {wall:.1f} s wall, load {summary["load_average"]}')
