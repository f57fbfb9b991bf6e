"""pprobot_sim.plant_diagnostics: the plant's four statuses from a real RigClock and Pacer and a
stand-in for the node's counters (no DDS)."""
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticStatus

from pprobot_interfaces import RejectCounter
from pprobot_interfaces.realtime import LoopStats, Pacer
from pprobot_model import Rig
from pprobot_model.plant_config import PlantConfig
from pprobot_model.rig_clock import RigClock
from pprobot_sim.plant_diagnostics import plant_diagnostics, plant_diagnostics_job

NOMINAL = {'joint_states': 2000.0, 'ground_truth': 200.0, 'joint_states_absolute': 2000.0 / 30,
           'camera_image': 200.0, 'commands': 2000.0, 'real_time_factor': 1.0}


def node(waiting_for='', timeouts=0):
    clock = RigClock(Rig.default(), PlantConfig(), render=False)
    for _ in range(40):
        clock.begin_tick()
        clock.end_tick()
    counts = {'joint_states': 40, 'ground_truth': 4, 'joint_states_absolute': 2, 'camera_image': 4,
              'commands': 0}
    gate = SimpleNamespace(waiting_for=waiting_for, counts={'resends': 0, 'timeouts': timeouts,
                                                            'zero_torque_ticks': 0, 'stale_commands': 0,
                                                            'stale_pixels': 0})
    published = []
    return SimpleNamespace(clock=clock, pacer=Pacer(500_000), gate=gate, lockstep=bool(waiting_for),
                           config=PlantConfig(), counts=counts, rejects=RejectCounter(),
                           last_command_stamp_ns=-1,
                           diag_window=(0, 0.0, dict.fromkeys(counts, 0), 0),
                           pub_diag=SimpleNamespace(publish=published.append), published=published,
                           **{n: LoopStats(10) for n in ('tick_period', 'tick_compute', 'step_compute',
                                                         'lateness')})


def statuses(msg):
    return {s.name.split(': ')[1]: (s.level, {kv.key: kv.value for kv in s.values}, s.message)
            for s in msg.status}


def test_at_nominal_rates_the_loop_and_streams_are_ok_and_the_torque_waits_for_a_command():
    s = statuses(plant_diagnostics(node(), 10**18, NOMINAL, 20.0, {n: {'p50_s': 1e-6, 'p99_s': 2e-6,
                                                                      'max_s': 3e-6} for n in (
        'tick_period', 'tick_compute', 'step_compute', 'lateness')}))
    assert set(s) == {'loop', 'streams', 'torque', 'mechanics'}
    assert s['loop'][0] == DiagnosticStatus.OK and s['streams'][0] == DiagnosticStatus.OK
    assert s['loop'][1]['ticks'] == '40' and s['loop'][1]['lockstep_timeouts'] == '0'
    assert s['torque'][2].startswith('waiting for the first command')
    assert s['torque'][1]['last_command_stamp_ns'] == '-1'
    assert s['streams'][1]['camera_image_nominal_hz'] == '200'


def test_a_slow_stream_warns_and_a_lockstep_timeout_is_an_error_naming_the_input():
    summaries = {n: {'p50_s': 1e-6, 'p99_s': 2e-6, 'max_s': 3e-6} for n in (
        'tick_period', 'tick_compute', 'step_compute', 'lateness')}
    slow = dict(NOMINAL, camera_image=150.0)
    s = statuses(plant_diagnostics(node(), 10**18, slow, 20.0, summaries))
    assert s['streams'][0] == DiagnosticStatus.WARN and 'camera_image' in s['loop'][2]
    s = statuses(plant_diagnostics(node('motor_torques stamped 5 ns (tick 3)', timeouts=1), 10**18,
                                   NOMINAL, 20.0, summaries))
    assert s['loop'][0] == DiagnosticStatus.ERROR
    assert s['loop'][2] == 'lockstep: waiting for motor_torques stamped 5 ns (tick 3)'


def test_the_job_publishes_one_message_in_chunks_with_the_rates_of_the_window():
    n = node()
    job = plant_diagnostics_job(n, 10**18)
    steps = sum(1 for _ in job)
    assert steps >= 2 and len(n.published) == 1
    assert n.diag_window[2] == n.counts and n.diag_window[3] == 40
