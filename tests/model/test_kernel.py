"""pprobot_model.kernel: the compiled plant and ensemble tick are the Python arithmetic, bit for bit.

The kernel's functions run compiled (numba) and as the Python they are written in
(``NUMBA_DISABLE_JIT=1``, or ``py_func``); both must give the same floats, and the geometry the
same floats as :func:`pprobot_model.kinematics.leg_geometry`.  The plant's vectorised passes over
many runs give what it gives one run at a time.  No fast-math: no fused multiply-add in the code.
The ensemble's tick (:func:`~pprobot_model.kernel.tick_runs`) is the scalar
:class:`VelocityEstimator`, :class:`VisualPID`, :class:`JointPID` and :class:`Plant`, tick by
tick (the whole-run equality is tests/model/test_ensemble.py's).
"""
import dataclasses
import json
import math
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pprobot_model import kernel
from pprobot_model.control_law import PseudoInverses, VelocityEstimator, VisualPID, jacobian_from_angles, rotated_error
from pprobot_model.ensemble_dynamics import PlantArrays
from pprobot_model.experiment import load_experiment
from pprobot_model.joint_law import JointPID
from pprobot_model.kernel import N_LAW, law_constants, tick_runs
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


# The kernel computed by the same script compiled (here) and as Python (NUMBA_DISABLE_JIT=1 in a
# subprocess): single runs (accel, rk4, plant_tick) and an ensemble stepped in vectorised passes.
_BOTH_WAYS = r"""
import json, random
import numpy as np
from pprobot_model import kernel
from pprobot_model.plant import Plant
from pprobot_model.rig import Rig

def compute():
    out = []
    rig = Rig.default()
    p = dict(rig.params)
    p['friction.active_coulomb_nm'] = 0.05
    coulomb = Rig.from_params(p)
    rnd = random.Random(3)
    for c in (kernel.constants(rig), kernel.constants(coulomb)):
        for _ in range(60):
            s = (rnd.uniform(-0.08, 0.08), rnd.uniform(-0.08, 0.08), rnd.gauss(0, 0.3), rnd.gauss(0, 0.3),
                 rnd.uniform(-1.5, 1.5), rnd.uniform(-1.5, 1.5), rnd.uniform(-1.5, 1.5))
            out += list(kernel.accel(c, *s)) + list(kernel.rk4(c, *s, 5e-4)) + list(kernel.geometry(c, s[0], s[1])[1])
    plants = [Plant(r) for r in [rig, coulomb] * 5]
    C = np.array([kernel.constants(pl.rig) for pl in plants]).T.copy()
    Z = np.array([pl._S for pl in plants]).T.copy()
    one = Plant(coulomb)
    for _ in range(30):
        tau = np.array([[rnd.uniform(-0.6, 0.6) for _ in plants] for _ in range(3)])
        out += [float(s) for s in kernel.step_runs(C, Z, tau, 5e-4, 1)] + Z.ravel().tolist()
        out += [float(v) for v in kernel.plant_tick(one._C, one._S, tau[0, 0], tau[1, 0], tau[2, 0])]
    return [float(v).hex() for v in out]
"""


def test_the_compiled_kernel_is_its_python_bit_for_bit():
    scope = {}
    exec(_BOTH_WAYS, scope)
    compiled = scope['compute']()
    code = _BOTH_WAYS + '\nprint(json.dumps(compute()))\n'
    env = dict(os.environ, NUMBA_DISABLE_JIT='1')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    python = json.loads(proc.stdout)
    assert len(python) == len(compiled) > 2000
    assert python == compiled


def _batch(n, seed):
    """``n`` random states and torques as columns, and the per-run constants (some with Coulomb
    friction), with unreachable points and a base joint among them."""
    rnd = random.Random(seed)
    p = dict(RIG.params)
    p['friction.active_coulomb_nm'] = 0.05
    cs = (C, kernel.constants(Rig.from_params(p)))
    Cn = np.array([cs[j % 2] for j in range(n)]).T.copy()
    X = np.array([[rnd.uniform(-0.08, 0.08) for _ in range(n)], [rnd.uniform(-0.08, 0.08) for _ in range(n)],
                  [rnd.gauss(0, 0.3) for _ in range(n)], [rnd.gauss(0, 0.3) for _ in range(n)]])
    X[0:2, 3] = 5.0                       # unreachable
    X[0:2, 7] = RIG.base_xy[1]            # on a base joint: |X - A_i| = 0
    tau = np.array([[rnd.uniform(-1.5, 1.5) for _ in range(n)] for _ in range(3)])
    return Cn, X, tau


def test_the_vectorised_passes_are_one_run_at_a_time():
    n = 203                               # a remainder past the vector width
    Cn, X, tau = _batch(n, 11)
    A = np.empty((3, n))
    kernel.accel_runs(Cn, X, tau, np.empty((3, n)), A)
    Xr = X.copy()
    st = np.empty(n)
    kernel.rk4_runs(Cn, Xr, tau, 5e-4, np.empty((4, n)), *(np.empty((3, n)) for _ in range(5)), st)
    G, ok = np.empty((12, n)), np.empty(n)
    kernel.geometry_runs(Cn, X, G, ok)
    for j in range(n):
        s = tuple(X[:, j]) + tuple(tau[:, j])
        ax, ay, status = kernel.accel(Cn[:, j].copy(), *s)
        assert int(A[2, j]) == status
        if status == 0:
            assert (A[0, j], A[1, j]) == (ax, ay)
        assert tuple(Xr[:, j]) + (int(st[j]),) == kernel.rk4(Cn[:, j].copy(), *s, 5e-4)
        status, g = kernel.geometry(Cn[:, j].copy(), X[0, j], X[1, j])
        assert (ok[j] == 1.0) == (status == 0) and tuple(G[:, j]) == g
    assert int(A[2, 3]) == kernel.UNREACHABLE == int(A[2, 7]) and ok[3] == 0.0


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


@pytest.mark.parametrize('n', [1, kernel.VECTOR_MIN_RUNS])
def test_a_plant_at_a_stop_holds_the_position_at_rest(n):
    plant = Plant(RIG)
    S = plant._S.copy()
    S[kernel.S_VX] = 500.0                # flung out of the workspace within the tick
    Z = np.tile(S[:, None], (1, n)).copy()
    Cn = np.tile(C[:, None], (1, n)).copy()
    stop = kernel.step_runs(Cn, Z, np.zeros((3, n)), 5e-4, 1)
    assert stop.all()
    held = plant._S.copy()
    for j in range(n):
        assert tuple(Z[:, j]) == tuple(held)          # where it was, at rest, same geometry and angles
    assert kernel.plant_tick(C, S, 0.0, 0.0, 0.0)[0] and tuple(S) == tuple(held)


def test_step_runs_is_the_scalar_plant_per_run():
    rnd = random.Random(2)
    n = 2 * kernel.VECTOR_MIN_RUNS + 3
    plants = [Plant(RIG) for _ in range(n)]
    Cn = np.tile(C[:, None], (1, n)).copy()
    Z = np.array([p._S for p in plants]).T.copy()
    for _ in range(100):
        tau = np.array([[rnd.uniform(-0.5, 0.5) for _ in range(n)] for _ in range(3)])
        stop = kernel.step_runs(Cn, Z, tau, 5e-4, 1)
        for j, p in enumerate(plants):
            info = p.step(tuple(tau[:, j]))
            assert info.at_stop == stop[j]
            assert tuple(p._S) == tuple(Z[:, j])


def test_no_fast_math_and_no_fused_multiply_add():
    for f in (kernel.accel, kernel.rk4, kernel.plant_tick, kernel.step_runs, kernel.accel_runs, kernel.rk4_runs,
              kernel.plant_runs, kernel.geometry_runs, kernel._accelerations, kernel._leg_terms, kernel.tick_runs):
        assert not f.targetoptions.get('fastmath')
        assert type(f._cache).__name__ == 'FunctionCache'    # cache=True
    assert kernel._JIT == dict(cache=True, error_model='numpy', nogil=True)
    # the cached machine code cannot be inspected: compile the same functions with the same options
    from numba import njit
    n = 16
    Cn, X, tau = _batch(n, 5)
    for fn, args in ((kernel.accel.py_func, (C, *_states(1)[0])),
                     (kernel._accelerations.py_func, (Cn, X, tau, np.zeros((3, n)), np.empty((3, n))))):
        fresh = njit(**dict(kernel._JIT, cache=False))(fn)
        fresh(*args)
        sig = fresh.signatures[0]
        ir = fresh.inspect_llvm(sig)
        assert ' fast ' not in ir and ' contract ' not in ir and 'fmuladd' not in ir
        asm = fresh.inspect_asm(sig).lower()
        if fn is kernel.accel.py_func:
            # the only fused operations: _tanh's explicit fma (11 an evaluation, three legs)
            assert ir.count('call double @llvm.fma.f64') == 33
        else:
            assert 'vfmadd' not in asm and 'vfmsub' not in asm and 'vfnmadd' not in asm


def _vector_registers(asm: str) -> bool:
    """The machine code works on 256-bit (AVX2) or 512-bit (AVX-512) vector registers."""
    return 'ymm' in asm or 'zmm' in asm


def test_the_passes_over_the_runs_are_vectorised():
    """Compiled for the CPU's vectors where it has AVX2: eq. 28 divides four runs an instruction
    (ymm registers), eight on AVX-512 (zmm).  (A branch in a pass, e.g. a short-circuit ``or``,
    silently turns this off: the floats stay the same, the ensemble gets twice slower.)"""
    from numba import njit
    flags = Path('/proc/cpuinfo').read_text() if Path('/proc/cpuinfo').exists() else ''
    if ' avx2' not in flags:
        pytest.skip('no AVX2 on this CPU')
    n = 16
    Cn, X, tau = _batch(n, 6)
    for fn, args in ((kernel._accelerations.py_func, (Cn, X, tau, np.zeros((3, n)), np.empty((3, n)))),
                     (kernel._coulomb_arguments.py_func, (Cn, X, np.empty((3, n)))),
                     (kernel._tanh_rows.py_func, (np.linspace(-30.0, 30.0, 3 * n).reshape(3, n),)),
                     (kernel._geometry_leg.py_func, (Cn, X, np.empty((12, n)), np.empty((3, n)), 1))):
        fresh = njit(**dict(kernel._JIT, cache=False))(fn)
        fresh(*args)
        asm = fresh.inspect_asm(fresh.signatures[0]).lower()
        assert re.search(r'vdivpd\s+%[yz]mm', asm), fn.__name__      # a division of 4 or 8 runs
    stop = np.zeros(n, dtype=np.bool_)
    for fn, args in ((kernel._at_stop.py_func, (Cn, X, np.zeros(n, dtype=np.bool_), np.ones((12, n)), np.ones(n), stop)),
                     (kernel._take_where_moving.py_func, (np.zeros((kernel.N_STATE, n)), 7, np.ones((12, n)), 0, stop,
                                                          False))):
        fresh = njit(**dict(kernel._JIT, cache=False))(fn)
        fresh(*args)
        assert _vector_registers(fresh.inspect_asm(fresh.signatures[0]).lower()), fn.__name__


def _tanh_inputs():
    rng = np.random.default_rng(0)
    n = 1_000_000
    edges = []
    for b in (1.0, 22.0, 2.0 ** -55, 0.5 * 0.6931471805599453, 0.75 * 0.6931471805599453, 0.5, 0.25):
        for direction in (0.0, 100.0):
            v = b
            for _ in range(40):
                edges += [v, -v]
                v = np.nextafter(v, direction)
    return np.concatenate([rng.uniform(-1.0, 1.0, n), rng.uniform(-25.0, 25.0, n), rng.standard_cauchy(n),
                           10.0 ** rng.uniform(-20.0, 2.0, n) * rng.choice([-1.0, 1.0], n),
                           [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 2.2e-308, 1e300], edges])


def _compiled_tanh(X):
    """kernel._tanh of every element of ``X``, compiled (a loop of it, as the passes have it)."""
    from numba import njit
    tanh = kernel._tanh

    @njit
    def loop(X, out):
        for i in range(X.shape[0]):
            out[i] = tanh(X[i])

    out = np.empty_like(X)
    loop(X, out)
    return out


def _same_bits(a, b):
    """Element by element: the same IEEE bits, or both NaN."""
    return (a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))


def test_the_plants_tanh_is_the_c_librarys_bit_for_bit():
    """kernel._tanh is glibc's tanh (fdlibm's over its FMA-compiled expm1) operation for operation:
    on glibc 2.36 on x86-64 with FMA it gives that libm's bits for every input (4e8 random inputs
    and the branch edges compared once, 2026-12-20); elsewhere the C library differs, not _tanh."""
    import platform
    from numba import njit
    flags = Path('/proc/cpuinfo').read_text() if Path('/proc/cpuinfo').exists() else ''
    if platform.machine() != 'x86_64' or platform.libc_ver() != ('glibc', '2.36') or ' fma' not in flags:
        pytest.skip('the operations are those of glibc 2.36 on x86-64 with FMA')

    @njit
    def libm(X, out):
        for i in range(X.shape[0]):
            out[i] = math.tanh(X[i])

    X = _tanh_inputs()
    a, b = _compiled_tanh(X), np.empty_like(X)
    libm(X, b)
    same = _same_bits(a, b)
    assert same.all(), [(float(x), float(u), float(v)) for x, u, v in zip(X[~same][:5], a[~same][:5], b[~same][:5])]


def test_the_plants_tanh_as_python_is_its_compiled_form():
    """NUMBA_DISABLE_JIT=1: an exactly rounded fma from fractions and struct bit casts."""
    code = ('import json, numpy as np\n'
            'from pprobot_model import kernel\n'
            'rng = np.random.default_rng(4)\n'
            'X = np.concatenate([rng.uniform(-25, 25, 400), 10.0 ** rng.uniform(-18, 1.5, 400) * rng.choice([-1, 1], 400),'
            ' [0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 22.0, 2.0 ** -55]])\n'
            'print(json.dumps([[float(x).hex(), float(kernel._tanh(float(x))).hex()] for x in X]))\n')
    env = dict(os.environ, NUMBA_DISABLE_JIT='1')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    pairs = json.loads(proc.stdout)
    X = np.array([float.fromhex(x) for x, _ in pairs])
    python = np.array([float.fromhex(y) for _, y in pairs])
    assert len(X) == 809 and _same_bits(python, _compiled_tanh(X)).all()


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


# --- the ensemble tick ---------------------------------------------------------------------------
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




def _run(fn, base, ticks=60):
    """Runs tick_runs (``fn``) beside the scalar classes; asserts equality every tick (twice the
    configurations: enough runs for the plant's vectorised passes)."""
    cfgs = _configs(base) * 2
    assert len(cfgs) >= kernel.VECTOR_MIN_RUNS
    n = len(cfgs)
    rig = base.rig
    plants = [Plant(rig) for _ in cfgs]
    P = PlantArrays.from_rigs([rig] * n)
    K = law_constants(cfgs, T)
    Z = np.array([p._S for p in plants]).T.copy()
    last_q, theta_dot, z, zj = np.zeros((3, n)), np.zeros((3, n)), np.zeros((2, n)), np.zeros((3, n))
    vel = [VelocityEstimator(c.filter_cutoff_hz) for c in cfgs]
    pid = [VisualPID(c) for c in cfgs]
    jpid = [JointPID(c) for c in cfgs]
    rnd = random.Random(3)
    ids = np.arange(n)
    xr = np.array([[70.0] * n, [60.0] * n])
    thr = np.ascontiguousarray(np.array([p.theta() for p in plants]).T + 0.01)
    sp_ok = np.ones(n, dtype=bool)
    peak, stops, tail, X_log = np.zeros((3, n)), np.zeros(n, dtype=np.int64), np.zeros((3, n)), np.zeros((1, 2, n))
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
           Z, last_q, theta_dot, z, zj, P.C, T, 1, tau, seen, peak, stops, tail, True, X_log, 0, 1, False)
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
            assert tuple(plants[j]._S) == tuple(Z[:, j])
            assert (X_log[0, 0, j], X_log[0, 1, j]) == plants[j].state[:2]
    assert seen.all() and (peak > 0).all()


def test_a_compiled_tick_is_the_scalar_controller_and_plant(base):
    _run(tick_runs, base)


def test_the_python_of_the_kernel_is_the_same_tick(base):
    _run(tick_runs.py_func, base, ticks=35)


def test_ticks_in_one_call_are_the_same_ticks_one_by_one(base):
    cfgs = _configs(base) * 2
    n = len(cfgs)
    rig = base.rig
    P = PlantArrays.from_rigs([rig] * n)
    K = law_constants(cfgs, T)
    plants = [Plant(rig) for _ in cfgs]
    rnd = random.Random(8)
    fixed = dict(ids=np.arange(n), xr=np.array([[70.0] * n, [60.0] * n]),
                 thr=np.ascontiguousarray(np.array([p.theta() for p in plants]).T + 0.01),
                 sp_ok=np.ones(n, dtype=bool), S_ok=np.ones(n, dtype=bool),
                 latest=np.array([[64.0 + rnd.gauss(0, 2) for _ in range(n)], [64.0 + rnd.gauss(0, 2) for _ in range(n)]]))
    Ps = [PseudoInverses(jacobian_from_angles(c.belief.proximal_m, p.theta(), p.alpha())) for c, p in zip(cfgs, plants)]
    Sp = np.array([[list(r) for r in Pi.S_pinv] for Pi in Ps]).transpose(1, 2, 0).copy()
    STp = np.array([[list(r) for r in Pi.ST_pinv] for Pi in Ps]).transpose(1, 2, 0).copy()

    def state():
        return dict(Z=np.array([p._S for p in plants]).T.copy(), last_q=np.zeros((3, n)), theta_dot=np.zeros((3, n)),
                    z=np.zeros((2, n)), zj=np.zeros((3, n)), peak=np.zeros((3, n)), stops=np.zeros(n, dtype=np.int64),
                    tail=np.zeros((3, n)), X_log=np.zeros((40, 2, n)))

    def call(s, first, k0, ticks):
        f = fixed
        return tick_runs(first, T, K, P.inc_quantum, P.tau_max, f['ids'], f['xr'], f['thr'], f['sp_ok'], f['S_ok'],
                         f['latest'], Sp, STp, s['Z'], s['last_q'], s['theta_dot'], s['z'], s['zj'], P.C, T, 1,
                         np.empty((3, n)), np.empty(n, dtype=bool), s['peak'], s['stops'], s['tail'], True,
                         s['X_log'], k0, ticks, False)
    one, many = state(), state()
    for k in range(40):
        assert call(one, k == 0, k, 1)[0] == 1
    assert call(many, True, 0, 1)[0] == 1 and call(many, False, 1, 39)[0] == 39
    for key in one:
        assert np.array_equal(one[key], many[key]), key
    assert np.isfinite(one['X_log']).all() and len(np.unique(one['X_log'][:, 0, 0])) > 30


def test_law_constants_refuse_an_unknown_saturation(base):
    c = dataclasses.replace(base.controller, saturation='cubic')
    with pytest.raises(ValueError, match='saturation.function'):
        law_constants([c], T)
    K = law_constants([base.controller.replace(velocity__filter_cutoff_hz=40.0)], T)
    assert K.shape == (N_LAW, 1) and K[25, 0] == 1.0 - math.exp(-2.0 * math.pi * 40.0 * T)


def test_the_compiled_exposure_is_camera_project_xy_bit_for_bit():
    """kernel._exposure writes eq. 30 out again (compiled code cannot call camera.py): the same
    operations, so the same floats as camera.project_xy, the rotation beta != 0 included; its
    flags and its noise as run_ensemble's numpy had them."""
    from pprobot_model.camera import camera_terms, project_xy
    rnd = random.Random(9)
    rigs = [RIG.replace(**{'camera.rotation_rad': b}) for b in (0.0, 0.07, -0.3, 1.2)] * 8
    n = len(rigs)
    terms = np.array([camera_terms(r) for r in rigs]).T.copy()
    Z = np.zeros((kernel.N_STATE, n))
    Z[kernel.S_X] = [rnd.uniform(-0.1, 0.1) for _ in range(n)]
    Z[kernel.S_Y] = [rnd.uniform(-0.1, 0.1) for _ in range(n)]
    Z[kernel.S_X, 5] = math.nan
    ids = np.arange(n)[::-1].copy()                     # active run j is original run ids[j]
    xr = np.full((2, n), 64.0)
    xr[0, ids[3]] = 1e6                                  # run 3 is far from its set-point
    noise = np.array([0.0, 0.4] * (n // 2))
    draws = np.array([[[rnd.gauss(0, 1) for _ in range(n)] for _ in range(2)] for _ in range(3)])
    for fn in (kernel._exposure, kernel._exposure.py_func):
        meas = np.full((3, 2, n), np.nan)
        latest = np.zeros((2, n))
        flag = np.zeros(n, dtype=np.int64)
        fn(Z, terms, ids, xr, noise, draws, meas, 2, 200.0, True, latest, flag)
        u, v = project_xy(terms, Z[kernel.S_X], Z[kernel.S_Y])
        u = np.where(noise > 0.0, u + draws[2, 0], u)
        v = np.where(noise > 0.0, v + draws[2, 1], v)
        np.testing.assert_array_equal(meas[2][:, ids], np.stack([u, v]))
        np.testing.assert_array_equal(latest, np.stack([u, v]))
        assert np.isnan(meas[:2]).all()
        expect = np.zeros(n, dtype=np.int64)
        expect[3], expect[5] = kernel.FLAG_DIVERGED, kernel.FLAG_NON_FINITE
        assert flag.tolist() == expect.tolist()


def test_the_compiled_absolute_sample_is_the_scalar_pseudo_inverses():
    """kernel._absolute_sample: S from the quantised, wrapped angles and its pseudo-inverses, the
    floats of control_law.PseudoInverses; a near-singular S is refused and counted."""
    from pprobot_model.control_law import SingularityError
    from pprobot_model.plant import _wrap, quantise
    n = 6
    plants = [Plant(RIG) for _ in range(n)]
    rnd = random.Random(2)
    for p in plants[1:]:
        for _ in range(40):
            p.step((rnd.uniform(-0.3, 0.3), rnd.uniform(-0.3, 0.3), rnd.uniform(-0.3, 0.3)))
    Z = np.array([p._S for p in plants]).T.copy()
    counts = RIG['encoders.absolute_counts_per_rev']
    q = np.full(n, 2.0 * math.pi / counts)
    Lc = np.array([[RIG.L] * n] * 3)
    min_cond = np.array([1e-6] * (n - 1) + [2.0])       # the last run refuses every S
    for fn in (kernel._absolute_sample, kernel._absolute_sample.py_func):
        S_ok, Sp, STp = np.zeros(n, dtype=bool), np.zeros((2, 3, n)), np.zeros((3, 2, n))
        min_sin, faults = np.full(n, np.inf), np.zeros(n, dtype=np.int64)
        fn(Z, q, Lc, min_cond, S_ok, Sp, STp, min_sin, faults)
        for j in range(n):
            al = [math.atan2(Z[kernel.S_G + 6 + i, j], Z[kernel.S_G + 9 + i, j]) for i in range(3)]
            th = [_wrap(quantise(Z[kernel.S_TH + i, j], counts)) for i in range(3)]
            alq = [_wrap(quantise(a, counts)) for a in al]
            assert min_sin[j] == min(abs(math.sin(a)) for a in al)
            S = jacobian_from_angles((RIG.L,) * 3, th, alq)
            try:
                pinv = PseudoInverses(S, min_cond[j])
            except SingularityError:
                assert not S_ok[j] and faults[j] == 1
                continue
            assert S_ok[j] and faults[j] == 0
            assert tuple(tuple(r) for r in STp[:, :, j]) == pinv.ST_pinv
            assert tuple(tuple(r) for r in Sp[:, :, j]) == pinv.S_pinv
        assert not S_ok[n - 1]
