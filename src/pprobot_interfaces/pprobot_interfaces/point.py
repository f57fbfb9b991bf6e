"""``geometry_msgs/PointStamped`` <-> numpy: image positions [px] in the camera frame and
positions [m] in the robot frame.  The raw CDR reader is :func:`pprobot_interfaces.cdr.read_point_stamped`.
"""

import math

import numpy as np
from geometry_msgs.msg import PointStamped

from .contract import CAMERA_FRAME, ROBOT_FRAME
from .rejects import MessageRejected
from .stamps import write_stamp

__all__ = ['point_to_pixel', 'pixel_to_point', 'point_to_position', 'position_to_point',
           'fill_point']


def _point_xy(msg: PointStamped, frame_id: str | None, unit: str) -> np.ndarray:
    x, y = msg.point.x, msg.point.y
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MessageRejected('non_finite', f'point ({x}, {y}) {unit} is not finite')
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise MessageRejected(
            'wrong_frame', f'frame_id {msg.header.frame_id!r}, expected {frame_id!r}')
    return np.array((x, y))


def point_to_pixel(msg: PointStamped, frame_id: str | None = None) -> np.ndarray:
    """Image position of a ``PointStamped`` in pixels.

    Parameters
    ----------
    msg : geometry_msgs.msg.PointStamped
        ``end_effector_px`` or ``reference_px``; ``point.z`` is ignored.
    frame_id : str, optional
        When given (e.g. ``CAMERA_FRAME``), ``header.frame_id`` must equal it.

    Returns
    -------
    np.ndarray, shape (2,), float64
        ``Xi = (x, y)`` px, x = column, y = row.

    Raises
    ------
    MessageRejected
        ``'non_finite'``, or ``'wrong_frame'`` when ``frame_id`` is given and differs.
    """
    return _point_xy(msg, frame_id, 'px')


def point_to_position(msg: PointStamped, frame_id: str | None = None) -> np.ndarray:
    """End-effector position of a ``ground_truth`` ``PointStamped`` in metres.

    Parameters
    ----------
    msg : geometry_msgs.msg.PointStamped
        ``ground_truth``; ``point.z`` is ignored.
    frame_id : str, optional
        When given (e.g. ``ROBOT_FRAME``), ``header.frame_id`` must equal it.

    Returns
    -------
    np.ndarray, shape (2,), float64
        ``X = (x, y)`` m in the robot frame.

    Raises
    ------
    MessageRejected
        ``'non_finite'``, or ``'wrong_frame'`` when ``frame_id`` is given and differs.
    """
    return _point_xy(msg, frame_id, 'm')


def fill_point(msg: PointStamped, xy, stamp) -> PointStamped:
    """Refill a PointStamped in place: ``point = (xy[0], xy[1], 0)`` and the stamp.

    Parameters
    ----------
    msg : geometry_msgs.msg.PointStamped
        Message to refill.
    xy : sequence of 2 floats or ndarray, shape (2,)
        px or m, as the topic says.
    stamp : int or Time
        New ``header.stamp``.

    Returns
    -------
    geometry_msgs.msg.PointStamped
        ``msg`` itself.
    """
    x, y = xy
    point = msg.point
    point.x = float(x)
    point.y = float(y)
    point.z = 0.0
    write_stamp(msg.header.stamp, stamp)
    return msg


def pixel_to_point(Xi, stamp, frame_id: str = CAMERA_FRAME) -> PointStamped:
    """``PointStamped`` of the image position ``Xi`` = (column, row), px, z = 0."""
    msg = PointStamped()
    msg.header.frame_id = frame_id
    return fill_point(msg, Xi, stamp)


def position_to_point(X, stamp, frame_id: str = ROBOT_FRAME) -> PointStamped:
    """``PointStamped`` of the end-effector position ``X`` = (x, y), m, robot frame, z = 0."""
    msg = PointStamped()
    msg.header.frame_id = frame_id
    return fill_point(msg, X, stamp)
