"""pprobot_tools.resample: the wide table of ``pprobot export --resample`` is a zero-order hold of
each topic on one time grid, computed here by hand on small tables."""
import math

import pandas as pd
import pytest

from pprobot_tools.resample import topic_prefix, wide_table


def test_topic_prefix_names_a_topic_by_its_path_under_the_namespace():
    assert topic_prefix('/pprobot/joint_states') == 'joint_states'
    assert topic_prefix('/pprobot/camera/image_raw') == 'camera_image_raw'
    assert topic_prefix('/diagnostics') == 'diagnostics'


def test_given_two_topics_then_each_grid_instant_holds_the_latest_sample_at_or_before_it():
    a = pd.DataFrame({'stamp_ns': [0, 30, 55], 'receive_ns': [1, 31, 56], 'x_px': [1.0, 2.0, 3.0]})
    b = pd.DataFrame({'stamp_ns': [10, 40], 'receive_ns': [11, 41], 'tau1': [-1.0, -2.0]})
    diag = pd.DataFrame({'stamp_ns': [5], 'receive_ns': [6], 'key': ['k']})
    out = wide_table({'/pprobot/a': a, '/pprobot/b': b, '/diagnostics': diag}, rate_hz=1e8)  # 10 ns
    assert out['stamp_ns'].tolist() == [0, 10, 20, 30, 40, 50]           # first to last stamp
    assert out['a_x_px'].tolist() == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
    assert out['a_stamp_ns'].tolist() == [0, 0, 0, 30, 30, 30]
    assert math.isnan(out['b_tau1'][0]) and out['b_tau1'].tolist()[1:] == [-1.0, -1.0, -1.0, -2.0, -2.0]
    assert out['b_stamp_ns'].isna().tolist() == [True] + [False] * 5      # nothing held before 10
    assert not any(c.startswith('diagnostics') for c in out.columns)     # diagnostics left out


@pytest.mark.parametrize('rate', [0.0, -5.0, math.nan])
def test_given_a_rate_that_is_not_positive_then_it_is_refused(rate):
    with pytest.raises(ValueError, match='--resample'):
        wide_table({'/pprobot/a': pd.DataFrame({'stamp_ns': [0], 'receive_ns': [0]})}, rate)


def test_given_only_diagnostics_then_there_is_nothing_to_resample():
    with pytest.raises(ValueError, match='no topic'):
        wide_table({'/diagnostics': pd.DataFrame({'stamp_ns': [0], 'receive_ns': [0]})}, 10.0)
