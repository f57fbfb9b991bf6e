"""The raw-CDR module (pprobot_interfaces.cdr): every reader against rclpy's serializer, both byte
orders, the fallback for another encapsulation, the fast paths, and the templates' bytes (rclpy's
trailing padding included)."""
import math
import random
import struct

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from pprobot_interfaces import (ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, ROBOT_FRAME, MessageRejected,
                                check_stamp, joint_state_to_array, make_joint_state, ns_to_stamp,
                                pixel_to_point, point_to_pixel, stamp_to_ns)
from pprobot_interfaces.cdr import (RawImage, RawJointState, RawTemplate, header_stamp_ns,
                                    joint_state_template, point_template, read_image,
                                    read_point_stamped)

names = st.lists(st.text(st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=9),
                 min_size=0, max_size=7, unique=True)
floats = st.floats(allow_nan=True, allow_infinity=True)
frames = st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=17)


def big_endian_joint_state(msg: JointState) -> bytes:
    """``msg`` serialized as big-endian XCDR1 (what a big-endian host's rclpy would send)."""
    out = bytearray(b'\x00\x00\x00\x00')

    def align(n):
        out.extend(b'\x00' * (-(len(out) - 4) % n))

    def string(s):
        align(4)
        b = s.encode() + b'\x00'
        out.extend(struct.pack('>I', len(b)) + b)

    out.extend(struct.pack('>iI', msg.header.stamp.sec, msg.header.stamp.nanosec))
    string(msg.header.frame_id)
    align(4)
    out.extend(struct.pack('>I', len(msg.name)))
    for name in msg.name:
        string(name)
    for field in ('position', 'velocity', 'effort'):
        values = list(getattr(msg, field))
        align(4)
        out.extend(struct.pack('>I', len(values)))
        if values:
            align(8)
            out.extend(struct.pack(f'>{len(values)}d', *values))
    return bytes(out)


def other_encapsulation(raw: bytes) -> bytes:
    """The same body under encapsulation 0x0003 (PL_CDR_LE): not XCDR1, rclpy still reads it."""
    return b'\x00\x03' + bytes(raw[2:])


def assert_same(parsed, msg):
    assert (parsed.header.stamp.sec, parsed.header.stamp.nanosec) == \
        (msg.header.stamp.sec, msg.header.stamp.nanosec)
    assert list(parsed.name) == list(msg.name)
    for field in ('position', 'velocity', 'effort'):
        np.testing.assert_array_equal(np.array(getattr(parsed, field)), np.array(getattr(msg, field)))


# --- header stamp ---------------------------------------------------------------------------------

def test_header_stamp_is_read_in_both_byte_orders_and_refused_when_out_of_range():
    msg = make_joint_state(1_797_000_000_123_456_789, ACTIVE_JOINTS, position=(1.0, 2.0, 3.0))
    assert header_stamp_ns(serialize_message(msg)) == 1_797_000_000_123_456_789
    assert header_stamp_ns(big_endian_joint_state(msg)) == 1_797_000_000_123_456_789
    point = pixel_to_point((1.0, 2.0), 42, CAMERA_FRAME)
    assert header_stamp_ns(serialize_message(point)) == 42
    assert header_stamp_ns(b'\x00\x01\x00\x00\x01') is None                    # too short
    assert header_stamp_ns(b'\x00\x01\x00\x00' + struct.pack('<iI', 1, 10**9)) is None
    assert header_stamp_ns(b'\x00\x01\x00\x00' + struct.pack('<iI', -1, 0)) is None
    assert header_stamp_ns(other_encapsulation(serialize_message(msg))) is None


# --- JointState -----------------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(frame=frames, joint_names=names, data=st.data(), sec=st.integers(0, 2**31 - 1),
       nanosec=st.integers(0, 10**9 - 1))
def test_raw_joint_state_reads_what_rclpy_serializes_in_both_byte_orders(frame, joint_names, data,
                                                                        sec, nanosec):
    n = len(joint_names)
    msg = JointState(name=joint_names)
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    for field in ('position', 'velocity', 'effort'):
        k = data.draw(st.sampled_from([0, n, n + 1]))
        setattr(msg, field, data.draw(st.lists(floats, min_size=k, max_size=k)))
    raw = serialize_message(msg)
    assert_same(RawJointState.parse(raw), msg)
    assert_same(RawJointState.parse(big_endian_joint_state(msg)), msg)
    assert_same(RawJointState.parse(other_encapsulation(raw)), msg)       # deserialize_message


def test_raw_joint_state_gives_the_contract_its_rejections():
    msg = make_joint_state(5, ('theta2', 'theta1', 'x', 'theta3'), position=(2.0, 1.0, 9.0, 3.0))
    parsed = RawJointState.parse(serialize_message(msg))
    assert joint_state_to_array(parsed, ACTIVE_JOINTS).tolist() == [1.0, 2.0, 3.0]
    assert check_stamp(parsed.header.stamp) == 5
    msg.position = [1.0, 2.0]
    with pytest.raises(MessageRejected, match='^wrong_length'):
        joint_state_to_array(RawJointState.parse(serialize_message(msg)), ACTIVE_JOINTS)
    with pytest.raises(MessageRejected, match='^wrong_length'):
        RawJointState.parse(serialize_message(msg)[:40])                       # truncated
    with pytest.raises(MessageRejected, match='^wrong_length: undecodable'):
        RawJointState.parse(b'\x00\x07' + serialize_message(msg)[2:40])        # nothing reads it
    raw = bytearray(serialize_message(msg))              # a count of 10^6 positions, 2 sent
    at = raw.index(struct.pack('<2d', 1.0, 2.0))
    count_at = at - 4 if raw[at - 4:at] == struct.pack('<I', 2) else at - 8
    raw[count_at:count_at + 4] = struct.pack('<I', 10**6)
    with pytest.raises(MessageRejected, match='^wrong_length'):
        RawJointState.parse(bytes(raw))


@pytest.mark.parametrize('encode', [serialize_message, big_endian_joint_state],
                         ids=['little_endian', 'big_endian'])
def test_raw_joint_state_fast_path_reads_and_rejects_like_the_full_parse(encode):
    reader = RawJointState(ACTIVE_JOINTS)
    rng = np.random.default_rng(0)
    for k in range(50):
        theta = tuple(rng.normal(0.0, 2.0, 3))
        raw = encode(make_joint_state(10**18 + k, ACTIVE_JOINTS, position=theta))
        assert reader.read(raw) == (list(theta), 10**18 + k)
    assert reader.fast == 49 and reader.slow == 1
    for position, stamp, reason in (((math.nan, 0.0, 0.0), 7, 'non_finite'),
                                    ((0.0, math.inf, 0.0), 7, 'non_finite'),
                                    ((0.0, 0.0, 0.0), 0, 'bad_stamp')):
        with pytest.raises(MessageRejected) as info:
            reader.read(encode(make_joint_state(stamp, ACTIVE_JOINTS, position=position)))
        assert info.value.reason == reason
    other = make_joint_state(9, ('theta3', 'theta2', 'theta1'), position=(3.0, 2.0, 1.0))
    assert reader.read(encode(other)) == ([1.0, 2.0, 3.0], 9)
    assert reader.read(other_encapsulation(serialize_message(other))) == ([1.0, 2.0, 3.0], 9)


def test_raw_joint_state_reads_efforts_as_the_contract_does_whatever_the_other_fields():
    rnd = random.Random(7)
    reader = RawJointState(ACTIVE_JOINTS, 'effort', check_stamps=False)
    for _ in range(600):
        names_, effort = list(ACTIVE_JOINTS), [rnd.uniform(-2.0, 2.0) for _ in range(3)]
        kind = rnd.randrange(7)
        if kind == 1:
            names_ = ['theta2', 'theta1', 'theta3']
        elif kind == 2:
            effort = effort[:2]
        elif kind == 3:
            names_, effort = names_ + ['alpha1'], effort + [0.5]
        elif kind == 4:
            names_ = ['theta1', 'theta1', 'theta3']
        elif kind == 5:
            effort[rnd.randrange(3)] = rnd.choice([math.nan, math.inf])
        msg = JointState(name=names_, effort=effort)
        if kind != 6:               # 6: the controller's layout (efforts only, no frame)
            msg.position = [rnd.random() for _ in range(rnd.choice([0, 1, 3, 5]))]
            msg.velocity = [rnd.random() for _ in range(rnd.choice([0, 2, 3]))]
            msg.header.frame_id = 'f' * rnd.randrange(10)
        msg.header.stamp = ns_to_stamp(rnd.randrange(2**31 * 10**9))
        try:
            expected = (joint_state_to_array(msg, ACTIVE_JOINTS, 'effort').tolist(),
                        stamp_to_ns(msg.header.stamp))
        except MessageRejected as exc:
            expected = exc.reason
        try:
            got = reader.read(serialize_message(msg))
        except MessageRejected as exc:
            got = exc.reason
        assert got == expected
    assert reader.fast > 20
    torques = RawJointState(ACTIVE_JOINTS, 'effort', check_stamps=False)   # one publisher's stream
    for k in range(20):
        assert torques.read(serialize_message(make_joint_state(k + 1, ACTIVE_JOINTS, effort=(k, 0, 1)))) \
            == ([k, 0.0, 1.0], k + 1)
    assert (torques.fast, torques.slow) == (19, 1)
    # the torque reader takes any stamp, zero too (the plant's watchdog judges a command)
    assert reader.read(serialize_message(make_joint_state(0, ACTIVE_JOINTS, effort=(1.0, 2.0, 3.0)))) \
        == ([1.0, 2.0, 3.0], 0)


def test_raw_joint_state_refuses_an_unknown_field():
    with pytest.raises(ValueError):
        RawJointState(ACTIVE_JOINTS, 'torque')


# --- PointStamped ---------------------------------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(frame=frames, x=floats, y=floats, z=floats, sec=st.integers(0, 2**31 - 1))
def test_read_point_stamped_reads_what_rclpy_serializes(frame, x, y, z, sec):
    msg = PointStamped()
    msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec = frame, sec, 123
    msg.point.x, msg.point.y, msg.point.z = x, y, z
    raw = serialize_message(msg)
    for m in (read_point_stamped(raw), read_point_stamped(other_encapsulation(raw))):
        assert m.header.frame_id == frame
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (sec, 123)
        np.testing.assert_array_equal([m.point.x, m.point.y, m.point.z], [x, y, z])


def test_read_point_stamped_gives_the_contract_its_rejections():
    good = pixel_to_point((12.5, 7.0), 42, CAMERA_FRAME)
    assert point_to_pixel(read_point_stamped(serialize_message(good)), CAMERA_FRAME).tolist() == [12.5, 7.0]
    for msg, reason in ((pixel_to_point((math.nan, 7.0), 42, CAMERA_FRAME), 'non_finite'),
                        (pixel_to_point((1.0, 7.0), 42, 'elsewhere'), 'wrong_frame')):
        with pytest.raises(MessageRejected) as info:
            point_to_pixel(read_point_stamped(serialize_message(msg)), CAMERA_FRAME)
        assert info.value.reason == reason
    with pytest.raises(MessageRejected, match='^wrong_length'):
        read_point_stamped(serialize_message(good)[:30])


# --- templates --------------------------------------------------------------------------------------

def _padding_free(raw: bytes) -> bytes:
    """A serialized JointState with every alignment byte zeroed: rclpy's serializer leaves them
    as whatever its buffer held (seen to differ between calls)."""
    out = bytearray(raw)
    pos = 12

    def align(n):
        nonlocal pos
        pad = -(pos - 4) % n
        out[pos:pos + pad] = bytes(pad)
        pos += pad

    pos += 4 + struct.unpack_from('<I', raw, pos)[0]            # frame_id
    align(4)
    count = struct.unpack_from('<I', raw, pos)[0]
    pos += 4
    for _ in range(count):
        align(4)
        pos += 4 + struct.unpack_from('<I', raw, pos)[0]
    for _ in range(3):
        align(4)
        n = struct.unpack_from('<I', raw, pos)[0]
        pos += 4
        if n:
            align(8)
            pos += 8 * n
    out[pos:] = bytes(len(out) - pos)                           # trailing padding
    return bytes(out)


@pytest.mark.parametrize('names_, field', [(ACTIVE_JOINTS, 'effort'), (ACTIVE_JOINTS, 'position'),
                                           (ALL_JOINTS, 'position'), (('a', 'bb', 'ccc'), 'velocity')])
def test_joint_state_templates_are_the_bytes_rclpy_would_send_padding_included(names_, field):
    raw = joint_state_template(names_, field)
    rng = np.random.default_rng(1)
    for stamp in (1, 1_797_000_000_123_456_789):
        values = tuple(rng.normal(size=len(names_)))
        expected = serialize_message(make_joint_state(stamp, names_, **{field: values}))
        got = raw.fill(stamp, values)
        assert len(got) == len(expected) and len(got) % 4 == 0            # trailing padding
        msg = deserialize_message(got, JointState)
        assert _padding_free(got) == _padding_free(expected)
        assert tuple(getattr(msg, field)) == values and tuple(msg.name) == tuple(names_)
        assert stamp_to_ns(msg.header.stamp) == stamp
        assert RawJointState(names_, field).read(got) == (list(values), stamp)


def test_the_point_template_is_ground_truth_in_the_robot_frame():
    truth = point_template()
    raw = truth.fill(5_000_000_001, (0.01, -0.02, 0.0))
    point = deserialize_message(raw, PointStamped)
    assert (point.point.x, point.point.y, point.point.z) == (0.01, -0.02, 0.0)
    assert point.header.frame_id == ROBOT_FRAME and stamp_to_ns(point.header.stamp) == 5_000_000_001
    assert len(raw) == len(serialize_message(point)) and len(raw) % 4 == 0
    m = read_point_stamped(raw)
    assert (m.point.x, m.point.y) == (0.01, -0.02) and header_stamp_ns(raw) == 5_000_000_001


def _image_padding_free(raw: bytes) -> bytes:
    """A serialized little-endian Image with its alignment bytes zeroed (see :func:`_padding_free`)."""
    out = bytearray(raw)
    pos = 12 + 4 + struct.unpack_from('<I', raw, 12)[0]         # frame_id
    pad = -(pos - 4) % 4
    out[pos:pos + pad] = bytes(pad)
    pos += pad + 8                                              # height, width
    pos += 4 + struct.unpack_from('<I', raw, pos)[0] + 1        # encoding, is_bigendian
    pad = -(pos - 4) % 4
    out[pos:pos + pad] = bytes(pad)
    end = pos + pad + 4 + 4 + struct.unpack_from('<I', raw, pos + pad + 4)[0]   # step, data
    out[end:] = bytes(len(out) - end)
    return bytes(out)


@pytest.mark.parametrize('width, height', [(128, 128), (5, 3), (1, 1)])
def test_the_raw_image_is_the_bytes_rclpy_sends_for_the_same_image(width, height):
    from sensor_msgs.msg import Image

    from pprobot_interfaces import fill_image, image_to_array, make_image_buffer

    raw = RawImage(width, height, CAMERA_FRAME)
    assert raw.pixels.shape == (height, width) and not raw.pixels.any()
    rng = np.random.default_rng(2)
    for stamp in (0, 1_797_000_000_123_456_789):
        pixels = rng.integers(0, 256, (height, width), dtype=np.uint8)
        raw.pixels[...] = pixels
        got = raw.fill(stamp)
        expected = serialize_message(fill_image(make_image_buffer(width, height), pixels, stamp))
        assert _image_padding_free(got) == _image_padding_free(expected)
        msg = deserialize_message(got, Image)
        assert np.array_equal(image_to_array(msg, width, height), pixels)
        assert stamp_to_ns(msg.header.stamp) == stamp and msg.header.frame_id == CAMERA_FRAME
    raw.pixels[0, 0] = 255 - raw.pixels[0, 0]            # the view is the bytes sent next
    assert deserialize_message(raw.fill(1), Image).data[0] == raw.pixels[0, 0]


def big_endian_image(msg) -> bytes:
    """``msg`` (a sensor_msgs/Image) serialized as big-endian XCDR1."""
    out = bytearray(b'\x00\x00\x00\x00')

    def align(n):
        out.extend(bytes(-(len(out) - 4) % n))

    def string(text):
        data = text.encode() + b'\x00'
        align(4)
        out.extend(struct.pack('>I', len(data)) + data)

    out.extend(struct.pack('>iI', msg.header.stamp.sec, msg.header.stamp.nanosec))
    string(msg.header.frame_id)
    align(4)
    out.extend(struct.pack('>II', msg.height, msg.width))
    string(msg.encoding)
    out.append(msg.is_bigendian)
    align(4)
    out.extend(struct.pack('>II', msg.step, len(msg.data)) + bytes(msg.data))
    align(4)
    return bytes(out)


@given(frame=frames, width=st.integers(0, 40), height=st.integers(0, 9),
       encoding=st.sampled_from(['mono8', 'rgb8', 'x', '']), step=st.integers(0, 200),
       sec=st.integers(0, 2**31 - 1), big=st.booleans(), extra=st.integers(-3, 3))
@settings(max_examples=80, deadline=None)
def test_read_image_reads_what_rclpy_serializes_in_both_byte_orders(frame, width, height, encoding,
                                                                    step, sec, big, extra):
    from sensor_msgs.msg import Image

    data = bytes(random.Random(sec).randrange(256) for _ in range(max(width * height + extra, 0)))
    msg = Image(height=height, width=width, encoding=encoding, step=step, is_bigendian=int(big),
                data=data)
    msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec = frame, sec, 123
    raw = big_endian_image(msg) if big else serialize_message(msg)
    got = read_image(raw)
    assert (got.height, got.width, got.encoding, got.step, got.is_bigendian) == \
        (height, width, encoding, step, int(big))
    assert bytes(got.data) == data and got.header.frame_id == frame
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (sec, 123)


def test_read_image_gives_the_contract_its_rejections():
    from sensor_msgs.msg import Image

    from pprobot_interfaces import array_to_image, image_to_array

    pixels = np.arange(128 * 128, dtype=np.uint64).astype(np.uint8).reshape(128, 128)
    raw = serialize_message(array_to_image(pixels, 5))
    assert np.array_equal(image_to_array(read_image(raw)), pixels)
    for cut in (3, 11, 40, len(raw) - 5):
        with pytest.raises(MessageRejected) as info:
            read_image(raw[:cut])
        assert info.value.reason == 'wrong_length'
    wrong = serialize_message(Image(height=128, width=128, encoding='rgb8', step=128,
                                    data=bytes(128 * 128)))
    with pytest.raises(MessageRejected) as info:
        image_to_array(read_image(wrong))
    assert info.value.reason == 'wrong_encoding'


def test_the_pixel_template_is_a_camera_frame_point_and_nan_survives():
    pixel = point_template(CAMERA_FRAME)
    point = deserialize_message(pixel.fill(7, (64.25, 12.5, 0.0)), PointStamped)
    assert point.header.frame_id == CAMERA_FRAME and (point.point.x, point.point.y) == (64.25, 12.5)
    lost = read_point_stamped(pixel.fill(8, (math.nan, math.nan, 0.0)))
    assert math.isnan(lost.point.x) and math.isnan(lost.point.y) and header_stamp_ns(
        pixel.fill(8, (math.nan, math.nan, 0.0))) == 8


def test_given_fields_that_do_not_write_the_values_then_the_template_refuses():
    with pytest.raises(ValueError, match='cannot locate'):
        RawTemplate(JointState(), lambda msg, values: None, 3)
    with pytest.raises(ValueError):
        joint_state_template(ACTIVE_JOINTS, 'torque')
