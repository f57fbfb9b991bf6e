"""``/diagnostics`` messages: status names, levels and key/values formatted as the project does."""

from collections.abc import Iterable, Mapping

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .contract import NAMESPACE
from .stamps import write_stamp

__all__ = ['DIAGNOSTIC_LEVELS', 'diagnostic_name', 'format_value', 'make_diagnostic_status',
           'make_diagnostic_array']


DIAGNOSTIC_LEVELS = {
    'OK': DiagnosticStatus.OK,
    'WARN': DiagnosticStatus.WARN,
    'ERROR': DiagnosticStatus.ERROR,
    'STALE': DiagnosticStatus.STALE,
}
"""Level names accepted by :func:`make_diagnostic_status`, to the message's byte values."""


def diagnostic_name(node: str, part: str) -> str:
    """Status name of ``part`` of ``node``: ``diagnostic_name('plant', 'loop')`` is
    ``'pprobot/plant: loop'``."""
    return f'{NAMESPACE.strip("/")}/{node}: {part}'


def format_value(value) -> str:
    """A diagnostic value as a string: bools as true/false, floats with 6 significant digits."""
    if isinstance(value, (bool, np.bool_)):
        return 'true' if value else 'false'
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f'{float(value):.6g}'
    return str(value)


def _level_byte(level) -> bytes:
    if isinstance(level, str):
        try:
            return DIAGNOSTIC_LEVELS[level.upper()]
        except KeyError:
            raise ValueError(
                f'diagnostic level {level!r} not in {sorted(DIAGNOSTIC_LEVELS)}') from None
    if isinstance(level, (bytes, bytearray)) and len(level) == 1:
        level = level[0]
    if isinstance(level, int) and 0 <= level <= 3:
        return bytes((level,))
    raise ValueError(f'diagnostic level must be OK/WARN/ERROR/STALE or 0..3, got {level!r}')


def make_diagnostic_status(name: str, level, values: Mapping[str, object] | None = None,
                           message: str = '', hardware_id: str = 'pprobot'
                           ) -> DiagnosticStatus:
    """Build a ``diagnostic_msgs/DiagnosticStatus``.

    Parameters
    ----------
    name : str
        Status name, e.g. ``diagnostic_name('plant', 'loop')`` = ``'pprobot/plant: loop'``.
    level : {'OK', 'WARN', 'ERROR', 'STALE'} or int 0..3 or bytes
        Severity.
    values : mapping of str to object, optional
        Key/values, in the mapping's order; each value goes through :func:`format_value`.
    message : str
        Summary; defaults to the level name.
    hardware_id : str
        ``hardware_id`` field.

    Returns
    -------
    diagnostic_msgs.msg.DiagnosticStatus
    """
    level_byte = _level_byte(level)
    if not message:
        message = next(k for k, v in DIAGNOSTIC_LEVELS.items() if v == level_byte)
    return DiagnosticStatus(
        level=level_byte, name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=format_value(v)) for k, v in (values or {}).items()])


def make_diagnostic_array(stamp, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """``diagnostic_msgs/DiagnosticArray`` of ``statuses`` stamped ``stamp``."""
    msg = DiagnosticArray(status=list(statuses))
    write_stamp(msg.header.stamp, stamp)
    return msg
