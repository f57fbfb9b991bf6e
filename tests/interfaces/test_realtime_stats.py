"""Loop statistics of the real-time nodes (pprobot_interfaces.realtime.stats): percentiles and the ring buffer."""

import math

import pytest

from pprobot_interfaces.realtime.stats import LoopStats, percentile


@pytest.mark.parametrize('values, q, expected', [
    ([1.0, 2.0, 3.0, 4.0], 50.0, 2.5), ([1.0, 2.0, 3.0, 4.0], 0.0, 1.0), ([1.0, 2.0, 3.0, 4.0], 100.0, 4.0),
    ([0.0, 10.0], 99.0, 9.9), ([5.0], 50.0, 5.0),
])
def test_given_sorted_values_then_percentile_interpolates_linearly(values, q, expected):
    assert percentile(values, q) == pytest.approx(expected)


def test_given_no_values_then_percentile_and_summary_are_nan():
    assert math.isnan(percentile([], 50.0))
    s = LoopStats(4).summary()
    assert s['count'] == 0.0 and math.isnan(s['mean_s']) and math.isnan(s['p99_s'])


def test_given_more_samples_than_capacity_then_only_the_newest_are_kept_oldest_first():
    stats = LoopStats(capacity=3)
    for v in (1.0, 2.0, 3.0, 4.0, 5.0):
        stats.add(v)
    assert stats.values() == [3.0, 4.0, 5.0]
    assert stats.total_count == 5 and stats.max_s == 5.0
    s = stats.summary(percentiles=(50.0, 99.9))
    assert s['count'] == 3.0 and s['mean_s'] == pytest.approx(4.0) and s['p50_s'] == 4.0
    assert s['p99_9_s'] == pytest.approx(4.998)
    stats.reset()
    assert stats.values() == [] and stats.total_count == 0 and stats.max_s == 0.0


def test_given_a_bad_capacity_then_loop_stats_refuses():
    with pytest.raises(ValueError):
        LoopStats(0)
