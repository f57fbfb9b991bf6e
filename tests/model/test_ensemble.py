"""The ensemble engine equals the scalar offline experiment run by run, and flags bad runs."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from pprobot_model.ensemble import EnsembleOptions, reference_events, run_ensemble
from pprobot_model.experiment import load_experiment, run_experiment

ROOT = Path(__file__).resolve().parents[2]
DURATION = 3.0      # s: the 0.4 Hz square wave changes at 1.25 and 2.5 s; one complete segment is scored
NO_FLAGS = EnsembleOptions(flag_on_stop=False, flag_on_singular=False, max_error_px=math.inf, record=True)


@pytest.fixture(scope='module')
def base():
    return load_experiment(ROOT / 'config/experiments/paper.yaml').replace(warmup_s=1.0)


def _heterogeneous(s):
    c, r, rig = s.controller, s.reference, s.rig
    return {
        'paper': s,
        'seed 1': s.replace(seed=1),
        'seed 2, noise 0.1 px': s.replace(seed=2, vision_noise_px=0.1),
        'no noise': s.replace(vision_noise_px=0.0),
        'K_I = 0': s.replace(controller=c.replace(gains__ki=[0.0, 0.0])),
        'K_P (0.3, 0.15)': s.replace(controller=c.replace(gains__kp=[0.3, 0.15]), seed=5),
        'K_D (0.02, 0.01)': s.replace(controller=c.replace(gains__kd=[0.02, 0.01])),
        'velocity filter 40 Hz': s.replace(controller=c.replace(velocity__filter_cutoff_hz=40.0)),
        'atan saturation, eps 2 px': s.replace(controller=c.replace(saturation__function='atan',
                                                                   saturation__epsilon_px=2.0)),
        'integral clamp 0.3 px s': s.replace(controller=c.replace(limits__integral_clamp_px_s=0.3)),
        'torque clip 0.3 N m': s.replace(controller=c.replace(limits__torque_limit_nm=0.3)),
        'camera beta 0.2 rad (belief 0)': s.replace(rig=rig.replace(camera__rotation_rad=0.2)),
        'lighter friction, heavier links': s.replace(rig=rig.replace(friction__active_viscous_nms=0.05,
                                                                     links__distal_mass_kg=0.12)),
        'load, 4096-count encoders, no Coulomb': s.replace(rig=rig.replace(
            load__active_torque_nm=[0.08, -0.03, 0.0], encoders__incremental_counts_per_rev=4096,
            friction__active_coulomb_nm=0.0)),
        'step reference': s.replace(reference=dataclasses.replace(r, kind='step', step_time_s=1.5)),
        'constant reference': s.replace(reference=dataclasses.replace(r, kind='constant', centre_px=(70.0, 58.0))),
        'square 10 px at 0.5/0.3 Hz': s.replace(reference=dataclasses.replace(
            r, amplitude_px=(10.0, -6.0), frequency_hz=(0.5, 0.3))),
        'leaves the workspace (60 px steps)': s.replace(reference=dataclasses.replace(r, amplitude_px=(16.0, 60.0))),
        'unstable (K_P 2, no joint friction)': s.replace(controller=c.replace(gains__kp=[2.0, 2.0]),
                                                         rig=rig.replace(friction__active_viscous_nms=0.0)),
    }


def _assert_metrics_equal(a: dict, b: dict, name: str):
    for key, va in a.items():
        vb = b[key]
        if key == 'per_segment':
            assert len(va) == len(vb), name
            for sa, sb in zip(va, vb):
                _assert_metrics_equal(sa, sb, f'{name} segment')
        elif va is None or vb is None:
            assert va is None and vb is None, f'{name}: {key} {va} vs {vb}'
        elif isinstance(va, float) and math.isnan(va):
            assert math.isnan(vb), f'{name}: {key}'
        else:
            assert abs(va - vb) <= 1e-9, f'{name}: {key} {va!r} vs {vb!r}'


def test_every_run_equals_the_scalar_experiment(base):
    """19 heterogeneous runs in one ensemble: trajectories to 1e-9 px, every metric to 1e-9.

    Flags off, so the runs that reach a mechanical stop go on held there as in the scalar loop."""
    cases = _heterogeneous(base)
    names = list(cases)
    runs = run_ensemble([cases[n] for n in names], DURATION, NO_FLAGS)
    worst = 0.0
    for name, er in zip(names, runs):
        sr = run_experiment(cases[name], DURATION)
        for key in ('Xi_true_px', 'X_m', 'tau_nm', 'Xi_ref_px', 'integral_px_s', 'Xi_meas_px'):
            a, b = getattr(sr, key), er.series[key]
            assert a.shape == b.shape, f'{name}: {key}'
            scale = 600.0 if key == 'X_m' else 1.0          # metres -> pixels
            d = float(np.nanmax(np.abs(a - b))) * scale if a.size else 0.0
            assert d <= 1e-9, f'{name}: {key} differs by {d:.3g}'
            if key == 'Xi_true_px':
                worst = max(worst, d)
        np.testing.assert_array_equal(np.isnan(sr.Xi_used_px), np.isnan(er.series['Xi_used_px']))
        np.testing.assert_allclose(sr.t_exposure_s, er.series['t_exposure_s'], rtol=0, atol=1e-12)
        _assert_metrics_equal(sr.as_dict(), er.metrics, name)
        assert er.stable
    assert worst <= 1e-9
    stops = {n: r.metrics['stops'] for n, r in zip(names, runs)}
    assert stops['leaves the workspace (60 px steps)'] > 0 and stops['unstable (K_P 2, no joint friction)'] > 0
    assert stops['paper'] == 0


def test_substeps_and_a_slower_camera_in_their_own_ensemble(base):
    """Shared timing differs from the default: 2 RK4 substeps, vision every 10 ms, 15 ms late."""
    rig = base.rig.replace(timing__substeps_per_tick=2, timing__vision_period_s=0.01, timing__vision_delay_s=0.015)
    cases = [base.replace(rig=rig), base.replace(rig=rig, seed=9, controller=base.controller.replace(gains__ki=[0.1, 0.0]))]
    runs = run_ensemble(cases, 1.0, NO_FLAGS)
    for s, er in zip(cases, runs):
        sr = run_experiment(s, 1.0)
        assert np.max(np.abs(sr.Xi_true_px - er.series['Xi_true_px'])) <= 1e-9
        _assert_metrics_equal(sr.as_dict(), er.metrics, 'substeps')


def test_bad_runs_are_flagged_kept_and_equal_until_then(base):
    cases = _heterogeneous(base)
    names = ['paper', 'leaves the workspace (60 px steps)', 'unstable (K_P 2, no joint friction)']
    setups = [cases[n] for n in names]
    runs = run_ensemble(setups, 1.5, EnsembleOptions(record=True))
    assert [r.stable for r in runs] == [True, False, False]
    assert [r.reason for r in runs] == [None, 'mechanical_stop', 'mechanical_stop']
    for s, er in zip(setups, runs):
        sr = run_experiment(s, 1.5)
        ne = len(er.series['t_s'])
        assert np.max(np.abs(sr.Xi_true_px[:ne] - er.series['Xi_true_px'])) <= 1e-9
        if not er.stable:
            assert ne < len(sr.t_s) and er.flagged_at_s == pytest.approx(ne * 5e-4)
            assert sr.stops > 0 and er.metrics['stops'] == 1          # flagged at its first stop
            assert sr.X_m[ne - 1, 0] == sr.X_m[ne - 2, 0]              # ... where the scalar is held too
        if er.stable:
            _assert_metrics_equal(sr.as_dict(), er.metrics, 'paper')


def test_divergence_flag_and_singular_jacobian_flag(base):
    far = base.replace(reference=dataclasses.replace(base.reference, kind='constant', centre_px=(64.0, 200.0)))
    picky = base.replace(controller=base.controller.replace(limits__min_jacobian_conditioning=0.999))
    runs = run_ensemble([far, picky, base], 0.5, EnsembleOptions(max_error_px=100.0))
    assert (runs[0].reason, runs[1].reason, runs[2].reason) == ('diverged', 'singular_jacobian', None)
    assert runs[0].flagged_at_s == pytest.approx(5e-4) and runs[1].metrics['faults'] == 1
    assert runs[2].stable and runs[2].simulated_s == pytest.approx(0.5)
    # without the flag, the singular run waits with zero torque, as the scalar experiment does
    quiet = run_ensemble([picky], 0.5, EnsembleOptions(flag_on_singular=False))[0]
    assert quiet.stable and quiet.metrics['faults'] == run_experiment(picky, 0.5).faults > 0


def test_reference_events_are_the_ticks_the_scalar_loop_reevaluates(base):
    ticks, values, stamps = reference_events(base, 20000, 500_000)
    assert ticks[0] == 0 and np.all(np.diff(ticks) > 0)
    # square waves at 0.2 and 0.4 Hz change every 1.25 s = 2500 ticks
    assert list(ticks[:4]) == [0, 2500, 5000, 7500]
    assert values[0].tolist() == [80.0, 80.0] and values[1].tolist() == [80.0, 48.0]
    assert stamps[1] - stamps[0] == 1_250_000_000
    # a change between two ticks applies from the tick after it: 1/0.6 s = 3333.33 ticks
    odd = base.replace(reference=dataclasses.replace(base.reference, frequency_hz=(0.3, 0.0)))
    ticks, _, stamps = reference_events(odd, 10000, 500_000)
    assert stamps[1] - stamps[0] == 1_666_666_667 and ticks[1] == 3334


def test_bad_input_is_refused_naming_the_parameter(base):
    with pytest.raises(ValueError, match='setups'):
        run_ensemble([], 1.0)
    other = base.replace(rig=base.rig.replace(timing__vision_period_s=0.01))
    with pytest.raises(ValueError, match='timing.vision_period_s'):
        run_ensemble([base, other], 1.0)
    with pytest.raises(ValueError, match='duration_s'):
        run_ensemble([base, base.replace(duration_s=3.0)])
    with pytest.raises(ValueError, match='max_error_px'):
        EnsembleOptions(max_error_px=0.0)
