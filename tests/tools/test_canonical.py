"""The canonical CDR cut: rosbags' strict reader accepts the cut message, and every reader
decodes from it, field by field, what it decoded from rclpy's original bytes; anything that is
not plain surplus after the last field is left alone."""
from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState

from pprobot_interfaces.contract import TOPICS
from pprobot_tools.bagcheck import plain
from pprobot_tools.bagfile import msgtype_of
from pprobot_tools.canonical import MAX_SURPLUS_BYTES, Canonicalizer, canonical_length, \
    canonicalize, rosbags_canonical_length
from pprobot_tools.synthetic import template_messages

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JS = 'sensor_msgs/msg/JointState'
PS = 'geometry_msgs/msg/PointStamped'


def _check_same_decoding(msg, msgtype):
    """rclpy before == rclpy after == rosbags (strict) after, field by field; canonical length
    is rosbags' own serialized length."""
    data = serialize_message(msg)
    cut = canonicalize(data, msgtype)
    assert canonical_length(data, msgtype) == rosbags_canonical_length(data, msgtype) == len(cut)
    before = deserialize_message(data, type(msg))
    after = deserialize_message(cut, type(msg))
    assert after == before
    assert plain(after) == plain(before)
    strict = TYPESTORE.deserialize_cdr(cut, msgtype)
    assert plain(strict) == plain(before)
    assert len(cut) == len(TYPESTORE.serialize_cdr(strict, msgtype))
    assert cut == data[:len(cut)]
    return data, cut


@pytest.mark.parametrize('name', list(TOPICS))
def test_given_each_contract_message_when_cut_then_every_field_decodes_the_same(name):
    msg = template_messages()[name]
    _check_same_decoding(msg, msgtype_of(TOPICS[name].msg_type))


def test_given_rclpys_joint_state_then_rosbags_refuses_it_and_accepts_it_cut():
    msg = JointState(name=['theta1', 'theta2', 'theta3'], position=[0.1, 0.2, 0.3])
    data, cut = _check_same_decoding(msg, JS)
    assert (len(data), len(cut)) == (108, 100)
    with pytest.raises(SerdeError, match='size mismatch'):
        TYPESTORE.deserialize_cdr(data, JS)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=150, deadline=None)
@given(names=st.lists(st.text(max_size=9), max_size=6), frame=st.text(max_size=11),
       fields=st.tuples(st.booleans(), st.booleans(), st.booleans()), data=st.data())
def test_given_any_joint_state_when_cut_then_every_field_decodes_the_same(names, frame, fields,
                                                                            data):
    n = len(names)
    values = [data.draw(st.lists(finite, min_size=n, max_size=n)) if on else [] for on in fields]
    msg = JointState(name=names, position=values[0], velocity=values[1], effort=values[2])
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 123
    _check_same_decoding(msg, JS)


@settings(max_examples=600, deadline=None)
@given(msgtype=st.sampled_from([JS, PS]), data=st.data())
def test_given_a_corrupted_message_then_the_fast_walk_agrees_with_rosbags(msgtype, data):
    # JointState and PointStamped have walks of their own; any bytes flipped, any cut short
    good = _joint_state_bytes() if msgtype == JS else _point_stamped_bytes()
    raw = bytearray(good)
    for at, value in data.draw(st.lists(st.tuples(st.integers(0, len(good) - 1),
                                                  st.integers(0, 255)), min_size=1, max_size=3)):
        raw[at] = value
    raw = bytes(raw[:data.draw(st.integers(8 if msgtype == PS else 60, len(good)))])
    assert canonical_length(raw, msgtype) == rosbags_canonical_length(raw, msgtype)


@settings(max_examples=200, deadline=None)
@given(msgtype=st.sampled_from([JS, PS]), data=st.data())
def test_given_a_stream_of_one_layout_then_the_canonicalizer_cuts_each_as_a_fresh_walk(msgtype,
                                                                                      data):
    # the canonicalizer does not walk again a message of the last layout it walked: a message
    # of the same length whose frame id, names or sequence lengths differ must still be walked
    base = _joint_state_bytes() if msgtype == JS else _point_stamped_bytes()
    cut = Canonicalizer(msgtype)
    for _ in range(data.draw(st.integers(2, 8))):
        raw = bytearray(base)
        for at, value in data.draw(st.lists(st.tuples(st.integers(0, len(base) - 1),
                                                      st.integers(0, 255)), max_size=2)):
            raw[at] = value
        raw = bytes(raw)
        assert cut(raw) == canonicalize(raw, msgtype)


def _point_stamped_bytes():
    msg = PointStamped()
    msg.header.frame_id = 'robot_base'
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 123
    msg.point.x, msg.point.y, msg.point.z = 0.1, -0.2, 0.0
    return serialize_message(msg)


def _joint_state_bytes():
    return serialize_message(JointState(name=['theta1', 'theta2', 'theta3'],
                                        position=[0.1, 0.2, 0.3]))


def test_given_non_zero_surplus_then_it_is_cut_and_counted():
    data = _joint_state_bytes()[:100] + b'\xde\xad\xbe\xef\x01\x02\x03\x04'
    cut = Canonicalizer(JS)
    assert cut(data) == data[:100]
    assert (cut.cut, cut.bytes_dropped, cut.nonzero_surplus, cut.kept) == (1, 8, 1, 0)
    assert cut(data[:100] + bytes(8)) == data[:100]
    assert (cut.cut, cut.nonzero_surplus) == (2, 1)
    assert cut(data[:100]) == data[:100] and cut.cut == 2


def test_given_a_truncated_message_then_it_is_left_as_it_was():
    data = _joint_state_bytes()
    for n in (3, 20, 60, 99):
        assert canonical_length(data[:n], JS) is None
        assert rosbags_canonical_length(data[:n], JS) is None
        assert canonicalize(data[:n], JS) == data[:n]
    cut = Canonicalizer(JS)
    cut(data[:60])
    assert cut.kept == 1 and cut.cut == 0


def test_given_big_endian_cdr_then_it_is_left_as_it_was():
    data = _joint_state_bytes()
    msg = TYPESTORE.deserialize_cdr(data[:100], JS)
    big = bytes(TYPESTORE.serialize_cdr(msg, JS, little_endian=False)) + bytes(8)
    assert big[:2] == b'\x00\x00'
    assert canonicalize(big, JS) == big


def test_given_more_surplus_than_the_bound_then_it_is_left_as_it_was():
    data = _joint_state_bytes()[:100]
    assert canonicalize(data + bytes(MAX_SURPLUS_BYTES), JS) == data
    long = data + bytes(MAX_SURPLUS_BYTES + 1)
    assert canonicalize(long, JS) == long


def test_given_a_sequence_length_past_the_end_then_it_is_left_as_it_was():
    data = bytearray(_joint_state_bytes())
    struct.pack_into('<I', data, 20, 10**6)         # names count
    assert canonicalize(bytes(data), JS) == bytes(data)
    data = bytearray(_joint_state_bytes())
    struct.pack_into('<I', data, 60, 10**6)         # position count
    assert canonical_length(bytes(data), JS) is None
    assert canonicalize(bytes(data), JS) == bytes(data)


def test_given_an_unknown_type_then_value_error_naming_it():
    with pytest.raises(ValueError, match='nope_msgs/msg/Nothing'):
        Canonicalizer('nope_msgs/msg/Nothing')
