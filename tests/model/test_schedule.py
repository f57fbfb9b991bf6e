"""The rig's timing model in whole ticks (pprobot_model.schedule): which event fires on which
tick, the nominal counts, the rounding of the latency."""

import pytest

from pprobot_model import Rig
from pprobot_model.plant_config import PlantConfig
from pprobot_model.schedule import ABSOLUTE, DIAGNOSTICS, EXPOSURE, RELEASE, RENDER, TRUTH, Schedule


@pytest.fixture(scope='module')
def rig():
    return Rig.default()


# --- schedule ------------------------------------------------------------------------------------

def test_given_the_rig_timing_then_each_event_fires_on_its_ticks(rig):
    s = Schedule.from_rig(rig, PlantConfig())
    assert (s.period_ns, s.vision_every, s.absolute_every, s.latency_ticks) == (500_000, 10, 30, 8)
    ticks = {flag: [k for k in range(61) if s.events(k) & flag]
             for flag in (ABSOLUTE, EXPOSURE, RENDER, RELEASE)}
    assert ticks[ABSOLUTE] == [0, 30, 60]
    assert ticks[EXPOSURE] == [0, 10, 20, 30, 40, 50, 60]
    assert ticks[RENDER] == [1, 11, 21, 31, 41, 51]
    assert ticks[RELEASE] == [8, 18, 28, 38, 48, 58]
    assert [k for k in range(4001) if s.events(k) & DIAGNOSTICS] == [0, 2000, 4000]
    quiet = [k for k in range(30) if s.is_quiet(k)]
    assert 0 not in quiet and 1 not in quiet and 8 not in quiet and 2 in quiet
    assert s.has_quiet_ticks()
    every_tick = Schedule.from_rig(rig.replace(timing__vision_period_s=0.0005), PlantConfig())
    assert not every_tick.has_quiet_ticks()


def test_given_one_second_of_ticks_then_the_streams_have_their_nominal_counts(rig):
    s = Schedule.from_rig(rig, PlantConfig())
    flags = [s.events(k) for k in range(2000)]
    assert sum(1 for f in flags if f & EXPOSURE) == 200
    assert sum(1 for f in flags if f & ABSOLUTE) == 67     # 66.7 Hz: ticks 0, 30, ..., 1980


@pytest.mark.parametrize('period_s, every', [(0.005, 10), (0.0, 1), (0.0005, 1), (0.0002, 1), (0.0031, 6),
                                             (0.015, 30)])
def test_given_a_ground_truth_period_then_truth_is_sampled_at_its_multiples(rig, period_s, every):
    s = Schedule.from_rig(rig, PlantConfig(ground_truth_period_s=period_s))
    assert s.truth_every == every
    flagged = [k for k in range(3 * every) if s.events(k) & TRUTH]
    # the state at the end of tick k is stamped (k + 1) T: the stamps are multiples of the period
    assert [(k + 1) * s.period_ns for k in flagged] == [j * every * s.period_ns for j in (1, 2, 3)]
    assert list(s.truth_ticks(3 * every)) == flagged
    # beyond the table's start-up ticks the cached flags agree with the rule
    assert [k for k in range(5000, 5000 + 2 * every) if s.events(k) & TRUTH] == \
        [k for k in range(5000, 5000 + 2 * every) if (k + 1) % every == 0]


def test_given_a_run_shorter_than_one_truth_period_then_its_last_tick_is_scored(rig):
    s = Schedule.from_rig(rig, PlantConfig())
    assert list(s.truth_ticks(1)) == [0] and list(s.truth_ticks(9)) == [8]
    assert list(s.truth_ticks(10)) == [9] and list(s.truth_ticks(25)) == [9, 19]
    assert len(s.truth_ticks(0)) == 0


def test_given_one_second_then_ground_truth_has_its_nominal_count(rig):
    s = Schedule.from_rig(rig, PlantConfig())
    assert sum(1 for k in range(2000) if s.events(k) & TRUTH) == 200
    assert s.is_quiet(9) == Schedule.from_rig(rig, PlantConfig(ground_truth_period_s=0.0)).is_quiet(9)


@pytest.mark.parametrize('latency_s, ticks, render_delay', [(0.0, 0, 0), (0.0002, 0, 0),
                                                            (0.0005, 1, 1), (0.012, 24, 1)])
def test_given_a_camera_latency_then_it_is_rounded_to_ticks(rig, latency_s, ticks, render_delay):
    s = Schedule.from_rig(rig, PlantConfig(camera_latency_s=latency_s))
    assert (s.latency_ticks, s.render_delay_ticks) == (ticks, render_delay)
    assert s.slots_needed() >= ticks // s.vision_every + 1
