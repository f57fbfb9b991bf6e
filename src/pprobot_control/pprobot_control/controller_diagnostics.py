"""The controller's ``/diagnostics``: the loop's timing and the control state.

``pprobot/controller: loop`` (rate, period deviation, lateness, compute time, overruns and how
many of them followed a tick longer than a period, skipped ticks, CPU) and
``pprobot/controller: control`` (mode, input ages, S conditioning, integral, torque, gains,
counters, rejected samples per stream, the Proposition 2 verdict).
"""
from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray

from pprobot_interfaces import CONTROLLER_NODE, diagnostic_name, make_diagnostic_array, \
    make_diagnostic_status
from pprobot_model.controller_core import DAMPING, FAULT, RUNNING, WAITING

from .inputs import INPUTS

__all__ = ['control_values', 'controller_diagnostics']

LEVELS = {RUNNING: 'OK', WAITING: 'WARN', DAMPING: 'WARN', FAULT: 'ERROR'}
MESSAGES = {RUNNING: 'running: eq. 44',
            WAITING: 'waiting for every input: publishing nothing',
            DAMPING: 'damping: vision stale, tau = -(S^T)^+ K_D Xdot, integral frozen',
            FAULT: 'fault: zero torque'}
_US = 1e6


def control_values(node, now_ns: int) -> dict[str, object]:
    """The control status's key/values of ``node`` (a ControllerNode): mode, ages [ms],
    transitions, counters, rejects."""
    core = node.core
    law = core.config.law
    values: dict[str, object] = {'mode': core.mode}
    for name in INPUTS:
        age = core.age_s(name, now_ns)
        values[f'{name}_age_ms'] = -1.0 if math.isnan(age) else age * 1e3
    values.update({
        'jacobian_conditioning': core.conditioning,
        'integral_x_px_s': core.pid.integral[0], 'integral_y_px_s': core.pid.integral[1],
        'tau1_nm': core.tau[0], 'tau2_nm': core.tau[1], 'tau3_nm': core.tau[2],
        'kp': list(law.kp), 'ki': list(law.ki), 'kd': list(law.kd),
        'refused_parameter_changes': node.refused_changes,
    })
    values.update((f'transitions_{k}', v) for k, v in core.transitions.items())
    values.update(core.counters)
    if core.singular_reason:
        values['singular_reason'] = core.singular_reason
    values['lockstep'] = node.lockstep
    if node.lockstep_inputs is not None:
        values['lockstep_waiting_for'] = node.lockstep_inputs.missing()
        values.update((f'lockstep_{k}', v) for k, v in node.lockstep_inputs.counters.items())
    for stream in node.streams.values():
        counts = stream.rejects.counts
        values[f'{stream.name}_taken'] = stream.taken
        values[f'rejected_{stream.name}_total'] = sum(counts.values())
        values.update((f'rejected_{stream.name}_{r}', n) for r, n in sorted(counts.items()))
    values['gain_check'] = node.gain_check
    return values


def controller_diagnostics(node, now_ns: int, window: dict, s: dict) -> DiagnosticArray:
    """The DiagnosticArray of ``node`` stamped ``now_ns`` [ns]: ``window`` holds the rate [Hz],
    overruns (of which ``overruns_long_tick`` followed a tick whose own work took longer than a
    period; the others woke up late), skipped ticks and CPU [%] since the last one, ``s`` the
    summaries [s] of ``period_dev``, ``lateness`` and ``compute``."""
    dev, late, comp = s['period_dev'], s['lateness'], s['compute']
    nominal_hz = 1e9 / node.period_ns
    slow = window['rate_hz'] < 0.99 * nominal_hz
    loop = make_diagnostic_status(
        diagnostic_name(CONTROLLER_NODE, 'loop'), 'WARN' if slow or window['overruns'] else 'OK', {
            'rate_hz': window['rate_hz'], 'nominal_rate_hz': nominal_hz,
            'period_dev_p50_us': dev['p50_s'] * _US, 'period_dev_p99_us': dev['p99_s'] * _US,
            'period_dev_p99_9_us': dev['p99_9_s'] * _US, 'period_dev_max_us': dev['max_s'] * _US,
            'lateness_p50_us': late['p50_s'] * _US, 'lateness_p99_us': late['p99_s'] * _US,
            'compute_p50_us': comp['p50_s'] * _US, 'compute_p99_us': comp['p99_s'] * _US,
            'compute_max_us': comp['max_s'] * _US,
            'overruns': window['overruns'], 'overruns_total': node.pacer.overruns,
            'overruns_long_tick': window['overruns_long_tick'],
            'overruns_long_tick_total': node.pacer.overruns_long_tick,
            'skipped_ticks': window['skipped'], 'skipped_ticks_total': node.pacer.skipped,
            'ticks_total': node.ticks, 'torques_published_total': node.published,
            'loop_start_stamp_ns': node.loop_start_stamp_ns,
            'cpu_percent': window['cpu_percent'],
        }, message=f'{window["rate_hz"]:.1f} Hz')
    mode = node.core.mode
    control = make_diagnostic_status(
        diagnostic_name(CONTROLLER_NODE, 'control'), LEVELS[mode],
        control_values(node, now_ns), message=MESSAGES[mode])
    return make_diagnostic_array(now_ns, (loop, control))
