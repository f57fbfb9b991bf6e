"""The controller's belief of the rig: by default the rig section, overridden by its own section
only, the same offline (run_experiment), in the ensemble and in the overrides."""
import math
from pathlib import Path

import numpy as np
import pytest

from pprobot_model.belief import BELIEF_RIG_NAMES, Belief, base_triangle, belief_rig
from pprobot_model.camera import project
from pprobot_model.control_law import ControllerConfig
from pprobot_model.ensemble import EnsembleOptions, run_ensemble
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_model.kinematics import WorkspaceError, ik
from pprobot_model.params import ParameterError
from pprobot_model.rig import Rig

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / 'config' / 'experiments' / 'paper.yaml'
RIG = Rig.default()


@pytest.fixture(scope='module')
def paper():
    return load_experiment(PAPER)


def test_given_the_rig_section_alone_then_the_belief_is_the_rig(paper):
    b = paper.controller.belief
    assert b.proximal_m == b.distal_m == (RIG.L,) * 3 and b.mode == RIG.mode
    np.testing.assert_array_equal(np.array(b.base_m), RIG.base)
    assert base_triangle(RIG.d) == RIG.base_xy
    assert (b.scale_px_per_m, b.optical_axis_m, b.image_centre_px, b.rotation_rad) == (
        RIG['camera.scale_px_per_m'], RIG['camera.optical_axis_m'], RIG['camera.image_centre_px'],
        RIG['camera.rotation_rad'])
    for X in ([0.0, 0.02], [0.03, -0.01], [-0.02, 0.05]):
        np.testing.assert_allclose(b.ik(X), ik(RIG, X), rtol=0, atol=1e-12)
    # pixel -> metres inverts the camera (eq. 30), for a rotated camera too
    rot = RIG.replace(camera__rotation_rad=0.3, camera__scale_px_per_m=550.0)
    cfg = paper.controller.replace(camera__rotation_rad=0.3, camera__scale_px_per_m=550.0)
    X = np.array([0.021, -0.013])
    np.testing.assert_allclose(cfg.belief.pixel_to_metres(project(rot, X)), X, rtol=0, atol=1e-15)


def test_given_per_leg_corrections_then_only_that_leg_changes():
    cfg = load_experiment(PAPER).controller
    X = (0.01, 0.03)
    exact = cfg.belief.ik(X)
    longer = cfg.replace(belief__proximal_length_offset_m=[0.002, 0.0, 0.0]).belief
    moved = cfg.replace(belief__base_offset_m=[0.0, 0.0, 0.003, -0.001, 0.0, 0.0]).belief
    assert longer.proximal_m == (RIG.L + 0.002, RIG.L, RIG.L)
    assert moved.base_m[1] == pytest.approx((RIG.base_xy[1][0] + 0.003, RIG.base_xy[1][1] - 0.001), abs=1e-15)
    for belief, leg in ((longer, 0), (moved, 1)):
        th = belief.ik(X)
        assert th[leg] != pytest.approx(exact[leg], abs=1e-6)
        assert [th[i] for i in range(3) if i != leg] == [exact[i] for i in range(3) if i != leg]
        # the believed leg closes: |P - A| = a and |X - P| = b
        A = np.array(belief.base_m[leg])
        P = A + belief.proximal_m[leg] * np.array([math.cos(th[leg]), math.sin(th[leg])])
        assert np.linalg.norm(np.array(X) - P) == pytest.approx(belief.distal_m[leg], abs=1e-12)
    with pytest.raises(WorkspaceError, match='believed workspace'):
        cfg.belief.ik((0.0, -0.3))


@pytest.mark.parametrize('name, value', [
    ('belief.proximal_length_offset_m', [0.06, 0.0, 0.0]),       # outside [-0.05, 0.05] m
    ('belief.base_offset_m', [0.0] * 5),                         # 6 values
    ('camera.scale_px_per_m', -600.0),
    ('law', 'pid'),
    ('joint_gains.kp', [0.0, 1.0, 1.0]),
    ('geometry.working_mode', [1, 0, 1]),
])
def test_given_a_bad_belief_or_law_value_then_parameter_error_names_it(paper, name, value):
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
        ControllerConfig.from_params({**paper.controller.to_params(), name: value})


def test_given_a_misspelt_belief_name_then_it_is_refused(paper):
    with pytest.raises(ParameterError, match='belief.base_ofset_m'):
        ControllerConfig.from_params({**paper.controller.to_params(), 'belief.base_ofset_m': [0.0] * 6})


def _overlay(tmp_path, text):
    f = tmp_path / 'paper_overlay.yaml'
    f.write_text(PAPER.read_text() + text)
    return f


def test_given_a_controller_section_value_then_the_belief_changes_and_the_truth_does_not(tmp_path):
    f = _overlay(tmp_path, '/**/controller:\n  ros__parameters:\n    camera: {rotation_rad: 0.07}\n'
                           '    belief: {proximal_length_offset_m: [0.0, 0.001, 0.0]}\n'
                           '/**:\n  ros__parameters:\n    camera: {rotation_rad: 0.02, scale_px_per_m: 610.0}\n')
    s = load_experiment(f, ROOT / 'config')
    # the controller's own section ranks above /** (even a /** later in the files, as rcl does);
    # the /** values reach both, where the controller has none of its own
    assert s.controller.rotation_rad == 0.07 and s.rig['camera.rotation_rad'] == 0.02
    assert s.controller.scale_px_per_m == 610.0 == s.rig['camera.scale_px_per_m']
    assert s.controller.belief.proximal_m[1] == pytest.approx(RIG.L + 0.001, abs=1e-15) and s.rig.L == RIG.L
    assert {'camera.rotation_rad', 'belief.proximal_length_offset_m'} <= s.controller_section_names
    assert 'camera.scale_px_per_m' not in s.controller_section_names


def test_given_belief_errors_then_offline_equals_the_ensemble_run_by_run(paper):
    """Runs with different belief errors (both laws) in one batch equal run_experiment to 1e-9."""
    base = paper.replace(warmup_s=1.0)
    c = base.controller
    cases = [
        base,
        base.replace(controller=c.replace(camera__rotation_rad=0.1)),
        base.replace(controller=c.replace(belief__proximal_length_offset_m=[0.004, 0.0, -0.002])),
        base.replace(controller=c.replace(law='joint_pid', camera__optical_axis_m=[0.003, 0.02])),
        base.replace(controller=c.replace(law='joint_pid', belief__base_offset_m=[0.003, 0.0, 0.0, 0.0, 0.0, 0.0])),
        base.replace(controller=c.replace(law='joint_pid', camera__scale_px_per_m=630.0, camera__rotation_rad=-0.05)),
        base.replace(controller=c.replace(law='joint_pid', belief__distal_length_offset_m=[0.0, 0.0, 0.003],
                                          limits__joint_integral_clamp_rad_s=0.002)),
        # the truth differs, the belief does not
        base.replace(rig=base.rig.replace(camera__rotation_rad=0.1)),
    ]
    duration = 2.5
    runs = run_ensemble(cases, duration, EnsembleOptions(flag_on_stop=False, flag_on_singular=False,
                                                         max_error_px=math.inf, record=True))
    for i, (s, er) in enumerate(zip(cases, runs)):
        sr = run_experiment(s, duration)
        for key in ('Xi_true_px', 'tau_nm', 'integral_px_s'):
            assert np.max(np.abs(getattr(sr, key) - er.series[key])) <= 1e-9, (i, key)
        if s.controller.law == 'joint_pid':
            assert np.max(np.abs(sr.joint_integral_rad_s - er.series['joint_integral_rad_s'])) <= 1e-9, i
        for key, v in sr.metrics.items():
            if key != 'per_segment' and v is not None:
                assert abs(v - er.metrics[key]) <= 1e-9, (i, key)
        assert er.stable, i
    # the belief errors changed the runs (a test that compares equal runs would prove nothing)
    tau = [er.series['tau_nm'][-1] for er in runs]
    assert all(np.max(np.abs(tau[0] - t)) > 1e-6 for t in tau[1:])


def test_belief_rig_is_the_rig_of_the_flat_parameters(paper):
    params = {**RIG.params, **paper.controller.replace(camera__rotation_rad=0.2).to_params()}
    r = belief_rig(params)
    assert r['camera.rotation_rad'] == 0.2 and r['links.proximal_mass_kg'] == RIG['links.proximal_mass_kg']
    with pytest.raises(ParameterError, match='links.distal_mass_kg'):
        belief_rig({k: v for k, v in params.items() if k != 'links.distal_mass_kg'})
    assert set(BELIEF_RIG_NAMES) <= set(paper.controller.to_params())
    with pytest.raises(ParameterError, match='belief.distal_length_offset_m'):
        Belief.from_values({**paper.controller.to_params(), 'geometry.link_length_m': 0.01,
                            'belief.distal_length_offset_m': (-0.02, 0.0, 0.0)})
