"""pprobot_model.rig: the documented geometry (docs/ARCHITECTURE.md §5 conventions), every value of
config/rig.yaml and nothing else, the leg inertia of uniform rods by hand, and the refusals."""
import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from pprobot_model.params import ParameterError
from pprobot_model.rig import RIG_PARAMS, Rig, default_rig_file

ROOT = Path(__file__).resolve().parents[2]
RIG = Rig.default()


def flat(d, prefix=''):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat(v, f'{prefix}{k}.'))
        else:
            out[prefix + k] = v
    return out


def test_given_the_default_rig_then_it_holds_exactly_the_values_of_config_rig_yaml():
    doc = yaml.safe_load((ROOT / 'config' / 'rig.yaml').read_text())
    values = flat(doc['/**']['ros__parameters'])
    assert set(values) == {s.name for s in RIG_PARAMS}
    for name, value in values.items():
        got = RIG[name]
        assert (list(got) if isinstance(got, tuple) else got) == pytest.approx(value), name
    assert default_rig_file().resolve() == (ROOT / 'config' / 'rig.yaml').resolve()


def test_given_the_base_then_an_equilateral_triangle_of_side_d_centred_at_the_origin():
    A = RIG.base
    assert RIG.d == 0.40 and RIG.L == 0.15
    for i, j in itertools.combinations(range(3), 2):
        assert np.linalg.norm(A[i] - A[j]) == pytest.approx(0.40, rel=1e-14)
    np.testing.assert_allclose(A.mean(axis=0), 0.0, atol=1e-15)
    angles = np.degrees(np.arctan2(A[:, 1], A[:, 0])) % 360
    np.testing.assert_allclose(angles, [90.0, 210.0, 330.0], atol=1e-12)
    np.testing.assert_allclose(A[0], (0.0, 0.40 / math.sqrt(3)), atol=1e-15)
    assert RIG.base_xy == tuple(map(tuple, A.tolist()))
    with pytest.raises(ValueError):
        A[0, 0] = 1.0                              # read-only
    assert RIG.mode == (1, 1, 1)


def test_given_uniform_rods_then_the_leg_inertia_is_that_of_rods_about_their_ends_plus_the_rotor():
    """Rods of mass m, length L: m L^2/3 about an end, the distal one's centre at L/2 from the
    elbow; the rotor reflected through 3.6:1. By hand: lambda = m1 L^2/3 + m2 L^2 + m2 L^2/3 + J N^2,
    beta = m2 L^2/2, gamma = m2 L^2/3."""
    L2 = 0.15 ** 2
    lam, beta, gam = RIG.leg_inertia
    assert gam == pytest.approx(0.10 * L2 / 3, rel=1e-12)                 # 7.5e-4
    assert beta == pytest.approx(0.10 * L2 / 2, rel=1e-12)                # 1.125e-3
    assert lam == pytest.approx(0.15 * L2 / 3 + 0.10 * L2 + 0.10 * L2 / 3 + 1.5e-5 * 3.6 ** 2, rel=1e-12)
    assert lam == pytest.approx(4.3194e-3, rel=1e-12)
    # a massless rotor leaves the rods only
    lam0, _, _ = Rig.default(drive__rotor_inertia_kgm2=0.0).leg_inertia
    assert lam - lam0 == pytest.approx(1.944e-4, rel=1e-12)


@pytest.mark.parametrize('overrides, name', [
    ({'geometry__link_length_m': 0.11}, 'geometry.link_length_m'),      # 2L = 0.22 <= d/sqrt3 = 0.231
    ({'geometry__link_length_m': 0.20}, 'geometry.link_length_m'),      # 2L = d
    ({'camera__marker_level': 20.0}, 'camera.marker_level'),
    ({'geometry__working_mode': [1, 0, 1]}, 'geometry.working_mode'),
    ({'links__distal_mass_kg': 0.0}, 'links.distal_mass_kg'),
    ({'load__active_torque_nm': [0.0, 0.0]}, 'load.active_torque_nm'),
])
def test_given_an_impossible_rig_then_the_error_names_the_parameter(overrides, name):
    with pytest.raises(ParameterError) as info:
        Rig.default(**overrides)
    assert str(info.value).startswith(name)


def test_given_the_limits_of_the_geometry_then_just_inside_is_accepted():
    circumradius = 0.40 / math.sqrt(3)
    assert Rig.default(geometry__link_length_m=circumradius / 2 + 1e-6).L > circumradius / 2
    assert Rig.default(geometry__link_length_m=0.2 - 1e-6).L < 0.2


def test_given_replace_then_a_changed_copy_and_the_original_unchanged():
    other = RIG.replace(camera__rotation_rad=0.1, geometry__base_side_m=0.42)
    assert other['camera.rotation_rad'] == 0.1 and RIG['camera.rotation_rad'] == 0.0
    assert np.linalg.norm(other.base[0] - other.base[1]) == pytest.approx(0.42)
    with pytest.raises(dataclasses.FrozenInstanceError):
        RIG.L = 0.2


def test_given_a_file_with_a_misspelt_rig_name_then_refused(tmp_path):
    bad = tmp_path / 'overlay.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    camera:\n      scale_px_per_mm: 0.6\n')
    with pytest.raises(ParameterError, match='camera.scale_px_per_mm'):
        Rig.from_file(default_rig_file(), bad)
    good = tmp_path / 'good.yaml'
    good.write_text('/**:\n  ros__parameters:\n    camera:\n      scale_px_per_m: 650.0\n')
    assert Rig.from_file(default_rig_file(), good)['camera.scale_px_per_m'] == 650.0
