"""The plant node's ROS-free stepping logic (pprobot_sim.rig_clock), tick by tick.

Given / when / then: the RigClock against a bare Plant and against the offline experiment
(identical trajectories), the sensor schedule, the camera release queue, the torque watchdog
and the pacing policy of the master clock (with a fake clock: no timing assertion here).
"""
import math
import random
from pathlib import Path

import numpy as np
import pytest

from pprobot_model import MarkerRenderer, ParameterError, Plant, Rig
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_sim.rig_clock import (ABSOLUTE, ACTIVE, DIAGNOSTICS, EXPOSURE, PLANT_DEFAULTS,
                                   PLANT_PARAMS, RELEASE, RENDER, TRIPPED, WAITING, FrameSlot,
                                   Pacer, PlantConfig, RigClock, Schedule, Watchdog)

ROOT = Path(__file__).resolve().parents[2]
ZERO_LOAD = {'load__active_torque_nm': [0.0, 0.0, 0.0]}


@pytest.fixture(scope='module')
def rig():
    return Rig.default()


def _run_tick(clock):
    """One tick as the node runs it; returns (flags, released frames)."""
    flags = clock.begin_tick()
    clock.end_tick()
    released = []
    while (frame := clock.pop_released()) is not None:
        released.append(frame)
        clock.recycle(frame)
    return flags, released


# --- trajectory ----------------------------------------------------------------------------------

def test_given_random_commands_when_stepped_then_trajectory_equals_a_bare_plant(rig):
    clock = RigClock(rig)
    plant = Plant(rig)
    rnd = random.Random(3)
    held = (0.0, 0.0, 0.0)
    for k in range(3000):
        if rnd.random() < 0.3:
            held = tuple(rnd.uniform(-1.5, 1.5) for _ in range(3))
            clock.feed(held)
        clock.begin_tick()
        # the sensors read between begin and end are the state at t_k
        assert clock.plant.incremental_encoders() == plant.incremental_encoders()
        clock.end_tick()
        assert clock.tau == held          # the torque held during the tick just stepped
        plant.step(held)
        assert clock.plant.state == plant.state, k
    assert clock.k == plant.ticks == 3000
    assert clock.watchdog.trips == 0


def test_given_the_offline_experiments_torques_when_stepped_then_identical_trajectory():
    setup = load_experiment(ROOT / 'config' / 'experiments' / 'paper.yaml')
    result = run_experiment(setup, duration_s=1.0)
    clock = RigClock(setup.rig)
    X = np.empty_like(result.X_m)
    for k, tau in enumerate(result.tau_nm):
        clock.feed(tau)
        clock.begin_tick()
        clock.end_tick()
        X[k] = clock.plant.ground_truth()
    np.testing.assert_array_equal(X, result.X_m)
    assert np.ptp(result.X_m[:, 0]) > 1e-3   # the loop moved the end effector: a real check


def test_given_zero_torque_and_zero_load_when_stepped_then_the_end_effector_stays_put():
    clock = RigClock(Rig.default(**ZERO_LOAD))
    X0 = clock.plant.ground_truth()
    for _ in range(4000):
        clock.feed((0.0, 0.0, 0.0))
        _run_tick(clock)
    assert clock.plant.ground_truth() == X0


def test_given_the_default_load_and_zero_torque_then_the_end_effector_drifts(rig):
    # the counterpart of the test above: the load torque alone moves the rig (brake released)
    clock = RigClock(rig, PlantConfig(brake_until_first_command=False))
    X0 = clock.plant.ground_truth()
    for _ in range(400):
        _run_tick(clock)
    assert math.dist(clock.plant.ground_truth(), X0) > 1e-4


def test_given_the_power_on_brake_then_the_load_moves_nothing_until_the_first_command(rig):
    clock = RigClock(rig)                      # default: brake_until_first_command
    X0 = clock.plant.ground_truth()
    for _ in range(400):
        _run_tick(clock)
    assert clock.braked and clock.plant.ground_truth() == X0
    assert clock.plant.ticks == 400            # simulated time still runs with the clock
    clock.feed((0.0, 0.0, 0.0))                # the first valid command releases the brake for good
    for _ in range(400):
        _run_tick(clock)
    assert not clock.braked
    assert math.dist(clock.plant.ground_truth(), X0) > 1e-4


def test_given_skipped_ticks_then_physics_follows_wall_time_and_exposures_are_counted(rig):
    clock = RigClock(rig)
    plant = Plant(rig)
    tau = (0.2, -0.1, 0.05)
    for k in range(25):
        clock.feed(tau)
        if 5 <= k < 20:
            clock.skip_tick()
        else:
            _run_tick(clock)
        plant.step(tau)
    assert clock.plant.state == plant.state
    assert clock.skipped_ticks == 15
    assert clock.frames_skipped == 1          # the exposure of tick 10
    assert clock.frames_exposed == 2          # ticks 0 and 20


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


# --- camera --------------------------------------------------------------------------------------

@pytest.mark.parametrize('latency_s', [0.0, 0.004, 0.012])
def test_given_exposures_then_frames_are_released_latency_later_with_the_exposure_image(rig, latency_s):
    clock = RigClock(rig, PlantConfig(camera_latency_s=latency_s))
    plant = Plant(rig)
    reference = MarkerRenderer(rig)
    latency = clock.schedule.latency_ticks
    tau = (0.3, -0.2, 0.1)
    truth = {}
    released = []
    for k in range(200):
        clock.feed(tau)
        truth[k] = plant.image_px()
        _, frames = _run_tick(clock)
        for frame in frames:
            assert frame.release_tick == k == frame.exposure_tick + latency
            released.append((frame.exposure_tick, frame.Xi_px, frame.slot.pixels.copy()))
        plant.step(tau)
    expected_ticks = [k for k in range(0, 200, 10) if k + latency < 200]
    assert [r[0] for r in released] == expected_ticks
    for exposure, Xi, pixels in released:
        assert Xi == truth[exposure]
        np.testing.assert_array_equal(pixels, reference.render(truth[exposure]))
    assert released[0][2].max() > 200       # the marker is in the picture


def test_given_a_long_run_then_frame_buffers_are_reused(rig):
    made = []

    def new_slot():
        made.append(FrameSlot(np.zeros((128, 128), dtype=np.uint8)))
        return made[-1]

    clock = RigClock(rig, PlantConfig(camera_latency_s=0.012), new_slot=new_slot)
    for _ in range(2000):
        _run_tick(clock)
    assert len(made) == clock.schedule.slots_needed()
    assert clock.frames_exposed == 200


def test_given_a_latency_change_mid_run_then_pending_frames_keep_their_release_tick(rig):
    clock = RigClock(rig, PlantConfig(camera_latency_s=0.004))
    _run_tick(clock)                                   # tick 0 exposes, due at tick 8
    clock.configure(PlantConfig(camera_latency_s=0.0))
    releases = []
    for k in range(1, 12):
        releases += [(k, f.exposure_tick) for f in _run_tick(clock)[1]]
    assert releases == [(8, 0), (10, 10)]


# --- watchdog ------------------------------------------------------------------------------------

def test_given_no_command_then_the_torque_is_zero_and_the_watchdog_waits(rig):
    clock = RigClock(rig)
    for _ in range(100):
        _run_tick(clock)
        assert clock.tau == (0.0, 0.0, 0.0)
    assert clock.watchdog.state == WAITING and clock.watchdog.trips == 0


@pytest.mark.parametrize('timeout_s', [0.0005, 0.02, 0.0203])
def test_given_commands_stop_when_older_than_the_timeout_then_zero_torque_until_the_next(rig, timeout_s):
    clock = RigClock(rig, PlantConfig(watchdog_timeout_s=timeout_s))
    tau = (0.4, -0.3, 0.2)
    clock.feed(tau)                         # received before tick 0
    applied = []
    for _ in range(100):
        _run_tick(clock)
        applied.append(clock.tau)
    limit = math.floor(timeout_s / 0.0005 + 1e-9)   # last tick with age <= timeout
    assert all(t == tau for t in applied[:limit + 1])
    assert all(t == (0.0, 0.0, 0.0) for t in applied[limit + 1:])
    assert clock.watchdog.state == TRIPPED and clock.watchdog.trips == 1
    clock.feed(tau)
    clock.begin_tick()
    clock.end_tick()
    assert clock.tau == tau and clock.watchdog.state == ACTIVE
    assert clock.watchdog.trips == 1


def test_given_a_watchdog_then_it_trips_once_per_silence():
    wd = Watchdog(timeout_ticks=3)
    assert not wd.update(0)
    wd.feed(1)
    assert [wd.update(k) for k in range(1, 8)] == [True, True, True, True, False, False, False]
    assert wd.trips == 1
    wd.feed(8)
    assert wd.update(8) and wd.age_ticks(10) == 2


# --- pacing --------------------------------------------------------------------------------------

class FakeTime:
    """Monotonic clock [ns] advanced by the pacer's sleeps and by the 'work' of a tick."""

    def __init__(self, oversleep_ns=0):
        self.now = 1_000_000
        self.oversleep_ns = oversleep_ns
        self.sleeps = []

    def clock(self):
        self.now += 10    # every reading costs 10 ns, so a busy-wait terminates
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += int(round(s * 1e9)) + self.oversleep_ns


def test_given_an_idle_loop_then_the_pacer_sleeps_to_absolute_deadlines():
    ft = FakeTime(oversleep_ns=30_000)
    pacer = Pacer(500_000, max_catchup_s=0.02, busy_wait_s=0.0, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    starts = []
    for _ in range(5):
        assert pacer.wait() == 0
        starts.append(ft.now)
        ft.now += 100_000          # the tick's work
        pacer.done()
    # absolute deadlines: a constant oversleep does not accumulate
    assert all(0 <= s - (start + j * 500_000) <= 30_100 for j, s in enumerate(starts))
    assert pacer.overruns == 0 and pacer.stalls == 0


def test_given_a_busy_wait_tail_then_the_pacer_sleeps_short_and_spins_to_the_deadline():
    ft = FakeTime()
    pacer = Pacer(500_000, busy_wait_s=0.0001, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    pacer.done()
    assert pacer.wait() == 0
    assert ft.sleeps and abs(ft.sleeps[0] - 0.0004) < 1e-6
    assert start + 500_000 <= ft.now <= start + 500_100


def test_given_an_overrun_then_the_missed_ticks_run_back_to_back_and_are_counted():
    ft = FakeTime()
    pacer = Pacer(500_000, max_catchup_s=0.02, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    pacer.wait()
    ft.now += 1_600_000            # a tick that took 1.6 ms
    pacer.done()
    late = []
    for _ in range(4):
        assert pacer.wait() == 0
        late.append(pacer.lateness_ns)
        ft.now += 50_000
        pacer.done()
    assert pacer.overruns == 2                  # 1.1 ms and 0.65 ms late
    assert late[0] > late[1] > late[2] > 1000 > late[3]   # on time again at the 4th
    assert pacer.deadline_ns == start + 5 * 500_000


def test_given_a_stall_beyond_max_catchup_then_wait_returns_the_ticks_to_skip():
    ft = FakeTime()
    pacer = Pacer(500_000, max_catchup_s=0.005, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    pacer.wait()
    ft.now += 30_200_000           # a 30 ms stall
    pacer.done()
    n = pacer.wait()
    assert n == 59                 # the tick due at +0.5 ms is 29.7 ms late
    pacer.skip(n)
    assert pacer.deadline_ns == start + 60 * 500_000 <= ft.now < pacer.deadline_ns + 500_000
    assert pacer.stalls == 1 and pacer.skipped == 59


# --- configuration -------------------------------------------------------------------------------

def test_given_the_defaults_then_every_node_parameter_has_one_and_a_unit():
    assert set(PLANT_DEFAULTS) == {s.name for s in PLANT_PARAMS}
    assert all(s.description.endswith(']') for s in PLANT_PARAMS)
    assert PlantConfig.from_params({}).to_params() == PLANT_DEFAULTS


@pytest.mark.parametrize('name, value', [('watchdog_timeout_s', 0.0), ('camera_latency_s', -0.001),
                                         ('diagnostics_period_s', 0.0), ('busy_wait_s', 0.01),
                                         ('max_catchup_s', 'soon')])
def test_given_a_bad_node_parameter_then_the_error_names_it(name, value):
    with pytest.raises(ParameterError) as info:
        PlantConfig.from_params({name: value})
    assert str(info.value).startswith(name)


def test_given_config_plant_yaml_then_it_holds_exactly_the_node_defaults_and_no_rig_value():
    from pprobot_model.params import load_params_file
    from pprobot_model.rig import RIG_PARAMS

    values = load_params_file(ROOT / 'config' / 'plant.yaml', 'plant')
    assert values == PLANT_DEFAULTS
    assert not {s.name for s in RIG_PARAMS} & set(values)
