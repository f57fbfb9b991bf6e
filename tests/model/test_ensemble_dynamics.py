"""pprobot_model.ensemble_dynamics: N plants stepped in arrays are N scalar plants, bit for bit.

The scalar :class:`~pprobot_model.plant.Plant` is the reference: different rigs (masses,
friction, load, Coulomb friction) in one array, random held torques, the same RK4 steps through
the same compiled kernel; every run must be its scalar plant exactly, stops included, both
when the kernel steps the runs one by one (fewer than ``kernel.VECTOR_MIN_RUNS``) and when it
steps them in vectorised passes.
"""
import math
import random

import numpy as np
import pytest

from pprobot_model import kernel
from pprobot_model.ensemble_dynamics import PlantArrays
from pprobot_model.plant import Plant, _wrap, quantise
from pprobot_model.rig import Rig


def _rigs():
    base = dict(Rig.default().params)
    out = [Rig.default()]
    for scale in (0.8, 1.3):
        p = dict(base)
        for name in ('links.proximal_mass_kg', 'links.distal_mass_kg'):
            p[name] = base[name] * scale
        p['friction.active_viscous_nms'] = base['friction.active_viscous_nms'] * scale
        p['friction.active_coulomb_nm'] = 0.02 * scale
        out.append(Rig.from_params(p))
    return out


def _states(plants):
    """The plants' state rows as the kernel's (N_STATE, N) array, one column a run."""
    return np.array([p._S for p in plants]).T.copy()


@pytest.mark.parametrize('copies', [1, 4], ids=['run_by_run', 'vectorised'])
def test_given_three_rigs_and_random_torques_then_each_run_is_its_scalar_plant(copies):
    rigs = _rigs() * copies
    assert (len(rigs) >= kernel.VECTOR_MIN_RUNS) == (copies > 1)
    P = PlantArrays.from_rigs(rigs)
    plants = [Plant(r) for r in rigs]
    Z = _states(plants)
    rnd = random.Random(4)
    T = rigs[0]['timing.control_period_s']
    for _ in range(300):
        tau = [tuple(rnd.uniform(-0.8, 0.8) for _ in range(3)) for _ in rigs]
        infos = [pl.step(t) for pl, t in zip(plants, tau)]
        stop = kernel.step_runs(P.C, Z, np.array(tau).T.copy(), T, 1)
        G = Z[kernel.S_G:]
        for j, pl in enumerate(plants):
            assert bool(stop[j]) == infos[j].at_stop
            assert pl.state == tuple(Z[kernel.S_X:kernel.S_TH, j])
            # the passive angles as the plant's own math.atan2 takes them (numpy's arctan2 of an
            # array is its own SIMD code on AVX-512 and may differ from the C library's by an ulp)
            assert pl.theta() == tuple(Z[kernel.S_TH:kernel.S_G, j])
            assert pl.alpha() == tuple(math.atan2(s, c) for s, c in zip(G[6:9, j], G[9:12, j]))


@pytest.mark.parametrize('copies', [1, 4], ids=['run_by_run', 'vectorised'])
def test_given_a_run_driven_into_a_stop_then_it_is_held_as_the_scalar_plant_holds_it(copies):
    rigs = _rigs()[:2] * copies
    P = PlantArrays.from_rigs(rigs)
    plants = [Plant(r) for r in rigs]
    Z = _states(plants)
    tau = [(1.2, -1.2, 1.2), (0.0, 0.0, 0.0)] * copies
    stops = 0
    for _ in range(400):
        infos = [pl.step(t) for pl, t in zip(plants, tau)]
        stop = kernel.step_runs(P.C, Z, np.array(tau).T.copy(), 5e-4, 1)
        stops += int(stop[0])
        assert [bool(s) for s in stop] == [i.at_stop for i in infos]
        for j, pl in enumerate(plants):
            assert pl.state == tuple(Z[kernel.S_X:kernel.S_TH, j]) and pl.theta() == tuple(Z[kernel.S_TH:kernel.S_G, j])
    assert stops > 0


def test_taking_a_subset_of_the_runs_keeps_their_constants():
    rigs = _rigs()
    P = PlantArrays.from_rigs(rigs)
    sub = P.take(np.array([False, True, True]))
    np.testing.assert_array_equal(sub.C, P.C[:, 1:])      # (N_CONSTANTS, N): a column a run
    assert sub.C.flags.c_contiguous                        # the layout the kernel is compiled for
    np.testing.assert_array_equal(sub.bx, P.bx[:, 1:])


def test_the_encoders_in_arrays_are_the_plants():
    rnd = random.Random(1)
    v = np.array([rnd.uniform(-20, 20) for _ in range(300)])
    n = 4096
    q = 2.0 * np.pi / n
    for f in (kernel._abs_angle, kernel._abs_angle.py_func):
        assert [f(a, q) for a in v] == [_wrap(quantise(a, n)) for a in v]
