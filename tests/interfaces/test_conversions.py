"""Message <-> numpy conversions: round trips, by-name picking and every rejection reason."""

import math
from array import array

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image, JointState

from pprobot_interfaces import (
    ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, NS_PER_S, REASONS, ROBOT_FRAME, MessageRejected,
    RejectCounter, array_to_image, check_stamp, diagnostic_name, fill_image, fill_joint_state,
    fill_point, format_value, image_to_array, joint_state_to_array, make_diagnostic_array,
    make_diagnostic_status, make_image_buffer, make_joint_state, ns_to_stamp, pixel_to_point,
    point_to_pixel, point_to_position, position_to_point, stamp_to_ns,
)

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
stamps_ns = st.integers(min_value=1, max_value=(2**31 - 1) * NS_PER_S)
NOW_NS = 1_700_000_000 * NS_PER_S


def rejected(reason):
    """Context manager: the block raises MessageRejected with ``reason``."""
    assert reason in REASONS
    return pytest.raises(MessageRejected, match=f'^{reason}: ')


def wire(msg):
    """The message as a subscriber receives it (serialised then deserialised)."""
    return deserialize_message(serialize_message(msg), type(msg))


# --- MessageRejected --------------------------------------------------------------------------

def test_message_rejected_is_a_value_error_with_reason_and_message():
    exc = MessageRejected('non_finite', 'theta2 is nan')
    assert isinstance(exc, ValueError)
    assert (exc.reason, exc.message, str(exc)) == ('non_finite', 'theta2 is nan',
                                                  'non_finite: theta2 is nan')


# --- stamps -----------------------------------------------------------------------------------

@given(stamps_ns)
def test_stamp_round_trip(ns):
    stamp = ns_to_stamp(ns)
    assert 0 <= stamp.nanosec < NS_PER_S
    assert stamp_to_ns(stamp) == ns


def test_stamp_known_value():
    stamp = ns_to_stamp(12 * NS_PER_S + 345)
    assert (stamp.sec, stamp.nanosec) == (12, 345)


def test_stamp_beyond_int32_seconds_is_refused():
    with pytest.raises(ValueError):
        ns_to_stamp(2**31 * NS_PER_S)


def test_check_stamp_accepts_a_stamp_near_now_and_returns_ns():
    assert check_stamp(ns_to_stamp(NOW_NS - 5_000_000), NOW_NS) == NOW_NS - 5_000_000
    assert check_stamp(ns_to_stamp(NOW_NS)) == NOW_NS


@pytest.mark.parametrize('stamp', [
    Time(sec=0, nanosec=0),                 # header never set
    Time(sec=-1, nanosec=0),                # negative
    Time(sec=5, nanosec=NS_PER_S),          # nanosec out of range
], ids=['zero', 'negative', 'nanosec_overflow'])
def test_check_stamp_rejects_unset_and_malformed_stamps(stamp):
    with rejected('bad_stamp'):
        check_stamp(stamp, NOW_NS)


@pytest.mark.parametrize('offset_s', [-2.0, 2.0, -3600.0, 1e6])
def test_check_stamp_rejects_stamps_far_from_now(offset_s):
    stamp = ns_to_stamp(NOW_NS + int(offset_s * NS_PER_S))
    with rejected('bad_stamp'):
        check_stamp(stamp, NOW_NS, tolerance_s=1.0)


def test_check_stamp_tolerance_is_a_parameter():
    stamp = ns_to_stamp(NOW_NS - 2 * NS_PER_S)
    assert check_stamp(stamp, NOW_NS, tolerance_s=3.0) == NOW_NS - 2 * NS_PER_S


# --- joint states -----------------------------------------------------------------------------

@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=3, max_size=3),
       st.lists(finite, min_size=3, max_size=3), stamps_ns)
def test_joint_state_round_trip_every_field(position, velocity, effort, ns):
    msg = wire(make_joint_state(ns, ACTIVE_JOINTS, position, velocity, effort))
    assert list(msg.name) == list(ACTIVE_JOINTS)
    assert stamp_to_ns(msg.header.stamp) == ns
    for field, values in (('position', position), ('velocity', velocity), ('effort', effort)):
        np.testing.assert_array_equal(joint_state_to_array(msg, ACTIVE_JOINTS, field), values)


@given(st.permutations(ALL_JOINTS), st.lists(finite, min_size=6, max_size=6))
def test_joint_values_are_picked_by_name_whatever_the_message_order(order, values):
    by_name = dict(zip(ALL_JOINTS, values))
    msg = make_joint_state(1, order, position=[by_name[n] for n in order])
    np.testing.assert_array_equal(
        joint_state_to_array(msg, ALL_JOINTS), [by_name[n] for n in ALL_JOINTS])
    np.testing.assert_array_equal(
        joint_state_to_array(msg, ACTIVE_JOINTS), [by_name[n] for n in ACTIVE_JOINTS])


def test_picking_returns_a_float64_copy():
    msg = make_joint_state(1, ACTIVE_JOINTS, position=[1.0, 2.0, 3.0])
    out = joint_state_to_array(msg, ACTIVE_JOINTS)
    assert out.dtype == np.float64 and out.shape == (3,)
    out[0] = 99.0
    assert msg.position[0] == 1.0


def test_an_absent_velocity_is_a_wrong_length():
    msg = make_joint_state(1, ACTIVE_JOINTS, position=[0.0, 0.0, 0.0])
    assert len(msg.velocity) == 0
    with rejected('wrong_length'):
        joint_state_to_array(msg, ACTIVE_JOINTS, 'velocity')


def test_field_length_differing_from_names_is_rejected():
    msg = JointState(name=list(ACTIVE_JOINTS), position=[0.0, 1.0])
    with rejected('wrong_length'):
        joint_state_to_array(msg, ACTIVE_JOINTS)


def test_missing_joint_is_rejected():
    msg = JointState(name=['theta1', 'theta3'], position=[0.0, 1.0])
    with rejected('missing_name') as info:
        joint_state_to_array(msg, ACTIVE_JOINTS)
    assert 'theta2' in info.value.message


def test_duplicate_joint_is_rejected():
    msg = JointState(name=['theta1', 'theta2', 'theta2', 'theta3'],
                     position=[0.0, 1.0, 2.0, 3.0])
    with rejected('duplicate_name'):
        joint_state_to_array(msg, ACTIVE_JOINTS)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize('field', ['position', 'velocity', 'effort'])
def test_non_finite_picked_value_is_rejected(bad, field):
    values = [0.1, bad, 0.3]
    msg = wire(make_joint_state(1, ACTIVE_JOINTS, **{field: values}))
    with rejected('non_finite') as info:
        joint_state_to_array(msg, ACTIVE_JOINTS, field)
    assert 'theta2' in info.value.message


def test_non_finite_value_of_an_unused_joint_is_ignored():
    msg = make_joint_state(1, ALL_JOINTS, position=[0.1, 0.2, 0.3, math.nan, 0.0, 0.0])
    np.testing.assert_array_equal(joint_state_to_array(msg, ACTIVE_JOINTS), [0.1, 0.2, 0.3])


def test_unknown_field_is_a_programming_error():
    msg = make_joint_state(1, ACTIVE_JOINTS, position=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError) as info:
        joint_state_to_array(msg, ACTIVE_JOINTS, 'positions')
    assert not isinstance(info.value, MessageRejected)


def test_make_joint_state_refuses_a_length_mismatch():
    with pytest.raises(ValueError):
        make_joint_state(1, ACTIVE_JOINTS, effort=[0.0, 0.0])
    with pytest.raises(ValueError):
        make_joint_state(1, ACTIVE_JOINTS, position=np.zeros((3, 1)))


@given(st.lists(finite, min_size=3, max_size=3), stamps_ns)
def test_fill_joint_state_refills_in_place(effort, ns):
    msg = make_joint_state(0, ACTIVE_JOINTS, effort=[0.0, 0.0, 0.0])
    assert fill_joint_state(msg, ns, effort=effort) is msg
    received = wire(msg)
    assert stamp_to_ns(received.header.stamp) == ns
    np.testing.assert_array_equal(joint_state_to_array(received, ACTIVE_JOINTS, 'effort'), effort)
    assert len(received.position) == 0


@pytest.mark.parametrize('values', [
    [0.5, -1.0, 2.0], (0.5, -1.0, 2.0), array('d', [0.5, -1.0, 2.0]),
    np.array([0.5, -1.0, 2.0]), np.array([0.5, -1.0, 2.0], dtype=np.float32),
    np.array([0.5, -1.0, 2.0, 7.0])[:3],
], ids=['list', 'tuple', 'array', 'ndarray', 'float32', 'view'])
def test_fill_joint_state_accepts_sequences_and_arrays(values):
    msg = make_joint_state(0, ACTIVE_JOINTS, position=[0.0, 0.0, 0.0])
    fill_joint_state(msg, Time(sec=3, nanosec=4), position=values)
    assert list(msg.position) == [0.5, -1.0, 2.0]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 4)


def test_fill_joint_state_does_not_alias_the_caller_buffer():
    values = array('d', [1.0, 2.0, 3.0])
    msg = make_joint_state(0, ACTIVE_JOINTS, position=[0.0, 0.0, 0.0])
    fill_joint_state(msg, 1, position=values)
    values[0] = 9.0
    assert msg.position[0] == 1.0


def test_fill_joint_state_refuses_a_length_mismatch():
    msg = make_joint_state(0, ACTIVE_JOINTS, position=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        fill_joint_state(msg, 1, position=[1.0, 2.0])


def test_stamps_may_be_rclpy_times_or_numpy_integers():
    from rclpy.time import Time as RclpyTime
    msg = make_joint_state(RclpyTime(nanoseconds=7 * NS_PER_S + 8), ACTIVE_JOINTS)
    assert stamp_to_ns(msg.header.stamp) == 7 * NS_PER_S + 8
    fill_joint_state(msg, np.int64(9 * NS_PER_S))
    assert stamp_to_ns(msg.header.stamp) == 9 * NS_PER_S
    with pytest.raises(ValueError):
        fill_joint_state(msg, 1.5)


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


# --- reject counter ---------------------------------------------------------------------------

class FakeClock:
    def __init__(self):
        self.now_s = 100.0

    def __call__(self):
        return self.now_s


def test_reject_counter_counts_by_reason_and_total():
    rejects = RejectCounter()
    rejects.record(MessageRejected('non_finite', 'x'))
    rejects.record('non_finite')
    rejects.record(MessageRejected('bad_stamp', 'y'))
    assert rejects.counts == {'non_finite': 2, 'bad_stamp': 1}
    assert rejects.count('non_finite') == 2 and rejects.count('wrong_step') == 0
    assert rejects.total == 3
    assert rejects.as_diagnostic_values() == {
        'rejected_total': 3, 'rejected_bad_stamp': 1, 'rejected_non_finite': 2}
    rejects.reset()
    assert rejects.total == 0 and rejects.counts == {}


def test_reject_counter_warns_at_most_once_per_interval_per_reason():
    clock = FakeClock()
    rejects = RejectCounter(throttle_s=5.0, clock=clock)
    assert rejects.record('non_finite') is True
    assert rejects.record('non_finite') is False
    assert rejects.record('bad_stamp') is True          # throttled per reason
    clock.now_s += 4.9
    assert rejects.record('non_finite') is False
    clock.now_s += 0.2
    assert rejects.record('non_finite') is True
    assert rejects.record('non_finite') is False
    assert rejects.count('non_finite') == 5             # every rejection counted anyway
    assert rejects.should_warn('wrong_size', now_s=0.0) is True
    assert rejects.should_warn('wrong_size', now_s=1.0) is False


def test_reject_counter_refuses_a_negative_interval():
    with pytest.raises(ValueError):
        RejectCounter(throttle_s=-1.0)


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
