"""Response metrics (docs/ARCHITECTURE.md §6) on hand-built series with known answers."""

import math

import numpy as np
import pytest

from pprobot_model import compute_metrics
from pprobot_model.metrics import hold_at, reference_changes

DT = 0.001


def step_series(t_end=10.0, t_step=5.0, before=(60.0, 64.0), after=(70.0, 64.0), response=None):
    """Reference stepping from ``before`` to ``after`` at ``t_step``; the true position follows
    ``response(s)`` (s = time since the step, returns (n, 2) px) and sits on the reference before."""
    t = np.arange(0.0, t_end, DT)
    t_ref = np.array([0.0, t_step])
    ref = np.array([before, after])
    true = np.tile(np.array(before, dtype=float), (len(t), 1))
    s = t[t >= t_step] - t_step
    true[t >= t_step] = response(s) if response is not None else np.array(after)
    return t_ref, ref, t, true


def exponential(tau_s=2.0, start=60.0, end=70.0):
    def response(s):
        x = end - (end - start) * np.exp(-s / tau_s)
        return np.stack([x, np.full_like(s, 64.0)], axis=1)
    return response


def test_given_an_exponential_step_response_then_settling_and_steady_state_error_are_the_analytic_ones():
    t_ref, ref, t, true = step_series(response=exponential(tau_s=2.0))
    m = compute_metrics(t_ref, ref, t, true, warmup_s=5.0)
    assert m['segments'] == 1
    # e(s) = 10 exp(-s/2) < 2 px for s > 2 ln 5
    assert m['settling_time_s'] == pytest.approx(2.0 * math.log(5.0), abs=2 * DT)
    # mean of 10 exp(-s/2) over the last 0.5 s of the 5 s segment: 40 (e^-2.25 - e^-2.5)
    assert m['steady_state_error_px'] == pytest.approx(40.0 * (math.exp(-2.25) - math.exp(-2.5)), rel=2e-3)
    assert m['overshoot_px'] == 0.0
    assert m['duration_s'] == pytest.approx(10.0 - DT)
    seg = m['per_segment'][0]
    assert seg['start_s'] == 5.0 and seg['end_s'] > t[-1]


@pytest.mark.parametrize('direction', [+1.0, -1.0], ids=['up', 'down'])
def test_given_a_response_that_passes_the_reference_then_the_overshoot_is_its_excursion(direction):
    """A ramp from 10 px short of the target to 3 px past it in 0.5 s, back onto it at 1 s."""
    target = 64.0 + direction * 6.0
    start = target - direction * 10.0

    def response(s):
        x = np.interp(s, [0.0, 0.5, 1.0], [start, target + direction * 3.0, target])
        return np.stack([x, np.full_like(s, 64.0)], axis=1)

    t_ref, ref, t, true = step_series(before=(start, 64.0), after=(target, 64.0), response=response)
    m = compute_metrics(t_ref, ref, t, true, warmup_s=5.0)
    assert m['overshoot_px'] == pytest.approx(3.0, abs=1e-9)
    # e < 2 px once x is back within 2 px: 3 -> 0 px over [0.5, 1] s crosses 2 px at 0.5 + 1/6 s
    assert m['settling_time_s'] == pytest.approx(0.5 + 1.0 / 6.0, abs=2 * DT)
    assert m['steady_state_error_px'] == pytest.approx(0.0, abs=1e-12)


def test_given_an_axis_that_did_not_step_then_its_excursion_is_not_overshoot():
    def response(s):
        return np.stack([np.full_like(s, 70.0), 64.0 + 1.5 * np.sin(s)], axis=1)
    t_ref, ref, t, true = step_series(response=response)
    assert compute_metrics(t_ref, ref, t, true, warmup_s=5.0)['overshoot_px'] == 0.0


def test_given_a_segment_that_never_settles_then_settling_time_is_none():
    def response(s):
        return np.stack([np.full_like(s, 65.0), np.full_like(s, 64.0)], axis=1)     # 5 px short, forever
    t_ref, ref, t, true = step_series(response=response)
    m = compute_metrics(t_ref, ref, t, true, warmup_s=5.0)
    assert m['settling_time_s'] is None
    assert m['per_segment'][0]['settling_time_s'] is None
    assert m['steady_state_error_px'] == pytest.approx(5.0)


def test_given_a_segment_always_inside_the_band_then_it_settles_at_once():
    t_ref, ref, t, true = step_series(response=lambda s: np.tile([69.0, 64.0], (len(s), 1)))
    m = compute_metrics(t_ref, ref, t, true, warmup_s=5.0)
    assert m['settling_time_s'] == 0.0 and m['steady_state_error_px'] == pytest.approx(1.0)


def square_run(err_px_by_segment, half_s=1.0, n_segments=8):
    """Reference toggling every ``half_s``; in segment j the true x is short by err_px_by_segment[j]."""
    t = np.arange(0.0, n_segments * half_s, DT)
    t_ref = np.arange(n_segments) * half_s
    ref = np.array([[64.0 + (16.0 if j % 2 == 0 else -16.0), 64.0] for j in range(n_segments)])
    seg = np.minimum((t / half_s + 1e-9).astype(int), n_segments - 1)
    true = ref[seg].copy()
    true[:, 0] -= np.sign(ref[seg, 0] - 64.0) * np.asarray(err_px_by_segment)[seg]
    return t_ref, ref, t, true


def test_given_a_warmup_then_segments_starting_before_it_are_not_scored():
    errors = [9.0, 8.0, 7.0, 1.0, 0.5, 0.25, 0.75, 0.1]
    t_ref, ref, t, true = square_run(errors)
    m = compute_metrics(t_ref, ref, t, true, warmup_s=3.0)
    assert m['segments'] == 5                                    # segments starting at 3, 4, 5, 6, 7 s
    assert [s['start_s'] for s in m['per_segment']] == [3.0, 4.0, 5.0, 6.0, 7.0]
    assert m['steady_state_error_px'] == pytest.approx(1.0)       # the largest after the warm-up
    assert m['rms_error_px'] == pytest.approx(math.sqrt(np.mean(np.square(errors[3:]))), rel=1e-3)
    assert compute_metrics(t_ref, ref, t, true, warmup_s=0.0)['steady_state_error_px'] == pytest.approx(9.0)
    assert compute_metrics(t_ref, ref, t, true, warmup_s=2.5)['segments'] == 5


def test_given_a_warmup_past_every_change_then_nothing_is_scored():
    t_ref, ref, t, true = square_run([1.0] * 8)
    m = compute_metrics(t_ref, ref, t, true, warmup_s=100.0)
    assert m['segments'] == 0
    assert m['steady_state_error_px'] is None and m['settling_time_s'] is None and m['rms_error_px'] is None


def test_given_tracker_measurements_then_the_measured_steady_state_error_uses_them():
    t_ref, ref, t, true = step_series()                          # the truth sits on the reference
    t_meas = np.arange(0.0, 10.0, 0.005)
    meas = hold_at(t_ref, ref, t_meas) + np.array([0.3, 0.4])   # the tracker is 0.5 px off
    m = compute_metrics(t_ref, ref, t, true, t_meas, meas, warmup_s=5.0)
    assert m['steady_state_error_px'] == pytest.approx(0.0, abs=1e-12)
    assert m['steady_state_error_measured_px'] == pytest.approx(0.5, rel=1e-12)
    assert compute_metrics(t_ref, ref, t, true, warmup_s=5.0)['steady_state_error_measured_px'] is None


def test_given_torques_then_the_peak_is_the_largest_magnitude():
    t_ref, ref, t, true = step_series()
    tau = np.zeros((len(t), 3))
    tau[100, 1] = -1.7
    tau[200, 2] = 1.2
    assert compute_metrics(t_ref, ref, t, true, t_tau=t, tau=tau)['peak_torque_nm'] == pytest.approx(1.7)
    assert compute_metrics(t_ref, ref, t, true)['peak_torque_nm'] is None


def test_given_a_reference_sampled_every_tick_then_changes_are_found_where_it_changes():
    t_ref = np.arange(10) * 0.1
    ref = np.array([[1, 1]] * 3 + [[2, 1]] * 4 + [[2, 3]] * 3, dtype=float)
    np.testing.assert_array_equal(reference_changes(t_ref, ref), [0, 3, 7])
    np.testing.assert_array_equal(hold_at(t_ref, ref[:, 0], np.array([-0.05, 0.0, 0.25, 0.31, 5.0]))[1:],
                                  [1.0, 1.0, 2.0, 2.0])
    assert math.isnan(hold_at(t_ref, ref[:, 0], np.array([-0.05]))[0])


def test_given_no_samples_then_metrics_refuse():
    with pytest.raises(ValueError):
        compute_metrics([], np.zeros((0, 2)), [0.0], [[0.0, 0.0]])


def test_given_a_run_cut_inside_a_segment_then_that_partial_segment_is_not_scored():
    # square reference with 1 s segments; the position converges slowly inside each segment, so a
    # segment cut after 0.3 s would score a large error if it counted
    t = np.arange(0.0, 7.3, 0.001)
    ref_t = np.arange(0.0, 7.3, 1.0)
    ref = np.stack([np.where(np.arange(len(ref_t)) % 2 == 0, 10.0, -10.0), np.zeros(len(ref_t))], axis=1)
    held = ref[np.searchsorted(ref_t, t, side='right') - 1]
    since = t - np.floor(t)
    true = held * (1.0 - np.exp(-since / 0.1))[:, None]
    m = compute_metrics(ref_t, ref, t, true, warmup_s=2.0)
    assert [s['start_s'] for s in m['per_segment']] == [2.0, 3.0, 4.0, 5.0, 6.0]
    full = compute_metrics(ref_t, ref, t[t < 7.0], true[t < 7.0], warmup_s=2.0)
    assert m['steady_state_error_px'] == pytest.approx(full['steady_state_error_px'])


def test_given_a_single_open_segment_after_warmup_then_it_is_scored():
    t = np.arange(0.0, 10.0, 0.001)
    ref_t, ref = np.array([0.0, 6.0]), np.array([[0.0, 0.0], [16.0, 0.0]])
    true = np.where(t[:, None] >= 6.0, [[15.5, 0.0]], [[0.0, 0.0]])
    m = compute_metrics(ref_t, ref, t, true, warmup_s=5.0)
    assert m['segments'] == 1 and m['steady_state_error_px'] == pytest.approx(0.5)


# --- edges (mutation check: each of these was a surviving mutant) --------------------------------
def test_given_no_position_samples_then_refused_and_one_sample_is_enough():
    with pytest.raises(ValueError, match='at least one'):
        compute_metrics([0.0], [[0.0, 0.0]], [], np.zeros((0, 2)))
    m = compute_metrics([0.0], [[3.0, 4.0]], [7.0], [[0.0, 0.0]], warmup_s=0.0)
    assert m['segments'] == 1 and m['steady_state_error_px'] == 5.0 and m['duration_s'] == 0.0


def test_given_a_clock_that_does_not_start_at_zero_then_the_duration_is_end_minus_start():
    t_ref, ref, t, true = step_series(response=exponential())
    m = compute_metrics(t_ref + 100.0, ref, t + 100.0, true, warmup_s=105.0)
    assert m['duration_s'] == pytest.approx(10.0 - DT, abs=1e-9) and m['segments'] == 1


def test_given_the_first_segment_scored_then_it_has_no_step_so_no_overshoot():
    """With no warm-up the first segment is scored, but nothing stepped into it: its excursion
    away from the next reference is not overshoot."""
    t = np.arange(0.0, 4.0, DT)
    t_ref, ref = np.array([0.0, 2.0]), np.array([[60.0, 64.0], [70.0, 64.0]])
    true = np.where(t[:, None] < 2.0, [[57.0, 64.0]], [[70.0, 64.0]])       # 3 px on the far side of 60
    m = compute_metrics(t_ref, ref, t, true, warmup_s=0.0)
    assert m['segments'] == 2
    assert [s['overshoot_px'] for s in m['per_segment']] == [0.0, 0.0] and m['overshoot_px'] == 0.0


def test_given_measurements_in_one_segment_only_then_the_measured_error_ignores_the_empty_one():
    t_ref, ref, t, true = step_series(t_end=10.0, t_step=5.0, response=exponential(tau_s=0.1))
    t_ref, ref = np.array([0.0, 2.5, 5.0]), np.array([[60.0, 64.0], [60.0, 64.0 + 1e-3], [70.0, 64.0]])
    t_meas = np.arange(6.0, 10.0, 0.005)
    meas = np.tile([69.0, 64.0], (len(t_meas), 1))
    m = compute_metrics(t_ref, ref, t, true, t_meas, meas, warmup_s=2.5)
    assert m['segments'] == 2
    assert math.isnan(m['per_segment'][0]['steady_state_error_measured_px'])
    assert m['steady_state_error_measured_px'] == pytest.approx(1.0)


@pytest.mark.parametrize('short_by, scored', [(0, True), (1, True), (2, False)])
def test_given_an_open_final_segment_then_it_counts_if_at_most_two_samples_short(short_by, scored):
    """A full 1 s final segment sampled every 1 ms has its last sample at 0.999 s (short_by 0):
    its measured length (first to last sample) may be up to two sample spacings shorter than a
    complete segment's and still be scored; one more sample less and it is not."""
    t_ref = np.array([0.0, 1.0, 2.0])
    ref = np.array([[60.0, 64.0], [70.0, 64.0], [60.0, 64.0]])
    t = np.arange(0, 3000 - short_by) * DT
    true = np.where(t[:, None] < 2.0, [[60.0, 64.0]], [[59.0, 64.0]])
    true = np.where((t[:, None] >= 1.0) & (t[:, None] < 2.0), [[70.0, 64.0]], true)
    m = compute_metrics(t_ref, ref, t, true, warmup_s=0.5)
    assert m['segments'] == (2 if scored else 1)
    assert m['steady_state_error_px'] == (1.0 if scored else 0.0)
