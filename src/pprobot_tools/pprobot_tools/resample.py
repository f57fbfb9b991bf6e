"""``pprobot export --resample HZ``: the per-topic tables of a bag as one wide table on a time grid.

The grid runs from the earliest to the latest ``stamp_ns`` of the tables, every ``1 / HZ`` s
(rounded to the nanosecond).  At each instant every topic contributes its latest message stamped
at or before it (a zero-order hold, as the controller sees its inputs; NaN before a topic's first
message), in columns ``<topic>_<column>`` (the topic relative to ``/pprobot``, ``/`` as ``_``:
``joint_states_theta1``, ``motor_torques_tau1``, ``camera_image_raw_x_px``) plus
``<topic>_stamp_ns``, the stamp of the message held, so its age is ``stamp_ns -
<topic>_stamp_ns``.  ``/diagnostics`` (one row per status and key, no single value per instant)
is left out.
"""
from __future__ import annotations

__all__ = ['topic_prefix', 'wide_table']


def topic_prefix(topic: str) -> str:
    """``joint_states`` for ``/pprobot/joint_states``, ``camera_image_raw`` for
    ``/pprobot/camera/image_raw``, ``diagnostics`` for ``/diagnostics``."""
    from pprobot_interfaces.contract import NAMESPACE

    prefix = NAMESPACE.rstrip('/') + '/'
    name = topic[len(prefix):] if topic.startswith(prefix) else topic.lstrip('/')
    return name.replace('/', '_')


def wide_table(tables: dict, rate_hz: float):
    """One ``pandas.DataFrame`` of ``tables`` (``{topic: table}`` of :func:`read_tables`)
    sampled at ``rate_hz`` [Hz] by zero-order hold on ``stamp_ns``.

    Raises
    ------
    ValueError
        If ``rate_hz`` is not > 0, or no table but ``/diagnostics`` has a row.
    """
    import numpy as np
    import pandas as pd

    if not rate_hz > 0:
        raise ValueError(f'--resample must be > 0 Hz, got {rate_hz}')
    kept = {t: df for t, df in tables.items() if t != '/diagnostics' and len(df)}
    if not kept:
        raise ValueError('--resample: no topic with messages to resample (diagnostics are left '
                         'out)')
    period_ns = max(1, int(round(1e9 / rate_hz)))
    start = min(int(df.stamp_ns.min()) for df in kept.values())
    stop = max(int(df.stamp_ns.max()) for df in kept.values())
    out = pd.DataFrame({'stamp_ns': np.arange(start, stop + 1, period_ns, dtype=np.int64)})
    for topic, df in kept.items():
        prefix = topic_prefix(topic)
        right = df.drop(columns=['receive_ns']).sort_values('stamp_ns', kind='stable')
        right = right.rename(columns={c: f'{prefix}_{c}' for c in right.columns})
        held = f'{prefix}_stamp_ns'
        right['stamp_ns'] = right[held]
        out = pd.merge_asof(out, right, on='stamp_ns', direction='backward')
        out[held] = out[held].astype('Int64')   # stays an integer, <NA> before the first
    return out
