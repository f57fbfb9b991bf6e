"""pprobot_model.ensemble_dynamics: N plants stepped in arrays are N scalar plants.

The scalar :class:`~pprobot_model.plant.Plant` is the independent reference: different rigs
(masses, friction, load) in one array, random held torques, the same RK4 steps; the arrays must
give every run's scalar trajectory (the module repeats the scalar operations in their order).
"""
import random

import numpy as np

from pprobot_model.ensemble_dynamics import PlantArrays, rk4_substeps, xddot
from pprobot_model.plant import Plant
from pprobot_model.rig import Rig


def _rigs():
    base = dict(Rig.default().params)
    out = [Rig.default()]
    for scale in (0.8, 1.3):
        p = dict(base)
        for name in ('links.proximal_mass_kg', 'links.distal_mass_kg'):
            p[name] = base[name] * scale
        p['friction.active_viscous_nms'] = base['friction.active_viscous_nms'] * scale
        out.append(Rig.from_params(p))
    return out


def test_given_three_rigs_and_random_torques_then_each_run_is_its_scalar_plant():
    rigs = _rigs()
    P = PlantArrays.from_rigs(rigs)
    plants = [Plant(r) for r in rigs]
    pos = np.array([[pl.state[0] for pl in plants], [pl.state[1] for pl in plants]])
    vel = np.zeros((2, len(rigs)))
    rnd = random.Random(4)
    T = rigs[0]['timing.control_period_s']
    for _ in range(200):
        tau = [tuple(rnd.uniform(-0.8, 0.8) for _ in range(3)) for _ in rigs]
        for pl, t in zip(plants, tau):
            pl.step(t)
        pos, vel, failed = rk4_substeps(P, pos, vel, np.array(tau).T, T, 1, True)
        assert not failed.any()
        for j, pl in enumerate(plants):
            assert abs(pos[0, j] - pl.state[0]) <= 1e-13 and abs(pos[1, j] - pl.state[1]) <= 1e-13
            assert abs(vel[0, j] - pl.state[2]) <= 1e-11 and abs(vel[1, j] - pl.state[3]) <= 1e-11


def test_given_zero_torque_at_rest_then_the_acceleration_is_the_loads_alone():
    rig = Rig.default()
    P = PlantArrays.from_rigs([rig, rig])
    plant = Plant(rig)
    pos = np.array([[plant.state[0]] * 2, [plant.state[1]] * 2])
    a = xddot(P, pos, np.zeros((2, 2)), np.zeros((3, 2)), True)
    # both columns the same rig: the same numbers; the load makes it move from rest
    np.testing.assert_array_equal(a[:, 0], a[:, 1])
    assert np.linalg.norm(a[:, 0]) > 0.0
