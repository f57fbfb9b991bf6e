"""The graph-wide parameter registry: every node's list, the check of parameter files and of a
node's command line, and the offline tools refusing the same names as the nodes."""
import os
import textwrap
from pathlib import Path

import pytest

from pprobot_model.controller_core import CONFIG_PARAMS
from pprobot_model.experiment import EXPERIMENT_PARAMS, load_experiment
from pprobot_model.params import ParameterError
from pprobot_model.reference import REFERENCE_PARAMS
from pprobot_model.registry import (controller_rig_rest, CONTROLLER_NODE_OWN, MARKERS_NODE_OWN, REFERENCE_NODE_OWN,
                                    TRACKER_NODE_OWN, Problem, UnknownParameterError,
                                    check_params_files, check_ros_args, declared_names,
                                    graph_nodes, is_builtin, node_params, refuse_unknown,
                                    ros_arguments, section_nodes)
from pprobot_model.rig import RIG_PARAMS, Rig, default_rig_file
from pprobot_model.plant_config import PLANT_PARAMS
from pprobot_vision.tracker_params import TRACKER_PARAMS

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
BASE = ('rig.yaml', 'controller.yaml', 'reference.yaml', 'plant.yaml', 'vision.yaml')


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


# --- the lists -----------------------------------------------------------------------------------
def test_given_the_graph_then_every_node_has_its_full_list_of_specs():
    assert graph_nodes() == ('plant', 'tracker', 'controller', 'reference', 'robot_markers',
                             'recorder', 'player', 'experiment')
    assert node_params('plant') == RIG_PARAMS + PLANT_PARAMS
    assert node_params('controller') == CONFIG_PARAMS + CONTROLLER_NODE_OWN + controller_rig_rest()
    # the controller believes the whole rig: what its law uses, the rest read-only
    assert {s.name for s in RIG_PARAMS} <= {s.name for s in node_params('controller')}
    assert not {s.name for s in controller_rig_rest()} & {s.name for s in CONFIG_PARAMS}
    assert node_params('tracker') == TRACKER_PARAMS + TRACKER_NODE_OWN
    assert node_params('reference') == REFERENCE_PARAMS + REFERENCE_NODE_OWN
    assert node_params('robot_markers') == RIG_PARAMS + MARKERS_NODE_OWN
    assert node_params('experiment') == EXPERIMENT_PARAMS
    assert node_params('recorder') == node_params('player') == ()
    with pytest.raises(KeyError):
        node_params('camera_driver')


def test_given_every_list_then_no_name_twice_and_every_description_ends_with_its_unit():
    for node in graph_nodes():
        names = [s.name for s in node_params(node)]
        assert len(names) == len(set(names)), node
        for spec in node_params(node):
            assert spec.description.endswith(']'), (node, spec.name)
    assert declared_names() == frozenset().union(*(declared_names(n) for n in graph_nodes()))
    assert 'gains.kp' in declared_names('controller') and 'gains.kp' not in declared_names('plant')


def test_given_rclpys_own_parameters_then_they_are_builtin():
    assert is_builtin('use_sim_time') and is_builtin('start_type_description_service')
    assert is_builtin('qos_overrides./pprobot/joint_states.publisher.depth')
    assert not is_builtin('use_sim_time_s') and not is_builtin('qos.depth')


@pytest.mark.parametrize('key, nodes', [
    ('/**', None), ('/pprobot/*', None), ('/**/controller', ('controller',)),
    ('/pprobot/controller', ('controller',)), ('pprobot/plant', ('plant',)), ('controller', ()),
    ('/**/controler', ()), ('/other/*', ()),
])
def test_given_a_section_key_then_the_nodes_it_reaches_by_rcls_rule(key, nodes):
    assert section_nodes(key) == (graph_nodes() if nodes is None else nodes)


# --- files -----------------------------------------------------------------------------------------
def test_given_the_shipped_parameter_files_then_no_problem():
    files = sorted(CONFIG.glob('*.yaml')) + sorted((CONFIG / 'experiments').glob('*.yaml'))
    assert len(files) >= 10
    assert check_params_files(files) == []


def test_given_a_misspelt_name_in_the_shared_section_then_refused_with_the_nearest_name(tmp_path):
    bad = write(tmp_path, 'rig.yaml', '''
        /**:
          ros__parameters:
            geometry:
              lnk_length_m: 0.15
            use_sim_time: false
        ''')
    assert [str(p) for p in check_params_files([bad])] == [
        f"{bad}: section /**: unknown parameter 'geometry.lnk_length_m' (no node of the graph "
        "declares it); nearest: geometry.link_length_m"]


def test_given_a_misspelt_name_in_a_nodes_section_then_refused_with_the_nearest_name(tmp_path):
    bad = write(tmp_path, 'c.yaml', '''
        /**/controller:
          ros__parameters:
            gains:
              kpp: [0.22, 0.22]
        ''')
    (problem,) = check_params_files([bad])
    assert problem == Problem(str(bad), '/**/controller', 'gains.kpp',
                              "unknown parameter 'gains.kpp' (not declared by the controller); "
                              'nearest: gains.kp')


def test_given_another_nodes_parameter_in_a_nodes_section_then_refused_naming_its_node(tmp_path):
    """``kind`` is the reference's, ``watchdog_timeout_s`` the plant's: in the controller's section
    the controller would ignore them; a rig name there is the controller's belief (legal)."""
    bad = write(tmp_path, 'c.yaml', '''
        /pprobot/controller:
          ros__parameters:
            kind: step
            camera: {scale_px_per_m: 600.0}
            watchdog_timeout_s: 0.02
            lockstep: true
        ''')
    texts = [p.text for p in check_params_files([bad])]
    assert texts == [
        "unknown parameter 'kind' (not declared by the controller; declared by the reference); "
        'no declared name is close',
        "unknown parameter 'watchdog_timeout_s' (not declared by the controller; declared by "
        'the plant); nearest: absolute_timeout_s, joint_state_timeout_s']


def test_given_a_name_no_close_name_then_the_group_is_offered(tmp_path):
    bad = write(tmp_path, 'c.yaml', '/**/controller:\n  ros__parameters:\n    gains: {proportional: 1.0}\n')
    assert check_params_files([bad])[0].text.endswith('nearest: gains.kd, gains.ki, gains.kp')


@pytest.mark.parametrize('key, words', [
    ('/**/controler', 'nearest: /**/controller'),
    ('controller', 'a key without a leading slash is absolute: controller is /controller'),
    ('/camera_driver', 'reaches no node of the graph'),
])
def test_given_a_section_reaching_no_node_of_the_graph_then_refused_with_the_nearest_keys(
        tmp_path, key, words):
    bad = write(tmp_path, 'x.yaml', f'"{key}":\n  ros__parameters:\n    gains: {{kp: [1.0, 1.0]}}\n')
    (problem,) = check_params_files([bad])
    assert problem.section == key and problem.name == key
    assert 'reaches no node of the graph' in problem.text and words in str(problem), problem


def test_given_several_problems_then_refuse_unknown_lists_each_on_its_own_line(tmp_path):
    a = write(tmp_path, 'a.yaml', '/**:\n  ros__parameters:\n    geometry: {lnk_length_m: 0.15}\n')
    b = write(tmp_path, 'b.yaml', '/**/controller:\n  ros__parameters:\n    gains: {kpp: [1, 1]}\n')
    with pytest.raises(UnknownParameterError) as info:
        refuse_unknown([a, CONFIG / 'controller.yaml', b])
    assert isinstance(info.value, ParameterError) and info.value.name == 'geometry.lnk_length_m'
    lines = str(info.value).splitlines()
    assert len(lines) == 2 and lines[0].startswith(f'{a}: section /**: ')
    assert lines[1].startswith(f'{b}: section /**/controller: ') and 'gains.kpp' in lines[1]
    assert [p.name for p in info.value.problems] == ['geometry.lnk_length_m', 'gains.kpp']


def test_given_a_file_changed_after_a_check_then_it_is_checked_again(tmp_path):
    path = write(tmp_path, 'p.yaml', '/**/plant:\n  ros__parameters:\n    lockstep: true\n')
    assert check_params_files([path]) == []
    path.write_text('/**/plant:\n  ros__parameters:\n    lockstepp: true\n')
    os.utime(path, ns=(1, 1))
    assert [p.name for p in check_params_files([path])] == ['lockstepp']


def test_given_an_unreadable_file_then_parameter_error_names_it(tmp_path):
    with pytest.raises(ParameterError, match='cannot read'):
        check_params_files([tmp_path / 'missing.yaml'])


# --- a node's command line -----------------------------------------------------------------------------
def test_given_a_command_line_then_its_ros_args_blocks_are_read_as_rcl_reads_them():
    found = ros_arguments(['plant_node', '--params-file', 'not-ros.yaml', '--ros-args',
                           '--params-file', 'a.yaml', '-r', '__ns:=/rig2', '--log-level', 'warn',
                           '-p', 'lockstep:=true', '--', 'user', '-p', 'x:=1', '--ros-args',
                           '--param', 'plant:gains.kp:=[1.0]', '--params-file', 'b.yaml'])
    assert found.params_files == ('a.yaml', 'b.yaml')
    assert found.params == (('/**', 'lockstep'), ('plant', 'gains.kp'))
    assert found.namespace == '/rig2'
    assert ros_arguments(['x']).namespace == '/pprobot' and ros_arguments(['x']).params == ()


def test_given_a_nodes_arguments_then_files_and_p_names_are_checked(tmp_path):
    bad = write(tmp_path, 'bad.yaml', '/**:\n  ros__parameters:\n    geometry: {lnk_length_m: 0.15}\n')
    broken = write(tmp_path, 'broken.yaml', '/**: {ros__parameters: [1\n')
    problems = check_ros_args(['controller_node', '--ros-args', '--params-file', str(CONFIG / 'rig.yaml'),
                               '--params-file', str(broken), '--params-file', str(bad),
                               '-p', 'diagnostics_period_s:=0.2', '-p', 'use_sim_time:=true',
                               '-p', 'gains.kpp:=[1.0, 1.0]'])
    assert [str(p) for p in problems] == [
        f"{bad}: section /**: unknown parameter 'geometry.lnk_length_m' (no node of the graph "
        'declares it); nearest: geometry.link_length_m',
        "--ros-args -p: unknown parameter 'gains.kpp' (no node of the graph declares it); "
        'nearest: gains.kp']          # the broken file is left to rcl's own message
    ns = write(tmp_path, 'ns.yaml', '/pprobot/controller:\n  ros__parameters:\n    lockstep: true\n')
    assert check_ros_args(['plant_node', '--ros-args', '--params-file', str(ns)]) == []
    (moved,) = check_ros_args(['plant_node', '--ros-args', '-r', '__ns:=/other', '--params-file', str(ns)])
    assert moved.text.startswith('reaches no node of the graph (nodes in /other: ')


# --- offline: the same names refused --------------------------------------------------------------------
def experiment_dir(tmp_path, text):
    for f in BASE:
        (tmp_path / f).write_text((CONFIG / f).read_text())
    (tmp_path / 'experiments').mkdir()
    exp = tmp_path / 'experiments' / 'x.yaml'
    exp.write_text(textwrap.dedent(text))
    return exp


@pytest.mark.parametrize('text, line', [
    ('/**:\n  ros__parameters:\n    geometry:\n      lnk_length_m: 0.15\n',
     "section /**: unknown parameter 'geometry.lnk_length_m' (no node of the graph declares it); "
     'nearest: geometry.link_length_m'),
    ('/**/controller:\n  ros__parameters:\n    gains:\n      kpp: [0.22, 0.22]\n',
     "section /**/controller: unknown parameter 'gains.kpp' (not declared by the controller); "
     'nearest: gains.kp'),
    ('/**/tracker:\n  ros__parameters:\n    min_area: 4\n',
     "section /**/tracker: unknown parameter 'min_area' (not declared by the tracker); "
     'nearest: min_area_px'),
], ids=['shared-section', 'controller-section', 'tracker-section'])
def test_given_a_misspelt_name_then_load_experiment_refuses_it_as_the_nodes_do(tmp_path, text, line):
    exp = experiment_dir(tmp_path, text)
    with pytest.raises(UnknownParameterError) as info:
        load_experiment(exp)
    assert str(info.value) == f'{exp}: {line}'
    assert [str(p) for p in info.value.problems] == [
        str(p) for p in check_ros_args(['x', '--ros-args', '--params-file', str(exp)])]


def test_given_a_file_with_another_nodes_misspelling_then_rig_from_file_refuses_it_too(tmp_path):
    bad = write(tmp_path, 'c.yaml', '/**/controller:\n  ros__parameters:\n    gains: {kpp: [1, 1]}\n')
    with pytest.raises(UnknownParameterError, match='gains.kpp'):
        Rig.from_file(default_rig_file(), bad)
    assert Rig.from_file(default_rig_file(), CONFIG / 'controller.yaml').params == Rig.default().params
