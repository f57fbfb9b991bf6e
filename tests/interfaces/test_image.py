"""Image <-> numpy: round trips, zero-copy views and every rejection reason (pprobot_interfaces.image)."""
from array import array

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_interfaces import (
    CAMERA_FRAME, array_to_image, fill_image, image_to_array, make_image_buffer, stamp_to_ns,
)

from wirelib import rejected, stamps_ns, wire


# --- images -----------------------------------------------------------------------------------

def random_image(seed=0, shape=(128, 128)):
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


@given(st.integers(min_value=0, max_value=2**32 - 1), stamps_ns)
@settings(max_examples=20)
def test_image_round_trip(seed, ns):
    pixels = random_image(seed)
    msg = wire(array_to_image(pixels, ns, CAMERA_FRAME))
    assert (msg.encoding, msg.is_bigendian, msg.step) == ('mono8', 0, 128)
    assert msg.header.frame_id == CAMERA_FRAME
    assert stamp_to_ns(msg.header.stamp) == ns
    out = image_to_array(msg)
    assert out.shape == (128, 128) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, pixels)


def test_image_rows_are_y_and_columns_are_x():
    pixels = np.zeros((128, 128), dtype=np.uint8)
    pixels[10, 70] = 255                              # row 10 (y), column 70 (x)
    msg = array_to_image(pixels, 1)
    assert msg.data[10 * 128 + 70] == 255
    assert image_to_array(msg)[10, 70] == 255


def test_image_to_array_is_a_read_only_zero_copy_view():
    msg = wire(array_to_image(random_image(), 1))
    view = image_to_array(msg)
    assert not view.flags.writeable
    assert not view.flags.owndata
    msg.data[5] = 42
    assert view.flat[5] == 42


def test_image_of_another_size_is_accepted_when_asked():
    msg = array_to_image(random_image(shape=(4, 6)), 1)
    assert image_to_array(msg, width=6, height=4).shape == (4, 6)


@pytest.mark.parametrize('encoding', ['rgb8', 'mono16', '8UC1', ''])
def test_wrong_encoding_is_rejected(encoding):
    msg = array_to_image(random_image(), 1)
    msg.encoding = encoding
    with rejected('wrong_encoding'):
        image_to_array(msg)


@pytest.mark.parametrize('shape', [(64, 128), (128, 64), (129, 128)])
def test_wrong_size_is_rejected(shape):
    with rejected('wrong_size'):
        image_to_array(array_to_image(random_image(shape=shape), 1))


def test_wrong_step_is_rejected():
    msg = array_to_image(random_image(), 1)
    msg.step = 130
    msg.data = array('B', bytes(130 * 128))
    with rejected('wrong_step'):
        image_to_array(msg)


@pytest.mark.parametrize('length', [0, 128 * 128 - 1, 128 * 127, 128 * 128 + 1])
def test_truncated_or_oversized_data_is_rejected(length):
    msg = array_to_image(random_image(), 1)
    msg.data = array('B', bytes(length))
    with rejected('wrong_length'):
        image_to_array(msg)


@pytest.mark.parametrize('bad', [
    np.zeros((128, 128), dtype=np.float64), np.zeros((128, 128, 3), dtype=np.uint8),
    [[0, 1], [2, 3]],
], ids=['float', 'rgb', 'list'])
def test_array_to_image_refuses_non_mono8_arrays(bad):
    with pytest.raises(ValueError):
        array_to_image(bad, 1)


def test_array_to_image_copies_non_contiguous_arrays_in_row_order():
    pixels = random_image(shape=(128, 256))[:, ::2]
    np.testing.assert_array_equal(image_to_array(array_to_image(pixels, 1)), pixels)


def test_preallocated_image_is_refilled_in_place():
    msg = make_image_buffer()
    data = msg.data
    assert (msg.width, msg.height, msg.step, msg.encoding) == (128, 128, 128, 'mono8')
    assert msg.header.frame_id == CAMERA_FRAME
    for seed in range(3):
        pixels = random_image(seed)
        assert fill_image(msg, pixels, seed + 1) is msg
        assert msg.data is data
        received = wire(msg)
        np.testing.assert_array_equal(image_to_array(received), pixels)
        assert stamp_to_ns(received.header.stamp) == seed + 1
    data.append(0)                          # no buffer export left behind by fill_image
    assert len(msg.data) == 128 * 128 + 1


def test_fill_image_refuses_a_shape_or_dtype_mismatch():
    msg = make_image_buffer()
    with pytest.raises(ValueError):
        fill_image(msg, random_image(shape=(64, 64)), 1)
    with pytest.raises(ValueError):
        fill_image(msg, random_image().astype(np.int16), 1)
