"""Set-point generators: the paper's square waves, a step, a constant, and their change times."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pprobot_model import Reference, ReferenceConfig
from pprobot_model.params import load_params_file

ROOT = Path(__file__).resolve().parents[2]


def config(kind='square', centre=(64.0, 64.0), amplitude=(16.0, 16.0), frequency=(0.2, 0.4), step_time=1.0):
    return ReferenceConfig(kind, centre, amplitude, frequency, step_time)


PAPER = Reference(ReferenceConfig.from_params(load_params_file(ROOT / 'config' / 'reference.yaml', 'reference')))


def test_given_the_reference_file_then_it_is_the_papers_square_wave():
    assert PAPER.config == config()


@pytest.mark.parametrize('t, expected', [
    (0.0, (80.0, 80.0)), (1.0, (80.0, 80.0)), (1.25, (80.0, 48.0)), (2.4999, (80.0, 48.0)),
    (2.5, (48.0, 80.0)), (3.75, (48.0, 48.0)), (4.9999, (48.0, 48.0)), (5.0, (80.0, 80.0)),
    (6.25, (80.0, 48.0)), (12.5, (48.0, 80.0)), (17.5, (48.0, 80.0)), (19.99, (48.0, 48.0)),
])
def test_given_the_papers_frequencies_then_the_square_wave_takes_the_corner_values(t, expected):
    assert PAPER.at(t) == expected


@pytest.mark.parametrize('t, expected', [
    (0.0, 1.25), (1.0, 1.25), (1.25, 2.5), (2.4, 2.5), (2.5, 3.75), (4.99, 5.0), (5.0, 6.25), (18.76, 20.0),
])
def test_given_the_papers_frequencies_then_changes_come_every_1_25_s(t, expected):
    assert PAPER.next_change_s(t) == pytest.approx(expected, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, 40.0))
@example(2.5 - 1e-13).via('just before a change')
@example(2.5).via('on a change')
@example(2.5 + 1e-13).via('just after a change')
@example(25.0 - 1e-12).via('just before a late change')
@example(0.0)
def test_given_any_time_then_the_value_holds_until_the_next_change_and_changes_there(t):
    nxt = PAPER.next_change_s(t)
    assert t < nxt <= t + 1.25 + 1e-9
    value = PAPER.at(t)
    for s in np.linspace(t, nxt, 7)[:-1]:
        assert PAPER.at(s) == value
    assert PAPER.at(nxt) != value


def test_given_the_change_times_over_20_s_then_there_are_16_segments():
    t, changes = 0.0, []
    while True:
        t = PAPER.next_change_s(t)
        if t >= 20.0:
            break
        changes.append(t)
    np.testing.assert_allclose(changes, np.arange(1, 16) * 1.25)


@pytest.mark.parametrize('frequency, t', [((0.2, 0.4), 2.5 - 1e-13), ((0.7, 0.0), 1.5)],
                         ids=['just-before-a-change', 'f-0.7Hz'])
def test_given_a_time_just_before_a_change_then_next_change_is_that_change_and_the_value_differs_there(frequency, t):
    ref = Reference(config(frequency=frequency))
    nxt = ref.next_change_s(t)
    assert ref.at(nxt) != ref.at(t)
    for s in np.linspace(t, nxt, 5)[:-1]:
        assert ref.at(s) == ref.at(t)


def follow_on_the_tick_grid(ref, duration_s=20.0, period_s=0.0005):
    """What run_experiment does: re-read at(t) and next_change_s(t) at the first tick t >= the last
    next change.  Returns the ticks [s] where the value it holds differs from at(t)."""
    nxt, held, stale = -math.inf, None, []
    for k in range(int(round(duration_s / period_s))):
        t = k * period_s
        if t >= nxt:
            held, nxt = ref.at(t), ref.next_change_s(t)
        if held != ref.at(t):
            stale.append(t)
    return stale




@pytest.mark.parametrize('frequency', [
    (0.2, 0.4), (0.5, 0.25), (0.1, 1.0),
    pytest.param((1.16, 0.0), id='1.16Hz'),   # was: the old value held for a whole segment
    pytest.param((1.25, 0.0), id='1.25Hz'),   # was: a change one tick late
])
def test_given_a_consumer_on_the_control_tick_grid_then_it_never_holds_a_stale_reference(frequency):
    assert follow_on_the_tick_grid(Reference(config(frequency=frequency))) == []


def test_given_a_zero_frequency_axis_then_it_holds_centre_plus_amplitude():
    ref = Reference(config(frequency=(0.0, 0.5)))
    assert ref.at(0.0) == (80.0, 80.0) and ref.at(1.5) == (80.0, 48.0)
    assert ref.next_change_s(0.0) == 1.0
    assert Reference(config(frequency=(0.0, 0.0))).next_change_s(3.0) == math.inf


def test_given_a_step_then_it_jumps_once_at_the_step_time():
    ref = Reference(config(kind='step', amplitude=(5.0, -3.0), step_time=2.0))
    assert ref.at(0.0) == (64.0, 64.0) and ref.at(1.999) == (64.0, 64.0)
    assert ref.at(2.0) == (69.0, 61.0) and ref.at(100.0) == (69.0, 61.0)
    assert ref.next_change_s(0.0) == 2.0 and ref.next_change_s(1.999) == 2.0
    assert ref.next_change_s(2.0) == math.inf and ref.next_change_s(3.0) == math.inf


def test_given_a_constant_then_it_is_the_centre_forever():
    ref = Reference(config(kind='constant', centre=(50.0, 70.0)))
    assert ref.at(0.0) == ref.at(123.0) == (50.0, 70.0)
    assert ref.next_change_s(0.0) == math.inf
