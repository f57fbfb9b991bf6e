"""PointStamped <-> pixels and metres (pprobot_interfaces.point)."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from hypothesis import given

from pprobot_interfaces import (
    CAMERA_FRAME, ROBOT_FRAME, fill_point, pixel_to_point, point_to_pixel, point_to_position, position_to_point,
    stamp_to_ns,
)

from wirelib import finite, rejected, stamps_ns, wire


# --- points -----------------------------------------------------------------------------------

@given(finite, finite, stamps_ns)
def test_pixel_round_trip(x, y, ns):
    msg = wire(pixel_to_point((x, y), ns))
    assert msg.header.frame_id == CAMERA_FRAME
    assert stamp_to_ns(msg.header.stamp) == ns
    assert msg.point.z == 0.0
    out = point_to_pixel(msg, frame_id=CAMERA_FRAME)
    assert out.shape == (2,)
    np.testing.assert_array_equal(out, [x, y])


@given(finite, finite, stamps_ns)
def test_position_round_trip(x, y, ns):
    msg = wire(position_to_point(np.array([x, y]), ns))
    assert msg.header.frame_id == ROBOT_FRAME
    np.testing.assert_array_equal(point_to_position(msg, frame_id=ROBOT_FRAME), [x, y])


def test_pixel_x_is_the_column_and_y_the_row():
    msg = pixel_to_point((70.0, 10.0), 1)
    assert (msg.point.x, msg.point.y) == (70.0, 10.0)


@pytest.mark.parametrize('convert', [point_to_pixel, point_to_position])
@pytest.mark.parametrize('xy', [(math.nan, 0.0), (0.0, math.inf), (-math.inf, math.nan)])
def test_non_finite_point_is_rejected(convert, xy):
    msg = PointStamped()
    msg.point.x, msg.point.y = xy
    with rejected('non_finite'):
        convert(msg)


def test_point_frame_is_checked_only_when_asked():
    msg = position_to_point((0.01, 0.02), 1)
    np.testing.assert_array_equal(point_to_pixel(msg), [0.01, 0.02])
    with rejected('wrong_frame'):
        point_to_pixel(msg, frame_id=CAMERA_FRAME)


def test_fill_point_refills_in_place_and_refuses_wrong_length():
    msg = pixel_to_point((1.0, 2.0), 1)
    assert fill_point(msg, [3, 4], 2) is msg
    assert (msg.point.x, msg.point.y, stamp_to_ns(msg.header.stamp)) == (3.0, 4.0, 2)
    with pytest.raises(ValueError):
        fill_point(msg, (1.0, 2.0, 3.0), 3)
