"""pprobot_model.ensemble_kernel: one compiled tick of N runs is the scalar controller and plant.

The scalar :class:`VelocityEstimator`, :class:`VisualPID`, :class:`JointPID` and :class:`Plant`
are the reference, tick by tick and bit for bit; the compiled tick equals its own Python
(``py_func``).  The whole-run equality is tests/model/test_ensemble.py's.
"""
import math
import random

import numpy as np
import pytest

from pprobot_model.control_law import PseudoInverses, VelocityEstimator, VisualPID, jacobian_from_angles, rotated_error
from pprobot_model.ensemble_dynamics import PlantArrays, plant_geometry
from pprobot_model.ensemble_kernel import N_LAW, law_constants, tick_runs
from pprobot_model.experiment import load_experiment
from pprobot_model.joint_law import JointPID
from pprobot_model.plant import Plant
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
T = 5e-4


@pytest.fixture(scope='module')
def base():
    return load_experiment(ROOT / 'config/experiments/paper.yaml')


def _configs(base):
    c = base.controller
    return [c, c.replace(velocity__filter_cutoff_hz=40.0, limits__integral_clamp_px_s=0.001),
            c.replace(saturation__function='atan', saturation__epsilon_px=2.0, camera__rotation_rad=0.1),
            c.replace(law='joint_pid', limits__joint_integral_clamp_rad_s=1e-5),
            c.replace(limits__torque_limit_nm=0.01)]


def _state(n, plants):
    x = np.array([p.state[0] for p in plants])
    y = np.array([p.state[1] for p in plants])
    theta = np.array([p.theta() for p in plants]).T.copy()
    return x, y, np.zeros(n), np.zeros(n), theta, plant_geometry(plants)


def _run(fn, base, ticks=60):
    """Runs tick_runs (``fn``) beside the scalar classes; asserts equality every tick."""
    cfgs = _configs(base)
    n = len(cfgs)
    rig = base.rig
    plants = [Plant(rig) for _ in cfgs]
    P = PlantArrays.from_rigs([rig] * n)
    K = law_constants(cfgs, T)
    x, y, vx, vy, theta, G = _state(n, plants)
    last_q, theta_dot, z, zj = np.zeros((3, n)), np.zeros((3, n)), np.zeros((2, n)), np.zeros((3, n))
    vel = [VelocityEstimator(c.filter_cutoff_hz) for c in cfgs]
    pid = [VisualPID(c) for c in cfgs]
    jpid = [JointPID(c) for c in cfgs]
    rnd = random.Random(3)
    ids = np.arange(n)
    xr = np.array([[70.0] * n, [60.0] * n])
    thr = np.ascontiguousarray(np.array([p.theta() for p in plants]).T + 0.01)
    sp_ok = np.ones(n, dtype=bool)
    peak, stops, tail, X_row = np.zeros((3, n)), np.zeros(n, dtype=np.int64), np.zeros((3, n)), np.zeros((2, n))
    tau, seen = np.empty((3, n)), np.empty(n, dtype=bool)
    for k in range(ticks):
        if k % 30 == 0:     # new S from the true angles, as the absolute encoders give it
            Ps = [PseudoInverses(jacobian_from_angles(c.belief.proximal_m, p.theta(), p.alpha())) for c, p in zip(cfgs, plants)]
            Sp = np.array([[list(r) for r in Pi.S_pinv] for Pi in Ps]).transpose(1, 2, 0).copy()
            STp = np.array([[list(r) for r in Pi.ST_pinv] for Pi in Ps]).transpose(1, 2, 0).copy()
        latest = np.array([[p.image_px()[0] + rnd.gauss(0, 0.5) for p in plants],
                           [p.image_px()[1] + rnd.gauss(0, 0.5) for p in plants]])
        enc = [p.incremental_encoders() for p in plants]
        fn(k == 0, T, K, P.inc_quantum, P.tau_max, ids, xr, thr, sp_ok, np.ones(n, dtype=bool), latest, Sp, STp,
           theta, last_q, theta_dot, z, zj, P.C, x, y, vx, vy, G, T, 1, tau, seen, peak, stops, tail, True, X_row)
        for j, c in enumerate(cfgs):
            td = vel[j].update(enc[j], T)
            if c.law == 'joint_pid':
                want = jpid[j].step(tuple(thr[:, j]), enc[j], td, T)
                assert tuple(zj[:, j]) == jpid[j].integral
            else:
                Y = rotated_error(xr[:, j], latest[:, j], c.rotation_rad)
                want = pid[j].step(Y, td, Ps[j], T)
                assert tuple(z[:, j]) == pid[j].integral
            assert tuple(theta_dot[:, j]) == td
            info = plants[j].step(want)
            assert tuple(tau[:, j]) == info.tau_applied, (k, j)
            assert plants[j].state == (x[j], y[j], vx[j], vy[j]) and plants[j].theta() == tuple(theta[:, j])
            assert (X_row[0, j], X_row[1, j]) == (x[j], y[j])
    assert seen.all() and (peak > 0).all()


def test_a_compiled_tick_is_the_scalar_controller_and_plant(base):
    _run(tick_runs, base)


def test_the_python_of_the_kernel_is_the_same_tick(base):
    _run(tick_runs.py_func, base, ticks=35)


def test_law_constants_refuse_an_unknown_saturation(base):
    import dataclasses
    c = dataclasses.replace(base.controller, saturation='cubic')
    with pytest.raises(ValueError, match='saturation.function'):
        law_constants([c], T)
    K = law_constants([base.controller.replace(velocity__filter_cutoff_hz=40.0)], T)
    assert K.shape == (N_LAW, 1) and K[25, 0] == 1.0 - math.exp(-2.0 * math.pi * 40.0 * T)
