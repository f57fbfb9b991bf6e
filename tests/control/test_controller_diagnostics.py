"""pprobot_control.controller_diagnostics: the two statuses of the controller, from a real core
and a stand-in for the node's counters (no DDS)."""
from pathlib import Path
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticStatus

from pprobot_control.controller_diagnostics import LEVELS, controller_diagnostics
from pprobot_control.inputs import INPUTS, InputStream
from pprobot_interfaces import MessageRejected
from pprobot_model.controller_core import ControllerCore, RUNNING, WAITING
from pprobot_model.experiment import core_config, load_experiment

ROOT = Path(__file__).resolve().parents[2]
OK, WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN
SUMMARY = {'p50_s': 1e-6, 'p99_s': 2e-6, 'p99_9_s': 3e-6, 'max_s': 4e-6}


def node(mode_ticks=0):
    core = ControllerCore(core_config(load_experiment(ROOT / 'config/experiments/paper.yaml')))
    streams = {n: InputStream(n, t, None, m, 0.0) for n, (t, m) in INPUTS.items()}
    streams['vision'].rejects.record(MessageRejected('non_finite', 'x'))
    return SimpleNamespace(core=core, streams=streams, period_ns=500_000, ticks=100,
                           published=90, loop_start_stamp_ns=7,
                           pacer=SimpleNamespace(skipped=2, overruns=3, overruns_long_tick=1),
                           lockstep=False, lockstep_inputs=None, refused_changes=1,
                           gain_check='not evaluated')


def statuses(n, rate_hz=2000.0, overruns=0):
    window = {'rate_hz': rate_hz, 'overruns': overruns, 'overruns_long_tick': 0, 'skipped': 0,
              'cpu_percent': 12.0}
    msg = controller_diagnostics(n, 10**18, window, {k: SUMMARY for k in ('period_dev', 'lateness', 'compute')})
    return {s.name.split(': ')[1]: (s.level, {kv.key: kv.value for kv in s.values}, s.message)
            for s in msg.status}


def test_a_waiting_controller_warns_and_reports_every_input_and_its_rejects():
    n = node()
    loop, control = (statuses(n)[k] for k in ('loop', 'control'))
    assert n.core.mode == WAITING and control[0] == WARN
    values = control[1]
    assert values['mode'] == WAITING and values['refused_parameter_changes'] == '1'
    assert {f'{name}_age_ms' for name in INPUTS} <= set(values)
    assert values['rejected_vision_non_finite'] == '1' and values['rejected_vision_total'] == '1'
    assert values['gain_check'] == 'not evaluated' and values['lockstep'] == 'false'
    assert loop[0] == OK and loop[1]['rate_hz'] == '2000' and loop[1]['period_dev_p99_us'] == '2'
    assert loop[1]['overruns_total'] == '3' and loop[1]['skipped_ticks_total'] == '2'
    assert loop[1]['overruns_long_tick_total'] == '1' and loop[1]['overruns_long_tick'] == '0'


def test_a_slow_or_overrunning_loop_warns():
    n = node()
    assert statuses(n, rate_hz=1900.0)['loop'][0] == WARN
    assert statuses(n, overruns=1)['loop'][0] == WARN
    assert LEVELS[RUNNING] == 'OK'
