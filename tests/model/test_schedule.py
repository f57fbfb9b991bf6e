"""The rig's timing model in whole ticks (pprobot_model.schedule): which event fires on which
tick, the nominal counts, the rounding of the latency."""

import pytest

from pprobot_model import Rig
from pprobot_model.plant_config import PlantConfig
from pprobot_model.schedule import ABSOLUTE, DIAGNOSTICS, EXPOSURE, RELEASE, RENDER, Schedule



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


@pytest.mark.parametrize('latency_s, ticks, render_delay', [(0.0, 0, 0), (0.0002, 0, 0),
                                                            (0.0005, 1, 1), (0.012, 24, 1)])
def test_given_a_camera_latency_then_it_is_rounded_to_ticks(rig, latency_s, ticks, render_delay):
    s = Schedule.from_rig(rig, PlantConfig(camera_latency_s=latency_s))
    assert (s.latency_ticks, s.render_delay_ticks) == (ticks, render_delay)
    assert s.slots_needed() >= ticks // s.vision_every + 1
