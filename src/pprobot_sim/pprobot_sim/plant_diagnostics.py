"""The plant's ``/diagnostics``: four statuses built from the node's counters and statistics.

``pprobot/plant: loop`` (rates, tick timing, overruns, lockstep state and real-time factor),
``streams`` (each stream's rate against its nominal one), ``torque`` (the watchdog, the command
in force, rejected commands) and ``mechanics`` (mechanical stops, torque saturation).
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray

from pprobot_interfaces import PLANT_NODE, diagnostic_name, make_diagnostic_array, \
    make_diagnostic_status
from pprobot_model.rig_clock import ACTIVE, TRIPPED

__all__ = ['plant_diagnostics', 'plant_diagnostics_job']

_US = 1e6


def plant_diagnostics(node, stamp_ns: int, rates: dict, cpu_percent: float,
                      summaries: dict) -> DiagnosticArray:
    """The DiagnosticArray of ``node`` (a PlantNode) stamped ``stamp_ns`` [ns].

    ``rates`` [Hz] per counted stream plus ``real_time_factor``; ``summaries`` the
    :meth:`~pprobot_interfaces.realtime.stats.LoopStats.summary` of ``tick_period``,
    ``tick_compute``, ``step_compute`` and ``lateness`` [s].
    """
    clock, pacer, schedule = node.clock, node.pacer, node.clock.schedule
    waiting_for, lockstep_counts = node.gate.waiting_for, node.gate.counts
    nominal = {
        'joint_states': 1.0 / schedule.period_s,
        'ground_truth': 1.0 / (schedule.truth_every * schedule.period_s),
        'joint_states_absolute': 1.0 / (schedule.absolute_every * schedule.period_s),
        'camera_image': 1.0 / (schedule.vision_every * schedule.period_s),
    }
    tp, tc, sc, la = (summaries[n] for n in ('tick_period', 'tick_compute', 'step_compute',
                                             'lateness'))
    slow = [n for n, hz in nominal.items() if rates[n] < 0.99 * hz]
    level = 'ERROR' if waiting_for and lockstep_counts['timeouts'] else \
        'WARN' if slow or pacer.stalls or waiting_for else 'OK'
    loop = make_diagnostic_status(
        diagnostic_name(PLANT_NODE, 'loop'), level, {
            'tick_rate_hz': rates['joint_states'],
            'tick_period_p50_us': tp['p50_s'] * _US, 'tick_period_p99_us': tp['p99_s'] * _US,
            'tick_period_max_us': tp['max_s'] * _US,
            'lateness_p50_us': la['p50_s'] * _US, 'lateness_p99_us': la['p99_s'] * _US,
            'tick_compute_p50_us': tc['p50_s'] * _US, 'tick_compute_p99_us': tc['p99_s'] * _US,
            'step_compute_p50_us': sc['p50_s'] * _US, 'step_compute_p99_us': sc['p99_s'] * _US,
            'overruns': pacer.overruns, 'stalls': pacer.stalls,
            'skipped_ticks': pacer.skipped, 'cpu_percent': cpu_percent,
            'ticks': clock.k, 'sim_time_s': clock.t_s, 'lockstep': node.lockstep,
            'real_time_factor': rates['real_time_factor'],
            'lockstep_waiting_for': waiting_for,
            **{f'lockstep_{n}': v for n, v in lockstep_counts.items()},
        }, message=(f'lockstep: waiting for {waiting_for}' if waiting_for else
                    f'below nominal rate: {", ".join(slow)}' if slow else
                    f'{rates["joint_states"]:.1f} Hz' + (
                        f' simulated, real-time factor {rates["real_time_factor"]:.2f}'
                        if node.lockstep else '')))
    streams = make_diagnostic_status(
        diagnostic_name(PLANT_NODE, 'streams'), 'WARN' if slow else 'OK', {
            **{f'{n}_hz': rates[n] for n in nominal},
            **{f'{n}_nominal_hz': hz for n, hz in nominal.items()},
            'camera_frames_skipped': clock.frames_skipped,
            'camera_latency_ticks': schedule.latency_ticks,
        })
    wd = clock.watchdog
    torque = make_diagnostic_status(
        diagnostic_name(PLANT_NODE, 'torque'), 'WARN' if wd.state == TRIPPED else 'OK', {
            'watchdog': wd.state, 'watchdog_trips': wd.trips, 'brake': clock.braked,
            'watchdog_timeout_s': node.config.watchdog_timeout_s,
            'command_age_s': (-1.0 if wd.last_feed_tick is None
                              else (clock.k - wd.last_feed_tick) * schedule.period_s),
            'commands_hz': rates['commands'], 'commands_total': node.counts['commands'],
            'last_command_stamp_ns': node.last_command_stamp_ns,
            'tau1_nm': clock.tau[0], 'tau2_nm': clock.tau[1], 'tau3_nm': clock.tau[2],
            **node.rejects.as_diagnostic_values('rejected'),
        }, message={ACTIVE: 'holding the last valid command',
                    TRIPPED: 'watchdog: no valid command, zero torque'}.get(
                        wd.state, 'waiting for the first command: brake engaged' if clock.braked
                        else 'waiting for the first command: zero torque'))
    plant = clock.plant
    info = clock.last_step
    mechanics = make_diagnostic_status(
        diagnostic_name(PLANT_NODE, 'mechanics'),
        'WARN' if info is not None and info.at_stop else 'OK', {
            'at_stop': bool(info is not None and info.at_stop),
            'stop_count': plant.stop_count, 'saturation_count': plant.saturation_count,
        })
    return make_diagnostic_array(stamp_ns, (loop, streams, torque, mechanics))


def plant_diagnostics_job(node, stamp_ns: int):
    """Generator publishing one /diagnostics message of ``node`` (a PlantNode) stamped
    ``stamp_ns`` [ns]; each step fits in a tick's slack.  Rates are per second of the node's
    time (simulated time in lockstep) since the previous message."""
    now_ns, cpu_s = time.monotonic_ns(), time.process_time()
    counts = dict(node.counts)
    then_ns, then_cpu_s, then_counts, then_k = node.diag_window
    k = node.clock.k
    node.diag_window = (now_ns, cpu_s, counts, k)
    wall_s = max((now_ns - then_ns) * 1e-9, 1e-9)
    sim_s = (k - then_k) * node.clock.schedule.period_s
    elapsed_s = max(sim_s, 1e-9) if node.lockstep else wall_s
    rates = {name: (counts[name] - then_counts[name]) / elapsed_s for name in counts}
    rates['real_time_factor'] = sim_s / wall_s
    cpu_percent = 100.0 * (cpu_s - then_cpu_s) / wall_s
    summaries = {}
    for name in ('tick_period', 'tick_compute', 'step_compute', 'lateness'):
        summaries[name] = getattr(node, name).summary()
        yield
    msg = plant_diagnostics(node, stamp_ns, rates, cpu_percent, summaries)
    yield
    node.pub_diag.publish(msg)
