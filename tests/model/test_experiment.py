"""The offline closed-loop experiment: the paper's results, the rig's timing, determinism, replay."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from pprobot_model import Plant, Rig, ik, load_experiment, passive_angles, project, run_experiment
from pprobot_model.experiment import experiment_files

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENTS = ROOT / 'config' / 'experiments'
RIG = Rig.default()
ARRAYS = ('t_s', 'X_m', 'Xi_true_px', 'Xi_ref_px', 'Xi_used_px', 'tau_nm', 'integral_px_s', 't_exposure_s',
          'Xi_meas_px')


@pytest.fixture(scope='module')
def paper_setup():
    return load_experiment(EXPERIMENTS / 'paper.yaml')


@pytest.fixture(scope='module')
def paper_run(paper_setup):
    return run_experiment(paper_setup)


@pytest.fixture(scope='module')
def no_integral_run():
    return run_experiment(load_experiment(EXPERIMENTS / 'paper_no_integral.yaml'))


@pytest.fixture(scope='module')
def short_run(paper_setup):
    return run_experiment(paper_setup, duration_s=1.0)


def test_given_the_paper_files_then_the_setup_has_the_papers_gains_and_reference(paper_setup):
    assert paper_setup.controller.kp == (0.22, 0.22)
    assert paper_setup.controller.ki == (0.176, 0.156)
    assert paper_setup.controller.kd == (0.004, 0.004)
    assert paper_setup.reference.frequency_hz == (0.2, 0.4)
    assert paper_setup.duration_s == 20.0 and paper_setup.warmup_s == 5.0
    assert [Path(f).name for f in paper_setup.files] == ['rig.yaml', 'controller.yaml', 'reference.yaml',
                                                         'plant.yaml', 'vision.yaml',
                                                         'paper.yaml']
    no_ki = load_experiment(EXPERIMENTS / 'paper_no_integral.yaml')
    assert no_ki.controller.ki == (0.0, 0.0) and no_ki.controller.kp == (0.22, 0.22)


def test_given_the_papers_gains_then_the_error_settles_below_06_px(paper_run):
    m = paper_run.metrics
    assert m['steady_state_error_px'] <= 0.6
    assert m['steady_state_error_measured_px'] <= 0.65
    assert m['segments'] == 12
    assert m['settling_time_s'] is not None and m['settling_time_s'] < 1.0
    # docs/ARCHITECTURE.md §5 expectations, loosely: a clear overshoot, about 1 N m peak, legs far from singular
    assert 1.0 < m['overshoot_px'] < 5.0
    assert 0.5 < m['peak_torque_nm'] < 2.0
    assert paper_run.min_abs_sin_alpha > 0.5
    assert paper_run.stops == 0 and paper_run.faults == 0


def test_given_no_integral_then_a_clear_steady_state_error_remains(no_integral_run, paper_run):
    m = no_integral_run.metrics
    assert m['steady_state_error_px'] >= 2.0
    assert m['steady_state_error_px'] > 3.0 * paper_run.metrics['steady_state_error_px']
    np.testing.assert_array_equal(no_integral_run.integral_px_s, 0.0)
    assert no_integral_run.stops == 0


def test_given_the_integral_then_it_charges_against_the_load(paper_run):
    z = paper_run.integral_px_s
    assert np.all(np.isfinite(z))
    assert np.abs(z[-1]).max() > 0.1
    # never faster than eps per second
    assert np.abs(np.diff(z, axis=0)).max() <= 1.0 * 0.0005 * (1 + 1e-9)


def test_given_a_rotated_camera_known_to_the_controller_then_the_error_still_settles(paper_setup):
    beta = 0.5
    rotated = paper_setup.replace(rig=paper_setup.rig.replace(camera__rotation_rad=beta),
                                  controller=paper_setup.controller.replace(camera__rotation_rad=beta))
    m = run_experiment(rotated).metrics
    assert m['steady_state_error_px'] <= 0.6
    assert m['settling_time_s'] is not None


def test_given_a_run_then_vision_samples_arrive_every_5_ms(paper_run):
    t_exp = paper_run.t_exposure_s
    assert len(t_exp) == 4000 and t_exp[0] == 0.0
    np.testing.assert_allclose(np.diff(t_exp), 0.005, rtol=0, atol=1e-12)
    np.testing.assert_allclose(paper_run.t_s[:3], [0.0005, 0.001, 0.0015])
    assert len(paper_run.t_s) == 40000


def test_given_a_run_then_the_controller_uses_each_measurement_5_ms_after_its_exposure(short_run):
    used, meas = short_run.Xi_used_px, short_run.Xi_meas_px
    assert np.all(np.isnan(used[:10]))                     # nothing has arrived before 5 ms
    k = np.arange(10, len(used))
    np.testing.assert_array_equal(used[10:], meas[(k - 10) // 10])
    np.testing.assert_array_equal(short_run.tau_nm[:10], 0.0)


def test_given_a_run_then_each_measurement_is_the_projection_at_its_exposure_plus_the_noise(short_run,
                                                                                              paper_setup):
    # the state at the start of tick k is the one logged at the end of tick k - 1
    X_start = np.vstack([paper_setup.rig['initial.end_effector_m'], short_run.X_m[:-1]])
    exposed = project(paper_setup.rig, X_start[::10])
    noise = short_run.Xi_meas_px - exposed
    assert np.abs(noise).max() < 6 * paper_setup.vision_noise_px
    assert np.std(noise) == pytest.approx(paper_setup.vision_noise_px, rel=0.15)
    np.testing.assert_allclose(short_run.Xi_true_px, project(paper_setup.rig, short_run.X_m), atol=1e-9)


def test_given_the_same_seed_then_runs_are_identical(short_run, paper_setup):
    again = run_experiment(paper_setup, duration_s=1.0)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(again, name), getattr(short_run, name), err_msg=name)
    assert repr(again.metrics) == repr(short_run.metrics)          # repr: NaN equals NaN


def test_given_another_seed_then_the_vision_noise_changes(short_run, paper_setup):
    other = run_experiment(paper_setup.replace(seed=paper_setup.seed + 1), duration_s=1.0)
    np.testing.assert_array_equal(other.t_exposure_s, short_run.t_exposure_s)
    assert np.all(other.Xi_meas_px[0] != short_run.Xi_meas_px[0])
    assert np.mean(np.any(other.Xi_meas_px != short_run.Xi_meas_px, axis=1)) > 0.99


def test_given_no_vision_noise_then_the_seed_does_not_matter(paper_setup):
    quiet = paper_setup.replace(vision_noise_px=0.0)
    a = run_experiment(quiet, duration_s=0.3)
    b = run_experiment(quiet.replace(seed=99), duration_s=0.3)
    np.testing.assert_array_equal(a.X_m, b.X_m)
    np.testing.assert_array_equal(a.Xi_meas_px, b.Xi_meas_px)


def test_given_the_recorded_torques_then_a_plant_reproduces_the_trajectory_exactly(paper_run, paper_setup):
    plant = Plant(paper_setup.rig)
    X = np.empty_like(paper_run.X_m)
    for k, tau in enumerate(paper_run.tau_nm):
        info = plant.step(tuple(tau))
        assert not info.saturated
        X[k] = plant.ground_truth()
    np.testing.assert_array_equal(X, paper_run.X_m)


@pytest.fixture(scope='module')
def four_second_run(paper_setup):
    return run_experiment(paper_setup.replace(warmup_s=1.0), duration_s=4.0)


def test_given_a_result_then_as_dict_carries_the_metrics_computed_here_from_its_arrays(four_second_run, paper_setup):
    """docs/ARCHITECTURE.md §6 on the run's own arrays, warm-up 1 s: changes at 1.25, 2.5 and 3.75 s, so two
    complete segments scored (the open 0.25 s one is shorter than both); e = ||Xi* - Xi|| at the
    instants the plant publishes as ground truth (every ground_truth_period_s of config/plant.yaml)."""
    r = four_second_run
    d = r.as_dict()
    # Xi_ref_px[k] is the set-point of tick k, Xi_true_px[k] the position at its end, t_s[k]: the
    # set-point in force at t_s[k] is the next tick's
    ref_at = np.vstack([r.Xi_ref_px[1:], r.Xi_ref_px[-1:]])
    period = paper_setup.plant.ground_truth_period_s          # from config/plant.yaml
    truth = np.nonzero(np.isclose(r.t_s / period, np.round(r.t_s / period), rtol=0, atol=1e-6))[0]
    assert len(truth) == round(4.0 / period) and r.t_s[truth[0]] == pytest.approx(period)
    t, e_vec, ref_at = r.t_s[truth], (ref_at - r.Xi_true_px)[truth], ref_at[truth]
    e = np.linalg.norm(e_vec, axis=1)
    assert d['segments'] == 2
    assert d['duration_s'] == pytest.approx(4.0 - 0.005, abs=1e-9)
    assert d['peak_torque_nm'] == pytest.approx(np.abs(r.tau_nm).max(), rel=1e-12)
    assert d['rms_error_px'] == pytest.approx(math.sqrt(np.mean(e[t >= 1.0] ** 2)), rel=1e-9)
    sse, settle, over = [], [], []
    for t0, t1 in ((1.25, 2.5), (2.5, 3.75)):
        seg = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
        sse.append(e[seg & (t >= t1 - 0.5 - 1e-9)].mean())
        outside = np.nonzero(e[seg] >= 2.0)[0]
        settle.append(t[seg][outside[-1] + 1] - t0)
        step = np.sign(ref_at[seg][0] - ref_at[max(np.nonzero(seg)[0][0] - 1, 0)])
        over.append(max(0.0, max((-e_vec[seg][:, k] * step[k]).max() for k in range(2) if step[k])) if step.any() else 0.0)
    assert d['steady_state_error_px'] == pytest.approx(max(sse), rel=1e-9)
    assert d['settling_time_s'] == pytest.approx(max(settle), abs=1e-9)
    assert d['overshoot_px'] == pytest.approx(max(over), rel=1e-9)
    assert 0.0 < d['settling_time_s'] < 1.25 and d['overshoot_px'] > 0.5
    # the run's health: the smallest |sin alpha_i| along the trajectory, by the IK (every 10th tick)
    sin_min = min(np.abs(np.sin(passive_angles(RIG, ik(RIG, X), X))).min()
                  for X in r.X_m[::10])
    assert d['min_abs_sin_alpha'] == pytest.approx(sin_min, abs=1e-3)
    assert d['stops'] == 0 and d['faults'] == 0


def test_given_an_experiment_without_base_files_then_file_not_found_names_them(tmp_path):
    exp = tmp_path / 'experiments' / 'x.yaml'
    exp.parent.mkdir()
    exp.write_text('/**/experiment:\n  ros__parameters:\n    duration_s: 1.0\n')
    with pytest.raises(FileNotFoundError, match='rig.yaml'):
        experiment_files(exp)
    files = experiment_files(exp, config_dir=ROOT / 'config')
    assert files[-1] == exp and files[0].name == 'rig.yaml'


def test_given_the_setup_then_replace_returns_a_changed_copy(paper_setup):
    other = paper_setup.replace(duration_s=2.0)
    assert other.duration_s == 2.0 and paper_setup.duration_s == 20.0
    assert dataclasses.replace(paper_setup, seed=3).seed == 3
