"""Stamps: ns <-> builtin_interfaces/Time and the check of a received stamp (pprobot_interfaces.stamps)."""

import pytest
from builtin_interfaces.msg import Time
from hypothesis import given

from pprobot_interfaces import (
    NS_PER_S, check_stamp, ns_to_stamp, stamp_to_ns,
)

from wirelib import NOW_NS, rejected, stamps_ns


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


@pytest.mark.parametrize('sim_time', [False, True])
def test_the_node_clock_reader_is_the_system_clock_unless_the_node_runs_on_sim_time(sim_time):
    import time
    from types import SimpleNamespace

    from pprobot_interfaces import node_clock_ns

    sim_now = SimpleNamespace(nanoseconds=123)
    node = SimpleNamespace(get_parameter=lambda name: SimpleNamespace(value=sim_time),
                           get_clock=lambda: SimpleNamespace(now=lambda: sim_now))
    read = node_clock_ns(node)
    if sim_time:
        assert read() == 123
    else:
        assert read is time.time_ns
