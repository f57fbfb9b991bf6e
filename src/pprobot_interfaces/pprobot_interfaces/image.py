"""``sensor_msgs/Image`` (mono8) <-> numpy: validated zero-copy reading, building and refilling."""

from array import array

import numpy as np
from sensor_msgs.msg import Image

from .contract import CAMERA_FRAME, IMAGE_ENCODING, IMAGE_HEIGHT, IMAGE_WIDTH
from .rejects import MessageRejected
from .stamps import write_stamp

__all__ = ['image_to_array', 'array_to_image', 'make_image_buffer', 'fill_image']


def image_to_array(msg: Image, width: int = IMAGE_WIDTH,
                   height: int = IMAGE_HEIGHT) -> np.ndarray:
    """Pixels of a mono8 image as a read-only (height, width) uint8 view.

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        Received image.
    width, height : int
        Expected size, px.

    Returns
    -------
    np.ndarray, shape (height, width), uint8
        Zero-copy, read-only view of ``msg.data`` (row = y, column = x); copy it to modify it.
        While the view lives, ``msg.data`` cannot be resized.

    Raises
    ------
    MessageRejected
        ``'wrong_encoding'`` (not mono8), ``'wrong_size'`` (width or height),
        ``'wrong_step'`` (step != width: no row padding is accepted), ``'wrong_length'``
        (``len(data) != step * height``, e.g. truncated).
    """
    if msg.encoding != IMAGE_ENCODING:
        raise MessageRejected(
            'wrong_encoding', f'encoding {msg.encoding!r}, expected {IMAGE_ENCODING!r}')
    if msg.width != width or msg.height != height:
        raise MessageRejected(
            'wrong_size', f'image {msg.width}x{msg.height}, expected {width}x{height}')
    if msg.step != width:
        raise MessageRejected('wrong_step', f'step {msg.step}, expected {width}')
    data = msg.data
    if len(data) != width * height:
        raise MessageRejected(
            'wrong_length', f'{len(data)} data bytes, expected {width * height}')
    if isinstance(data, (array, bytes, bytearray, memoryview)):
        pixels = np.frombuffer(data, dtype=np.uint8)
    else:
        pixels = np.asarray(data, dtype=np.uint8)
    pixels = pixels.reshape(height, width)
    pixels.flags.writeable = False
    return pixels


def _check_image_array(arr: np.ndarray) -> None:
    if not isinstance(arr, np.ndarray) or arr.ndim != 2 or arr.dtype != np.uint8:
        raise ValueError(
            'image must be a 2-D uint8 ndarray (height, width), got '
            f'{getattr(arr, "dtype", type(arr).__name__)} {getattr(arr, "shape", "")}')


def array_to_image(arr: np.ndarray, stamp, frame_id: str = CAMERA_FRAME) -> Image:
    """Build a mono8 ``sensor_msgs/Image`` from pixels.

    Parameters
    ----------
    arr : np.ndarray, shape (height, width), uint8
        Pixels, row = y, column = x.
    stamp : int or Time
        ``header.stamp`` (the exposure time for the camera).
    frame_id : str
        ``header.frame_id``.

    Returns
    -------
    sensor_msgs.msg.Image
        mono8, ``is_bigendian = 0``, ``step = width``; ``data`` is a copy of ``arr``.

    Raises
    ------
    ValueError
        If ``arr`` is not a 2-D uint8 array.
    """
    _check_image_array(arr)
    height, width = arr.shape
    msg = Image(height=height, width=width, encoding=IMAGE_ENCODING, is_bigendian=0,
                step=width, data=array('B', arr.tobytes()))
    msg.header.frame_id = frame_id
    write_stamp(msg.header.stamp, stamp)
    return msg


def make_image_buffer(width: int = IMAGE_WIDTH, height: int = IMAGE_HEIGHT,
                      frame_id: str = CAMERA_FRAME) -> Image:
    """Preallocate a black mono8 image of ``width`` x ``height`` px for :func:`fill_image`."""
    msg = Image(height=height, width=width, encoding=IMAGE_ENCODING, is_bigendian=0,
                step=width, data=array('B', bytes(width * height)))
    msg.header.frame_id = frame_id
    return msg


def fill_image(msg: Image, arr: np.ndarray, stamp) -> Image:
    """Copy pixels into a preallocated image in place (the 200 Hz camera path).

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        From :func:`make_image_buffer` (or :func:`array_to_image`).
    arr : np.ndarray, shape (msg.height, msg.width), uint8
        Pixels.
    stamp : int or Time
        New ``header.stamp``.

    Returns
    -------
    sensor_msgs.msg.Image
        ``msg`` itself.

    Raises
    ------
    ValueError
        If ``arr`` is not uint8 of the message's shape.
    """
    _check_image_array(arr)
    if arr.shape != (msg.height, msg.width):
        raise ValueError(f'image shape {arr.shape}, buffer is {(msg.height, msg.width)}')
    if len(msg.data) != msg.height * msg.width:
        msg.data = array('B', arr.tobytes())
    else:
        np.frombuffer(msg.data, dtype=np.uint8).reshape(arr.shape)[...] = arr
    write_stamp(msg.header.stamp, stamp)
    return msg
