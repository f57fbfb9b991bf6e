"""pprobot_model.kernel: the compiled plant is the Python arithmetic, bit for bit.

The kernel's functions run compiled (numba) and as the Python they are written in (``py_func``);
both must give the same floats, and the geometry the same floats as
:func:`pprobot_model.kinematics.leg_geometry`.  No fast-math: no fused multiply-add in the code.
"""
import random
import subprocess
import sys

import numpy as np
import pytest

from pprobot_model import kernel
from pprobot_model.kinematics import leg_geometry
from pprobot_model.plant import Plant
from pprobot_model.rig import Rig

RIG = Rig.default()
C = kernel.constants(RIG)


def _states(n, seed=3):
    rnd = random.Random(seed)
    out = []
    while len(out) < n:
        x, y = rnd.uniform(-0.08, 0.08), rnd.uniform(-0.08, 0.08)
        vx, vy = rnd.gauss(0, 0.3), rnd.gauss(0, 0.3)
        tau = tuple(rnd.uniform(-1.5, 1.5) for _ in range(3))
        out.append((x, y, vx, vy) + tau)
    return out


def test_compiled_accel_and_rk4_equal_their_python_bit_for_bit():
    for s in _states(400):
        assert kernel.accel(C, *s) == kernel.accel.py_func(C, *s)
        assert kernel.rk4(C, *s, 5e-4) == kernel.rk4.py_func(C, *s, 5e-4)


def test_coulomb_friction_uses_the_c_librarys_tanh():
    p = dict(RIG.params)
    p['friction.active_coulomb_nm'] = 0.05
    c = kernel.constants(Rig.from_params(p))
    for s in _states(200, seed=5):
        assert kernel.accel(c, *s) == kernel.accel.py_func(c, *s)


def test_geometry_equals_kinematics_leg_geometry_bit_for_bit():
    rnd = random.Random(7)
    for _ in range(500):
        x, y = rnd.uniform(-0.12, 0.12), rnd.uniform(-0.12, 0.12)
        status, g = kernel.geometry(C, x, y)
        try:
            ref = leg_geometry(RIG, x, y)
        except Exception:
            assert status == kernel.UNREACHABLE
            continue
        assert status == 0
        assert g[0:6] == tuple(v for u in ref.ut for v in u)
        assert g[6:9] == ref.sa and g[9:12] == ref.ca


def test_unreachable_and_singular_points_give_a_status_not_an_exception():
    assert kernel.accel(C, 5.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0)[2] == kernel.UNREACHABLE
    assert kernel.geometry(C, 5.0, 5.0)[0] == kernel.UNREACHABLE
    # a base joint itself: |X - A_i| = 0
    bx, by = RIG.base_xy[0]
    assert kernel.accel(C, bx, by, 0.0, 0.0, 0.0, 0.0, 0.0)[2] == kernel.UNREACHABLE


def test_plant_step_at_a_stop_holds_the_position_at_rest():
    plant = Plant(RIG)
    x, y, _, _ = plant.state
    g = plant._g
    th = plant.theta()
    stop, nx, ny, vx, vy, t0, t1, t2, gn = kernel.plant_step(C, x, y, 500.0, 0.0, 0.0, 0.0, 0.0, 5e-4, 1, *th, g)
    assert stop and (nx, ny, vx, vy) == (x, y, 0.0, 0.0) and gn == g and (t0, t1, t2) == th


def test_step_runs_is_plant_step_per_run():
    rnd = random.Random(2)
    n = 5
    plants = [Plant(RIG) for _ in range(n)]
    Cs = np.tile(C, (n, 1))
    x = np.array([p.state[0] for p in plants])
    y = np.array([p.state[1] for p in plants])
    vx, vy = np.zeros(n), np.zeros(n)
    theta = np.array([p.theta() for p in plants]).T.copy()
    G = np.array([p._g for p in plants]).T.copy()
    for _ in range(100):
        tau = np.array([[rnd.uniform(-0.5, 0.5) for _ in range(n)] for _ in range(3)])
        stop = kernel.step_runs(Cs, x, y, vx, vy, tau, 5e-4, 1, theta, G)
        for j, p in enumerate(plants):
            info = p.step(tuple(tau[:, j]))
            assert info.at_stop == stop[j]
            assert p.state == (x[j], y[j], vx[j], vy[j]) and p.theta() == tuple(theta[:, j])


def test_no_fast_math_and_no_fused_multiply_add():
    for f in (kernel.accel, kernel.rk4, kernel.plant_step, kernel.step_runs):
        assert not f.targetoptions.get('fastmath')
        assert type(f._cache).__name__ == 'FunctionCache'    # cache=True
    # the cached machine code cannot be inspected: compile the same function with the same options
    from numba import njit
    fresh = njit(**dict(kernel._JIT, cache=False))(kernel.accel.py_func)
    assert kernel._JIT == dict(cache=True, error_model='numpy', nogil=True)
    fresh(C, *_states(1)[0])
    sig = fresh.signatures[0]
    ir = fresh.inspect_llvm(sig)
    assert ' fast ' not in ir and ' contract ' not in ir and 'fmuladd' not in ir
    asm = fresh.inspect_asm(sig).lower()
    assert 'vfmadd' not in asm and 'vfmsub' not in asm and 'vfnmadd' not in asm


def test_a_process_that_does_not_simulate_never_imports_numba():
    code = ('import sys, pprobot_model, pprobot_model.controller_core, pprobot_model.registry\n'
            'from pprobot_model.experiment import load_experiment\n'
            'assert "numba" not in sys.modules, "numba imported"\n'
            'from pprobot_model.plant import Plant\n'
            'from pprobot_model.rig import Rig\n'
            'Plant(Rig.default())\n'
            'assert "numba" in sys.modules\n'
            'print("ok")')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'ok'


@pytest.mark.parametrize('value', [0.0, -0.0, 1e-300, 0.3, -2.5, 19.0, -40.3, 1e3])
def test_unwrap_uses_the_c_librarys_atan2_and_pythons_round(value):
    assert kernel._unwrap(value, 0.6, -0.8) == kernel._unwrap.py_func(value, 0.6, -0.8)


def test_a_function_numba_cannot_cache_is_compiled_uncached_instead_of_failing():
    scope = {}
    exec('def f(a, b):\n    return a * b + 1.0\n', scope)     # no source file: no cache location
    f = kernel.jit(scope['f'])
    assert f(2.0, 3.0) == 7.0
    assert type(f._cache).__name__ == 'NullCache'
