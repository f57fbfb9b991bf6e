"""JointState <-> numpy: round trips, by-name picking and every rejection reason (pprobot_interfaces.joint_state)."""
import math
from array import array

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given
from hypothesis import strategies as st
from sensor_msgs.msg import JointState

from pprobot_interfaces import (
    ACTIVE_JOINTS, ALL_JOINTS, NS_PER_S, MessageRejected, fill_joint_state, joint_state_to_array, make_joint_state,
    stamp_to_ns,
)

from wirelib import finite, rejected, stamps_ns, wire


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
