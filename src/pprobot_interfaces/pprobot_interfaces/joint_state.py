"""``sensor_msgs/JointState`` <-> numpy: validated by-name reading, building and refilling.

:func:`joint_state_to_array` validates what comes from the wire and raises
:class:`~pprobot_interfaces.rejects.MessageRejected`; :func:`make_joint_state` and
:func:`fill_joint_state` build or refill a message (a wrong argument there is a programming
error: :class:`ValueError`).  rclpy copies a message into its C representation inside
``publish()``, so a message can be refilled as soon as ``publish()`` returns.  The raw CDR
reader of the 2 kHz streams is :class:`pprobot_interfaces.cdr.RawJointState`.
"""

import math
from array import array
from collections.abc import Sequence

import numpy as np
from sensor_msgs.msg import JointState

from .rejects import MessageRejected
from .stamps import write_stamp

__all__ = ['joint_state_to_array', 'make_joint_state', 'fill_joint_state']


_JOINT_FIELDS = ('position', 'velocity', 'effort')


def joint_state_to_array(msg: JointState, names: Sequence[str],
                         field: str = 'position') -> np.ndarray:
    """Values of ``field`` for the joints ``names``, picked by name.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        Received message; its joints may be in any order and may include other joints.
    names : sequence of str, length n
        Wanted joints, in the wanted order (e.g. ``ACTIVE_JOINTS``), unique.
    field : {'position', 'velocity', 'effort'}
        Field to read: rad, rad/s or N·m for the pprobot joints.

    Returns
    -------
    np.ndarray, shape (n,), float64
        A new array, ``out[k]`` = value of joint ``names[k]``.

    Raises
    ------
    MessageRejected
        ``'wrong_length'`` if ``len(msg.<field>) != len(msg.name)`` (an absent field is
        length 0), ``'duplicate_name'``, ``'missing_name'``, or ``'non_finite'`` if a picked
        value is NaN or inf (values of other joints are not checked).
    ValueError
        If ``field`` is not one of the three fields (a programming error).
    """
    if field not in _JOINT_FIELDS:
        raise ValueError(f'field must be one of {_JOINT_FIELDS}, not {field!r}')
    msg_names = msg.name
    values = getattr(msg, field)
    if len(values) != len(msg_names):
        raise MessageRejected(
            'wrong_length',
            f'JointState.{field} has {len(values)} values for {len(msg_names)} names')
    names = tuple(names)
    if tuple(msg_names) == names:
        picked = values
    else:
        index = {}
        for i, name in enumerate(msg_names):
            if name in index:
                raise MessageRejected('duplicate_name', f'joint {name!r} appears twice')
            index[name] = i
        missing = [name for name in names if name not in index]
        if missing:
            raise MessageRejected(
                'missing_name', f'joints {missing} not in JointState.name {list(msg_names)}')
        picked = [values[index[name]] for name in names]
    # math.isfinite on a few Python floats is several times cheaper than np.isfinite
    for value in picked:
        if not math.isfinite(value):
            bad = [name for name, v in zip(names, picked) if not math.isfinite(v)]
            raise MessageRejected('non_finite', f'JointState.{field} not finite for {bad}')
    return np.array(picked, dtype=np.float64)


def _as_float_array(values, n: int, field: str) -> array:
    """``array('d')`` copy of ``values`` (list, tuple, array or 1-D ndarray), length ``n``."""
    if isinstance(values, np.ndarray):
        if values.ndim != 1:
            raise ValueError(f'{field} must be 1-D, got shape {values.shape}')
        if values.dtype != np.float64:
            values = values.astype(np.float64)
        out = array('d', values.tobytes())
    else:
        out = array('d', values)
    if len(out) != n:
        raise ValueError(f'{field} has {len(out)} values for {n} joint names')
    return out


def make_joint_state(stamp, names: Sequence[str], position=None, velocity=None,
                     effort=None, frame_id: str = '') -> JointState:
    """Build a ``sensor_msgs/JointState``.

    Parameters
    ----------
    stamp : int or Time
        ``header.stamp`` (int ns, Time message or rclpy Time).
    names : sequence of str, length n
        Joint names (e.g. ``ACTIVE_JOINTS``).
    position, velocity, effort : sequence of float or ndarray, shape (n,), optional
        rad, rad/s, N·m. An omitted field is left empty, as sensor_msgs documents.
    frame_id : str
        ``header.frame_id``.

    Returns
    -------
    sensor_msgs.msg.JointState
        Usable as the preallocated message of :func:`fill_joint_state`.

    Raises
    ------
    ValueError
        If a field's length differs from ``len(names)``.
    """
    msg = JointState()
    msg.header.frame_id = frame_id
    msg.name = list(names)
    return fill_joint_state(msg, stamp, position, velocity, effort)


def fill_joint_state(msg: JointState, stamp, position=None, velocity=None,
                     effort=None) -> JointState:
    """Refill a preallocated JointState in place: stamp and the given fields.

    The fast path of the 2 kHz publishers: pass Python lists or tuples of floats (an ndarray
    also works, through one ``tobytes``); no numpy arithmetic is done. Fields not given keep
    their previous content. ``msg.name`` is not touched.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        Message to refill, typically from :func:`make_joint_state`.
    stamp : int or Time
        New ``header.stamp`` (int ns is the cheapest).
    position, velocity, effort : sequence of float, shape (len(msg.name),), optional
        rad, rad/s, N·m.

    Returns
    -------
    sensor_msgs.msg.JointState
        ``msg`` itself.

    Raises
    ------
    ValueError
        If a field's length differs from ``len(msg.name)``.
    """
    write_stamp(msg.header.stamp, stamp)
    n = len(msg.name)
    if position is not None:
        msg.position = _as_float_array(position, n, 'position')
    if velocity is not None:
        msg.velocity = _as_float_array(velocity, n, 'velocity')
    if effort is not None:
        msg.effort = _as_float_array(effort, n, 'effort')
    return msg
