"""MessageRejected and RejectCounter (pprobot_interfaces.rejects)."""

import pytest

from pprobot_interfaces import (
    MessageRejected, RejectCounter,
)



# --- MessageRejected --------------------------------------------------------------------------

def test_message_rejected_is_a_value_error_with_reason_and_message():
    exc = MessageRejected('non_finite', 'theta2 is nan')
    assert isinstance(exc, ValueError)
    assert (exc.reason, exc.message, str(exc)) == ('non_finite', 'theta2 is nan',
                                                  'non_finite: theta2 is nan')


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
