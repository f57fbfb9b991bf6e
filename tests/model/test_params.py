"""Parameter schemas, the Rig and controller configurations, and ROS parameter-file loading."""

import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pprobot_model import RIG_PARAMS, ControllerConfig, ParameterError, ParamSpec, Rig
from pprobot_model.control_law import CONTROLLER_PARAMS
from pprobot_model.params import (flatten, iter_sections, load_params_file, merge_params_files,
                                  node_key_matches, read_params_tree, validate_params)
from pprobot_model.reference import ReferenceConfig
from pprobot_model.rig import default_rig_file

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'


def controller_params():
    return merge_params_files([CONFIG / 'rig.yaml', CONFIG / 'controller.yaml'], 'controller')


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# --- the rig -------------------------------------------------------------------------------------------------
def test_given_the_default_rig_then_it_has_the_documented_geometry():
    rig = Rig.default()
    assert rig.L == 0.15 and rig.d == 0.40 and rig.mode == (1, 1, 1)
    assert rig.base.shape == (3, 2)
    np.testing.assert_allclose(rig.base.mean(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(rig.base - np.roll(rig.base, 1, axis=0), axis=1), 0.40, rtol=1e-14)
    np.testing.assert_allclose(np.degrees(np.arctan2(rig.base[:, 1], rig.base[:, 0])) % 360, [90, 210, 330])
    assert not rig.base.flags.writeable
    assert default_rig_file().is_file()


def test_given_the_packaged_and_repository_rig_files_then_they_give_the_same_rig():
    assert Rig.from_file(CONFIG / 'rig.yaml').params == Rig.default().params


@pytest.mark.parametrize('override, name, words', [
    ({'links__proximal_mass_kg': -0.1}, 'links.proximal_mass_kg', '-0.1'),
    ({'links__distal_mass_kg': 0.0}, 'links.distal_mass_kg', 'outside'),
    ({'geometry__link_length_m': 0.2}, 'geometry.link_length_m', '2L < d'),
    ({'geometry__link_length_m': 0.25}, 'geometry.link_length_m', '2L < d'),
    ({'geometry__link_length_m': 0.1}, 'geometry.link_length_m', 'circumradius'),
    ({'geometry__working_mode': [1, 0, 1]}, 'geometry.working_mode', 'not one of'),
    ({'geometry__working_mode': [1, 1]}, 'geometry.working_mode', 'expected 3 values'),
    ({'load__active_torque_nm': [0.1, 0.2]}, 'load.active_torque_nm', 'expected 3 values'),
    ({'camera__rotation_rad': 4.0}, 'camera.rotation_rad', 'outside'),
    ({'camera__scale_px_per_m': math.nan}, 'camera.scale_px_per_m', 'finite'),
    ({'camera__marker_level': 10.0}, 'camera.marker_level', 'brighter'),
    ({'encoders__incremental_counts_per_rev': 7200.5}, 'encoders.incremental_counts_per_rev', 'integer'),
    ({'timing__control_period_s': 0.0}, 'timing.control_period_s', 'outside'),
    ({'links__proximal_mass_kg': True}, 'links.proximal_mass_kg', 'number'),
    ({'links__proximal_mass_kg': '0.1'}, 'links.proximal_mass_kg', 'number'),
    ({'initial__end_effector_m': 'origin'}, 'initial.end_effector_m', 'list'),
])
def test_given_a_bad_rig_value_then_it_is_refused_with_a_message_naming_the_parameter(override, name, words):
    with pytest.raises(ParameterError) as info:
        Rig.default(**override)
    assert isinstance(info.value, ValueError)
    assert info.value.name == name
    assert str(info.value).startswith(f'{name}: ')
    assert words in str(info.value)


def test_given_an_unknown_rig_parameter_then_it_is_refused():
    with pytest.raises(ParameterError, match=r'^links\.extra_mass_kg: unknown parameter'):
        Rig.default(links__extra_mass_kg=0.1)


def test_given_a_missing_rig_parameter_then_it_is_refused_by_name():
    params = dict(Rig.default().params)
    del params['friction.active_viscous_nms']
    with pytest.raises(ParameterError, match=r'^friction\.active_viscous_nms: missing'):
        Rig(params)


def test_given_an_int_for_a_float_then_it_is_accepted_as_float_and_a_whole_float_for_an_int():
    rig = Rig.default(links__proximal_mass_kg=1, encoders__incremental_counts_per_rev=3600.0,
                      load__active_torque_nm=[0, 1, 0])
    assert rig['links.proximal_mass_kg'] == 1.0 and type(rig['links.proximal_mass_kg']) is float
    assert rig['encoders.incremental_counts_per_rev'] == 3600
    assert type(rig['encoders.incremental_counts_per_rev']) is int
    assert rig['load.active_torque_nm'] == (0.0, 1.0, 0.0)
    assert all(type(v) is float for v in rig['load.active_torque_nm'])


def test_given_a_numpy_array_for_a_float_array_then_it_is_accepted():
    rig = Rig.default(load__active_torque_nm=np.array([0.1, 0.0, -0.1]))
    assert rig['load.active_torque_nm'] == (0.1, 0.0, -0.1)


def test_given_replace_then_a_new_rig_changes_only_that_parameter():
    rig = Rig.default()
    other = rig.replace(camera__rotation_rad=0.1)
    assert other['camera.rotation_rad'] == 0.1 and rig['camera.rotation_rad'] == 0.0
    changed = {k for k in rig.params if rig.params[k] != other.params[k]}
    assert changed == {'camera.rotation_rad'}


def test_given_every_rig_spec_then_it_has_a_unit_in_its_description():
    for spec in RIG_PARAMS + CONTROLLER_PARAMS:
        assert spec.description.rstrip().endswith(']'), spec.name


# --- the controller -------------------------------------------------------------------------------------------
def test_given_the_controller_files_then_the_config_holds_the_papers_gains():
    cfg = ControllerConfig.from_params(controller_params())
    assert cfg.kp == (0.22, 0.22) and cfg.ki == (0.176, 0.156) and cfg.kd == (0.004, 0.004)
    assert cfg.saturation == 'tanh' and cfg.link_length_m == 0.15 and cfg.rotation_rad == 0.0
    assert ControllerConfig.from_params(cfg.to_params()) == cfg


@pytest.mark.parametrize('change, name, words', [
    ({'gains.kp': [math.nan, 0.2]}, 'gains.kp', 'finite'),
    ({'gains.kp': [0.2]}, 'gains.kp', 'expected 2 values, got 1'),
    ({'gains.kd': [0.004, 0.004, 0.004]}, 'gains.kd', 'expected 2 values, got 3'),
    ({'gains.kp': [0.0, 0.2]}, 'gains.kp', 'outside'),
    ({'gains.ki': [-0.1, 0.2]}, 'gains.ki', 'outside'),
    ({'gains.kd': [math.inf, 0.004]}, 'gains.kd', 'finite'),
    ({'saturation.function': 'sigmoid'}, 'saturation.function', 'not one of'),
    ({'saturation.epsilon_px': 0.0}, 'saturation.epsilon_px', 'outside'),
    ({'limits.min_jacobian_conditioning': 1.0}, 'limits.min_jacobian_conditioning', 'outside'),
    ({'gains.kp': [True, 0.2]}, 'gains.kp', 'number'),
])
def test_given_a_bad_controller_value_then_it_is_refused_with_a_message_naming_the_parameter(change, name, words):
    params = controller_params()
    params.update(change)
    with pytest.raises(ParameterError) as info:
        ControllerConfig.from_params(params)
    assert info.value.name == name
    assert str(info.value).startswith(f'{name}: ') and words in str(info.value)


def test_given_a_missing_controller_parameter_then_it_is_refused_by_name():
    params = controller_params()
    del params['gains.kd']
    with pytest.raises(ParameterError, match=r'^gains\.kd: missing'):
        ControllerConfig.from_params(params)


def test_given_replace_with_a_bad_value_then_the_config_is_refused_and_the_old_one_kept():
    cfg = ControllerConfig.from_params(controller_params())
    assert cfg.replace(gains__kp=[0.3, 0.3]).kp == (0.3, 0.3)
    with pytest.raises(ParameterError, match='^gains.kp'):
        cfg.replace(gains__kp=[0.3])
    assert cfg.kp == (0.22, 0.22)


def test_given_a_reference_with_an_unknown_kind_then_it_is_refused():
    with pytest.raises(ParameterError, match='^kind: '):
        ReferenceConfig.from_params({'kind': 'sine', 'centre_px': [64, 64], 'amplitude_px': [1, 1],
                                     'frequency_hz': [1, 1], 'step_time_s': 0.0})


# --- ParamSpec ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize('spec, value, expected', [
    (ParamSpec('a', 'float', 'a [m]', 0.0, 1.0), 1, 1.0),
    (ParamSpec('a', 'float', 'a [m]', 0.0, 1.0), 0.0, 0.0),
    (ParamSpec('a', 'int', 'a [-]', 1), 3.0, 3),
    (ParamSpec('a', 'bool', 'a [-]'), False, False),
    (ParamSpec('a', 'str', 'a [-]', choices=('x', 'y')), 'y', 'y'),
    (ParamSpec('a', 'float[]', 'a [m]', length=2), (1, 2.5), (1.0, 2.5)),
    (ParamSpec('a', 'int[]', 'a [-]', choices=(-1, 1)), [1, -1, 1], (1, -1, 1)),
])
def test_given_valid_values_then_validate_converts_them(spec, value, expected):
    out = spec.validate(value)
    assert out == expected and type(out) is type(expected)


@pytest.mark.parametrize('spec, value, words', [
    (ParamSpec('a', 'float', 'a [m]', 0.0, 1.0, low_open=True), 0.0, '(0, 1]'),
    (ParamSpec('a', 'float', 'a [m]', 0.0, 1.0, high_open=True), 1.0, '[0, 1)'),
    (ParamSpec('a', 'float', 'a [m]'), True, 'expected a number'),
    (ParamSpec('a', 'int', 'a [-]'), False, 'expected a number'),
    (ParamSpec('a', 'bool', 'a [-]'), 1, 'true or false'),
    (ParamSpec('a', 'str', 'a [-]'), 3, 'string'),
    (ParamSpec('a', 'float[]', 'a [m]'), 'ab', 'list'),
    (ParamSpec('a', 'float', 'a [m]'), -math.inf, 'finite'),
])
def test_given_invalid_values_then_validate_refuses_them_by_name(spec, value, words):
    with pytest.raises(ParameterError) as info:
        spec.validate(value)
    assert str(info.value).startswith('a: ') and words in str(info.value)


def test_given_unknown_names_then_validate_params_refuses_unless_allowed():
    specs = [ParamSpec('a', 'float', 'a [m]')]
    with pytest.raises(ParameterError, match='^b: unknown'):
        validate_params(specs, {'a': 1.0, 'b': 2.0})
    assert validate_params(specs, {'a': 1.0, 'b': 2.0}, allow_unknown=True) == {'a': 1.0}


def test_given_nested_parameters_then_flatten_gives_dotted_names():
    assert flatten({'a': {'b': 1, 'c': {'d': [1, 2]}}, 'e': 'x'}) == {'a.b': 1, 'a.c.d': [1, 2], 'e': 'x'}


# --- parameter files -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize('pattern', ['/**', '/**/plant', '/pprobot/plant', 'pprobot/plant', '/pprobot/*',
                                     '/*/plant', '/pprobot/**', '/**/pprobot/plant', '/**/*'])
def test_given_a_section_matching_the_plant_then_it_is_read(tmp_path, pattern):
    path = write(tmp_path, 'p.yaml', f'''
        {pattern}:
          ros__parameters:
            links: {{proximal_mass_kg: 0.3}}
        ''')
    assert load_params_file(path, 'plant') == {'links.proximal_mass_kg': 0.3}


@pytest.mark.parametrize('pattern', ['/**/controller', 'controller', '/other/plant', '/pprobot/plant/x',
                                     '/pprobot/plantx', '/*', '/*/*/plant', '/other/*', '/**/other/*'])
def test_given_a_section_for_another_node_then_it_is_ignored(tmp_path, pattern):
    path = write(tmp_path, 'p.yaml', f'''
        {pattern}:
          ros__parameters:
            x: 1
        ''')
    assert load_params_file(path, 'plant') == {}


def test_given_a_bare_node_name_then_it_matches_the_node_in_the_root_namespace(tmp_path):
    path = write(tmp_path, 'p.yaml', '''
        plant:
          ros__parameters:
            x: 1
        ''')
    assert load_params_file(path, 'plant', namespace='/') == {'x': 1}


def test_given_nested_namespace_keys_then_like_rcl_they_form_the_section_key(tmp_path):
    """rcl reads ``pprobot: {plant: {ros__parameters: ...}}`` as the section ``pprobot/plant``."""
    path = write(tmp_path, 'p.yaml', '''
        pprobot:
          plant:
            ros__parameters:
              x: 1
          controller:
            ros__parameters:
              x: 2
        ''')
    assert load_params_file(path, 'plant') == {'x': 1}
    assert list(iter_sections(read_params_tree(path))) == [('pprobot/plant', {'x': 1}),
                                                            ('pprobot/controller', {'x': 2})]


@pytest.mark.parametrize('key, fqn, matches', [
    ('/**', '/a/b/c', True), ('**', '/a', True), ('/a/**/c', '/a/c', True), ('/a/**/c', '/a/b/x/c', True),
    ('/a/*/c', '/a/c', False), ('/a/*', '/a/b/c', False), ('/a/**', '/a/b/c', True), ('b/c', '/b/c', True),
    ('c', '/b/c', False), ('/**/c', '/b/cc', False),
])
def test_given_rcl_wildcards_then_star_is_one_segment_and_double_star_any_number(key, fqn, matches):
    assert node_key_matches(key, fqn) is matches


def test_given_a_bare_node_name_then_like_rcl_it_does_not_match_a_namespaced_node(tmp_path):
    path = write(tmp_path, 'p.yaml', '''
        plant:
          ros__parameters:
            x: 1
        ''')
    assert load_params_file(path, 'plant', namespace='/pprobot') == {}


def test_given_several_matching_sections_then_they_merge_in_file_order_later_winning(tmp_path):
    path = write(tmp_path, 'p.yaml', '''
        /**/plant:
          ros__parameters:
            x: 2
            y: 2
        /**:
          ros__parameters:
            x: 1
        /pprobot/plant:
          ros__parameters:
            y: 3
            z: {a: 4}
        ''')
    assert load_params_file(path, 'plant') == {'x': 1, 'y': 3, 'z.a': 4}


def test_given_several_files_then_merge_params_files_lets_later_files_win(tmp_path):
    a = write(tmp_path, 'a.yaml', '''
        /**:
          ros__parameters:
            x: 1
            y: 1
        ''')
    b = write(tmp_path, 'b.yaml', '''
        /**/plant:
          ros__parameters:
            y: 2
        /**/controller:
          ros__parameters:
            x: 9
        ''')
    assert merge_params_files([a, b], 'plant') == {'x': 1, 'y': 2}
    assert merge_params_files([b, a], 'plant') == {'x': 1, 'y': 1}
    assert merge_params_files([a, b], 'controller') == {'x': 9, 'y': 1}


def test_given_a_node_section_and_a_later_slash_star_star_then_rcl_ranks_the_first_seen_key_first(tmp_path):
    """rcl gathers the sections per node key in the order each key first appears across the
    files; checked against rclpy itself (a node given a.yaml b.yaml: x = 2, y = 3; c.yaml b.yaml:
    x = 3)."""
    a = write(tmp_path, 'a.yaml', '''
        /**:
          ros__parameters: {x: 1, y: 1}
        /**/controller:
          ros__parameters: {x: 2}
        ''')
    b = write(tmp_path, 'b.yaml', '''
        /**:
          ros__parameters: {x: 3, y: 3}
        ''')
    c = write(tmp_path, 'c.yaml', '''
        /**/controller:
          ros__parameters: {x: 2}
        ''')
    assert merge_params_files([a, b], 'controller') == {'x': 2, 'y': 3}
    assert merge_params_files([c, b], 'controller') == {'x': 3, 'y': 3}
    assert merge_params_files([b, c], 'controller') == {'x': 2, 'y': 3}
    assert merge_params_files([a, b], 'plant') == {'x': 3, 'y': 3}
    from pprobot_model.params import own_section_names
    assert own_section_names([a, b], 'controller') == {'x'} and own_section_names([a, b], 'plant') == set()


def test_given_an_override_file_then_the_rig_reads_it_over_the_default(tmp_path):
    override = write(tmp_path, 'o.yaml', '''
        /**/plant:
          ros__parameters:
            camera: {rotation_rad: 0.25}
        ''')
    rig = Rig.from_file(default_rig_file(), override)
    assert rig['camera.rotation_rad'] == 0.25
    assert rig['geometry.link_length_m'] == 0.15


@pytest.mark.parametrize('text, words', [
    ('/**:\n  x: 1\n', 'ros__parameters'),
    ('- a\n- b\n', 'maps node names'),
    ('/**: {ros__parameters: [1, 2\n', 'cannot read'),
    ('/**:\n  ros__parameters: [1, 2]\n', 'map names to values'),
    ('pprobot:\n  plant: 3\n', 'ros__parameters'),
])
def test_given_a_malformed_file_then_parameter_error_names_the_file(tmp_path, text, words):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ParameterError) as info:
        load_params_file(path, 'plant')
    assert str(path) in str(info.value) and words in str(info.value)


def test_given_a_missing_file_then_parameter_error_names_it(tmp_path):
    with pytest.raises(ParameterError, match='cannot read'):
        load_params_file(tmp_path / 'nope.yaml', 'plant')


def test_given_an_empty_file_then_no_parameters(tmp_path):
    path = tmp_path / 'empty.yaml'
    path.write_text('')
    assert load_params_file(path, 'plant') == {}


@pytest.mark.parametrize('section, body, name', [
    ('/**', 'camera:\n      rotaton_rad: 0.25', 'camera.rotaton_rad'),
    ('/**/controller', 'gains:\n      kii: [0.0, 0.0]', 'gains.kii'),
    ('/**/experiment', 'durration_s: 3.0', 'durration_s'),
], ids=['rig-group', 'controller-group', 'experiment'])
def test_given_a_misspelt_name_in_an_experiment_then_loading_refuses_it_by_name(tmp_path, section, body, name):
    from pprobot_model.experiment import load_experiment

    root = Path(__file__).resolve().parents[2] / 'config'
    for f in ('rig.yaml', 'controller.yaml', 'reference.yaml'):
        (tmp_path / f).write_text((root / f).read_text())
    (tmp_path / 'experiments').mkdir()
    exp = tmp_path / 'experiments' / 'x.yaml'
    exp.write_text(f'{section}:\n  ros__parameters:\n    {body}\n')
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')) as info:
        load_experiment(exp)
    assert 'unknown parameter' in str(info.value)
