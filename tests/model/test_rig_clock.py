"""The plant side of the closed-loop core (pprobot_model.rig_clock), tick by tick.

Given / when / then: the RigClock against a bare Plant and against the offline experiment
(identical trajectories), the sensor schedule, the camera release queue and the torque watchdog.
The schedule is tests/model/test_schedule.py's, the plant's parameters test_plant_config.py's, the
wall-clock pacer tests/interfaces/test_realtime_pacers.py's.
"""
import math
import random
from pathlib import Path

import numpy as np
import pytest

from pprobot_model import MarkerRenderer, Plant, Rig
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_model.plant_config import PlantConfig
from pprobot_model.rig_clock import ACTIVE, TRIPPED, WAITING, FrameSlot, RigClock, Watchdog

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


