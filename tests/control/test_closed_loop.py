"""The closed loop of the rig: plant + tracker + controller + reference, each in its own process on
the test's own ROS domain, in lockstep, regulates the end effector to a constant image set-point.

The set-point is ``config/experiments/constant.yaml``'s (76, 54) px, 14 px from where the robot
starts; offline (:func:`pprobot_model.experiment.run_experiment`) the error is under 2 px after
1.9 s and 0.01 px after 6 s.  The convergence is judged on the recorded ground truth projected
by the camera model (the controller never sees it), over the last 0.5 s of a 6 s run.  In
lockstep the result does not depend on how the machine schedules the processes (timing belongs
to bench/).
"""
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pprobot_model.camera import project
from pprobot_model.rig import Rig

from scriptlib import DEFAULT_SIGINT

pytestmark = [pytest.mark.node, pytest.mark.lockstep, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
SET_POINT = (76.0, 54.0)
RUN_S = 6.0


def test_given_the_four_nodes_then_the_end_effector_converges_to_the_set_point(ros_env, tmp_path):
    from pprobot_tools.report import read_series
    bag = tmp_path / 'bag'
    argv = [*DEFAULT_SIGINT, 'bash', str(ROOT / 'scripts' / 'run_graph.sh'), '--lockstep', '--experiment', 'constant',
            '--duration', str(RUN_S), '--record', str(bag), '--domain-id', ros_env['ROS_DOMAIN_ID'],
            '--log-dir', str(tmp_path / 'logs'), '--health-timeout', '60']
    proc = subprocess.Popen(argv, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        out = proc.communicate(timeout=300)[0].decode(errors='replace')
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, out
    s = read_series(bag)
    rig = Rig.from_file(CONFIG / 'rig.yaml')
    t = (np.asarray(s.gt_ns, dtype=np.int64) - s.gt_ns[0]) * 1e-9
    px = project(rig, s.gt_m)
    # every tick of simulated time recorded: its torque, and the ground truth every 5 ms
    assert len(set(int(x) for x in s.tau_ns)) == int(RUN_S / 0.0005)
    assert len(t) == int(RUN_S / 0.005) and np.allclose(np.diff(t), 0.005)
    start_error = np.linalg.norm(px[0] - SET_POINT)
    last = t >= t[-1] - 0.5
    final_error = float(np.mean(np.linalg.norm(px[last] - SET_POINT, axis=1)))
    assert start_error > 5.0, start_error        # it had to move
    assert final_error < 0.5, final_error
    assert np.all(np.isfinite(s.tau_nm)) and np.max(np.abs(s.tau_nm)) > 0.0
