"""What the tests that compare a recorded lockstep run with the offline experiment share."""
from __future__ import annotations

import numpy as np

from pprobot_model.lockstep import SIM_EPOCH_NS
from pprobot_model.schedule import Schedule


def assert_bag_ticks_equal_offline(series, offline, n: int, setup) -> np.ndarray:
    """Every tick ``0..n-1`` of simulated time has its torque in the bag ``series``
    (:func:`pprobot_tools.report.read_series`), each bit for bit the offline one (a tick the plant
    sent again is answered again: the same torque, the same stamp), and every ground-truth sample
    the plant of ``setup`` publishes (the ticks of its schedule's ``truth_ticks``, stamped one
    tick on) is there and the offline state at the end of its tick.  Returns the torques' ticks,
    in the bag's order."""
    T_ns = int(round(offline.t_s[0] * 1e9))            # the state of tick 0 is stamped one period on
    ticks = (np.asarray(series.tau_ns, dtype=np.int64) - SIM_EPOCH_NS) // T_ns
    assert sorted(set(ticks.tolist())) == list(range(n))
    for k, row in zip(ticks, np.asarray(series.tau_nm)):
        assert np.array_equal(row, offline.tau_nm[k]), k
    gt_ticks = ((np.asarray(series.gt_ns, dtype=np.int64) - SIM_EPOCH_NS) // T_ns).tolist()
    truth = Schedule.from_rig(setup.rig, setup.plant).truth_ticks(n)
    assert sorted(gt_ticks) == (truth + 1).tolist()
    for k, X in zip(gt_ticks, np.asarray(series.gt_m)):
        assert np.array_equal(X[:2], offline.X_m[k - 1]), k
    return ticks
