"""pprobot_model.lockstep: the controller's half of a lockstep tick, whatever order samples come in.

The offline experiment offers every sample the moment the plant makes it; the lockstep
controller node offers them as DDS delivers them, late and out of order.  These tests replay one
offline run's samples into a fresh controller with random delays and orders and require the
same torques, bit for bit: that is what makes the lockstep graph and the offline experiment one
computation.
"""
from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from pprobot_model.controller_core import ControllerCore
from pprobot_model.experiment import core_config, load_experiment, run_experiment
from pprobot_model.lockstep import SIM_EPOCH_NS, LockstepInputs
from pprobot_model.reference import Reference, set_points
from pprobot_model.rig_clock import RigClock
from pprobot_model.schedule import ABSOLUTE, DELIVERY

ROOT = Path(__file__).resolve().parents[2]
T_NS = 500_000


@pytest.fixture(scope='module')
def setup():
    return load_experiment(ROOT / 'config' / 'experiments' / 'paper.yaml').replace(duration_s=1.0)


def _gate(setup):
    core = ControllerCore(core_config(setup))
    return LockstepInputs(core, core.config.schedule(), SIM_EPOCH_NS)


def _samples(setup, ticks, torques):
    """Every sample a lockstep plant, tracker and reference would send in a run driven by
    ``torques`` (the offline run's): ``(produced_at_tick, kind, args)``."""
    clock = RigClock(setup.rig, setup.plant, render=False)
    plant = clock.plant
    out = []
    for stamp, value in set_points(Reference(setup.reference), SIM_EPOCH_NS):
        if stamp >= SIM_EPOCH_NS + ticks * T_NS:
            break
        k = (stamp - SIM_EPOCH_NS) // T_NS
        out.append((max(0, k - 5), 'reference', (value, stamp)))
    for k in range(ticks):
        now = SIM_EPOCH_NS + k * T_NS
        flags = clock.begin_tick()
        out.append((k, 'joint_state', (plant.incremental_encoders(), now)))
        if flags & ABSOLUTE:
            out.append((k, 'absolute', (*plant.absolute_encoders(), now)))
        clock.feed(torques[k])
        clock.end_tick()
        frame = clock.pop_released()
        while frame is not None:
            out.append((k, 'vision', (frame.Xi_px, SIM_EPOCH_NS + frame.exposure_tick * T_NS)))
            clock.recycle(frame)
            frame = clock.pop_released()
    return out


def _offer(gate, kind, args):
    getattr(gate, 'offer_' + kind)(*args)


def test_given_the_offline_run_then_the_gate_in_the_experiment_answers_every_tick(setup):
    result = run_experiment(setup.replace(vision_noise_px=0.0))
    assert len(result.tau_nm) == 2000
    assert result.modes == {'waiting': 10, 'running': 1990, 'damping': 0, 'fault': 0}
    # waiting: the first vision sample is the exposure at tick 0, delivered 5 ms later
    assert all(tuple(t) == (0.0, 0.0, 0.0) for t in result.tau_nm[:10])
    assert any(abs(x) > 0 for x in result.tau_nm[10])


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_given_samples_late_and_out_of_order_then_the_same_torques_bit_for_bit(setup, seed):
    setup = setup.replace(vision_noise_px=0.0)
    ticks = 600
    offline = run_experiment(setup, duration_s=ticks * 0.0005)
    torques = [tuple(t) for t in offline.tau_nm]
    samples = _samples(setup, ticks, torques)
    rnd = random.Random(seed)
    # the encoder samples of tick k exist only once tick k - 1 is answered (the plant waits);
    # the tracker's answers and the set-points arrive 0-3 ticks after they are made, in random
    # order among whatever arrives together
    by_tick: dict[int, list] = {}
    later = []
    for made, kind, args in samples:
        if kind in ('joint_state', 'absolute'):
            by_tick.setdefault(made, []).append((kind, args))
        else:
            later.append((made + rnd.choice((0, 0, 0, 1, 3)), kind, args))
    gate = _gate(setup)
    got, t, offered = [], 0, -1
    while len(got) < ticks and t < 10 * ticks:
        batch = [(kind, args) for when, kind, args in later if when == t]
        k = len(got)
        if offered < k:
            batch += by_tick[k]
            offered = k
        rnd.shuffle(batch)
        for kind, args in batch:
            _offer(gate, kind, args)
        while gate.ready() and len(got) < ticks:
            got.append(gate.step()[1])
            if len(got) < ticks and rnd.random() < 0.5:     # the next encoder sample comes at once
                for kind, args in by_tick[len(got)]:
                    _offer(gate, kind, args)
                offered = len(got)
        t += 1
    # a tick waits for what it needs, so a late sample delays it but changes nothing
    assert got == torques
    assert gate.counters['late_references'] == 0 and gate.counters['abandoned_ticks'] == 0


def test_given_a_missing_input_then_missing_names_it_and_step_refuses(setup):
    gate = _gate(setup)
    assert gate.missing() == 'joint_states'
    theta = (1.0, 2.0, 3.0)
    gate.offer_joint_state(theta, SIM_EPOCH_NS)
    assert gate.missing() == 'joint_states_absolute of tick 0'     # tick 0 samples the absolute
    gate.offer_absolute(theta, (-1.0, -1.0, -1.0), SIM_EPOCH_NS)
    assert gate.missing() == 'reference_px'
    with pytest.raises(RuntimeError, match='reference_px'):
        gate.step()
    gate.offer_reference((64.0, 64.0), SIM_EPOCH_NS)
    assert gate.ready()
    k, tau = gate.step()
    assert k == 0 and tau == (0.0, 0.0, 0.0)          # still waiting for vision: zero, answered
    for k in range(1, 10):
        gate.offer_joint_state(theta, SIM_EPOCH_NS + k * T_NS)
        assert gate.step()[0] == k
    gate.offer_joint_state(theta, SIM_EPOCH_NS + 10 * T_NS)
    assert gate.missing() == 'end_effector_px of the exposure at tick 0'
    gate.offer_vision(None, SIM_EPOCH_NS)              # the tracker lost that frame
    assert gate.step()[0] == 10 and gate.counters['vision_lost'] == 1


def test_given_a_reference_after_its_instant_then_it_is_counted_late(setup):
    gate = _gate(setup)
    theta = (1.0, 2.0, 3.0)
    gate.offer_reference((64.0, 64.0), SIM_EPOCH_NS)
    for k in range(3):
        gate.offer_joint_state(theta, SIM_EPOCH_NS + k * T_NS)
        if k == 0:
            gate.offer_absolute(theta, (-1.0,) * 3, SIM_EPOCH_NS)
        gate.step()
    gate.offer_reference((70.0, 64.0), SIM_EPOCH_NS + T_NS)
    assert gate.counters['late_references'] == 1


def test_given_the_plant_went_on_without_a_tick_then_the_tick_is_abandoned(setup):
    gate = _gate(setup)
    theta = (1.0, 2.0, 3.0)
    gate.offer_reference((64.0, 64.0), SIM_EPOCH_NS)
    gate.offer_joint_state(theta, SIM_EPOCH_NS)          # tick 0 lacks its absolute sample
    gate.offer_joint_state(theta, SIM_EPOCH_NS + T_NS)   # the plant timed out and went on
    assert gate.ready()
    assert gate.next_tick == 1 and gate.counters['abandoned_ticks'] == 1


def test_given_abandoned_ticks_then_what_was_held_for_them_is_dropped(setup):
    gate = _gate(setup)
    schedule, theta = gate.schedule, (1.0, 2.0, 3.0)
    gate.offer_reference((64.0, 64.0), SIM_EPOCH_NS)
    dl = next(k for k in range(1, 100) if schedule.events(k) & DELIVERY)
    gate.offer_joint_state(theta, SIM_EPOCH_NS)                   # tick 0: no absolute sample
    gate.offer_vision((60.0, 70.0), SIM_EPOCH_NS)                 # for tick dl
    gate.offer_absolute(theta, (-1.0,) * 3, SIM_EPOCH_NS + T_NS)  # off-schedule, for tick 1
    gate.offer_joint_state(theta, SIM_EPOCH_NS + (dl + 1) * T_NS)  # the plant went on
    assert gate.ready() and gate.next_tick == dl + 1
    assert gate.counters['abandoned_ticks'] == dl + 1
    assert (gate._js.keys(), gate._abs, gate._vision) == ({dl + 1}, {}, {})


def test_given_a_batch_with_the_next_ticks_encoder_samples_first_then_no_tick_is_abandoned(setup):
    """The node takes every queued encoder sample, then every absolute one, then every pixel:
    when it fell behind a plant that did not wait, an absolute or delivery tick's sample comes
    after later ticks' encoder samples in one batch, and the tick must still be computed."""
    gate = _gate(setup)
    schedule = gate.schedule
    theta, alpha = (1.0, 2.0, 3.0), (-1.0,) * 3
    gate.offer_reference((64.0, 64.0), SIM_EPOCH_NS)

    def batch(ticks):
        for k in ticks:
            gate.offer_joint_state(theta, SIM_EPOCH_NS + k * T_NS)
        for k in ticks:
            if schedule.events(k) & ABSOLUTE:
                gate.offer_absolute(theta, alpha, SIM_EPOCH_NS + k * T_NS)
        for k in ticks:
            if schedule.events(k) & DELIVERY:
                gate.offer_vision((60.0, 70.0), SIM_EPOCH_NS + (k - schedule.delivery_ticks) * T_NS)
        computed = []
        while gate.ready():
            computed.append(gate.step()[0])
        return computed

    ab = next(k for k in range(1, 100) if schedule.events(k) & ABSOLUTE)
    dl = next(k for k in range(ab + 2, 200) if schedule.events(k) & DELIVERY)
    assert batch(range(ab - 1)) == list(range(ab - 1))
    assert batch(range(ab - 1, dl + 3)) == list(range(ab - 1, dl + 3))
    assert gate.counters['abandoned_ticks'] == 0 and gate.counters['ticks'] == dl + 3


def test_given_stamps_off_the_tick_grid_then_they_are_ignored_and_counted(setup):
    gate = _gate(setup)
    assert gate.offer_joint_state((0.0,) * 3, SIM_EPOCH_NS + 1) is None
    assert gate.offer_joint_state((0.0,) * 3, SIM_EPOCH_NS - T_NS) is None
    assert gate.counters['off_grid_stamps'] == 2 and gate.next_tick is None


def test_given_the_first_sample_then_the_tick_awaited_is_its_next_one_in_simulated_time(setup):
    gate = _gate(setup)
    assert gate.expected_ns() is None
    gate.offer_reference((64.0, 64.0), SIM_EPOCH_NS)
    gate.offer_joint_state((1.0, 2.0, 3.0), SIM_EPOCH_NS + 3 * T_NS)
    assert gate.expected_ns() == SIM_EPOCH_NS + 3 * T_NS


def test_given_a_square_wave_then_set_points_are_its_changes_from_any_start():
    setup = load_experiment(ROOT / 'config' / 'experiments' / 'paper.yaml')
    ref = Reference(setup.reference)
    points = []
    for stamp, value in set_points(ref, 0):
        if stamp > 5_000_000_000:
            break
        points.append((stamp, value))
    # x at 0.2 Hz, y at 0.4 Hz: a change every 1.25 s, values the reference holds in between
    assert [s for s, _ in points] == [int(1.25e9 * j) for j in range(5)]
    for stamp, value in points:
        assert value == ref.at(stamp / 1e9 + 0.1)
    later = next(iter(set_points(ref, 0, 1.3)))
    assert later == (1_300_000_000, ref.at(1.3))
    assert math.isclose(ref.next_change_s(1.3), 2.5)
