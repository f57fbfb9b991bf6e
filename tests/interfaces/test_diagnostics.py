"""/diagnostics helpers: names, levels, formatted values (pprobot_interfaces.diagnostics)."""
import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from pprobot_interfaces import (
    NS_PER_S, diagnostic_name, format_value, make_diagnostic_array, make_diagnostic_status, stamp_to_ns,
)

from wirelib import wire


# --- diagnostics ------------------------------------------------------------------------------

def test_diagnostic_name_follows_the_pprobot_pattern():
    assert diagnostic_name('plant', 'loop') == 'pprobot/plant: loop'


def test_diagnostic_status_formats_values_as_strings():
    status = make_diagnostic_status(
        diagnostic_name('controller', 'loop'), 'WARN',
        {'rate_hz': 1999.87654321, 'deadline_misses': 3, 'stale': True, 'mode': 'run',
         'jitter_us': np.float32(12.5), 'count': np.int64(7)},
        message='2 stale inputs')
    assert status.level == DiagnosticStatus.WARN
    assert status.name == 'pprobot/controller: loop'
    assert status.message == '2 stale inputs'
    assert [(kv.key, kv.value) for kv in status.values] == [
        ('rate_hz', '1999.88'), ('deadline_misses', '3'), ('stale', 'true'), ('mode', 'run'),
        ('jitter_us', '12.5'), ('count', '7')]
    wire(status)


@pytest.mark.parametrize('level, expected', [
    ('OK', DiagnosticStatus.OK), ('warn', DiagnosticStatus.WARN),
    ('ERROR', DiagnosticStatus.ERROR), (2, DiagnosticStatus.ERROR),
    (DiagnosticStatus.STALE, DiagnosticStatus.STALE),
])
def test_diagnostic_levels(level, expected):
    status = make_diagnostic_status('pprobot/plant: loop', level)
    assert status.level == expected
    assert status.message                       # defaults to the level name
    assert list(status.values) == []


@pytest.mark.parametrize('level', ['FATAL', 4, -1, b'\x00\x01', 1.0])
def test_unknown_diagnostic_level_is_refused(level):
    with pytest.raises(ValueError):
        make_diagnostic_status('pprobot/plant: loop', level)


def test_diagnostic_array_holds_the_statuses_and_the_stamp():
    statuses = [make_diagnostic_status(diagnostic_name(node, 'loop'), 'OK', {'rate_hz': 1.0})
                for node in ('plant', 'tracker')]
    msg = wire(make_diagnostic_array(5 * NS_PER_S, statuses))
    assert [s.name for s in msg.status] == ['pprobot/plant: loop', 'pprobot/tracker: loop']
    assert stamp_to_ns(msg.header.stamp) == 5 * NS_PER_S


def test_format_value_known_values():
    assert [format_value(v) for v in (False, 0, 1e-9, 123456789.0, math.nan, 'x')] == [
        'false', '0', '1e-09', '1.23457e+08', 'nan', 'x']
