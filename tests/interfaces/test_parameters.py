"""pprobot_interfaces.parameters on an in-process rclpy node: descriptors from the specs,
declare-and-read with files' values and defaults, and the guard that accepts a whole valid
change or refuses it with the reason and keeps the old values."""
import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from pprobot_interfaces.parameters import ParameterGuard, declare_and_read, descriptor_of
from pprobot_model.params import ParameterError, ParamSpec

SPECS = (
    ParamSpec('gains.kp', 'float[]', 'proportional gain [N/px]', 0.0, None, True, length=2),
    ParamSpec('saturation.function', 'str', 'saturating function [-]', choices=('tanh', 'atan')),
    ParamSpec('limit', 'float', 'a limit [N m]', 0.0, 5.0, False, True),
    ParamSpec('count', 'int', 'a count [-]', 1, 10),
    ParamSpec('enabled', 'bool', 'a switch [-]'),
)


@pytest.fixture
def make_node(ros_env):
    made = []

    def make(**overrides):
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
        node = rclpy.create_node('params_test', context=context, start_parameter_services=False,
                                 parameter_overrides=[Parameter(k.replace('__', '.'), value=v)
                                                      for k, v in overrides.items()])
        made.append((node, context))
        return node
    yield make
    for node, context in made:
        node.destroy_node()
        context.try_shutdown()


def test_given_specs_then_descriptors_carry_type_unit_and_constraints():
    kp, fn, limit, count, enabled = (descriptor_of(s) for s in SPECS)
    assert (kp.type, fn.type, limit.type, count.type, enabled.type) == (
        ParameterType.PARAMETER_DOUBLE_ARRAY, ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_DOUBLE,
        ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_BOOL)
    assert kp.description == 'proportional gain [N/px]' and kp.name == 'gains.kp'
    assert kp.additional_constraints == 'each value in (0, inf]; exactly 2 values'
    assert fn.additional_constraints == "one of ['tanh', 'atan']"
    assert limit.additional_constraints == 'each value in [0, 5)'
    assert enabled.additional_constraints == ''
    assert not kp.read_only and descriptor_of(SPECS[0], read_only=True).read_only
    assert all(d.dynamic_typing for d in (kp, fn, limit, count, enabled))


def test_given_files_values_and_defaults_then_validated_values(make_node):
    node = make_node(gains__kp=[0.22, 0.3], limit=2, count=3)       # limit as an int: converted
    values = declare_and_read(node, SPECS, defaults={'saturation.function': 'tanh', 'enabled': True},
                              read_only=['count'])
    assert values == {'gains.kp': (0.22, 0.3), 'saturation.function': 'tanh', 'limit': 2.0, 'count': 3,
                      'enabled': True}
    assert type(values['limit']) is float
    assert node.describe_parameter('count').read_only and not node.describe_parameter('limit').read_only
    assert node.get_parameter('saturation.function').value == 'tanh'


@pytest.mark.parametrize('overrides, name, words', [
    ({'gains__kp': [0.22]}, 'gains.kp', '2'),
    ({'gains__kp': [0.22, 0.0]}, 'gains.kp', 'outside (0, inf]'),
    ({'gains__kp': [0.22, 0.22], 'limit': 5.0}, 'limit', '5'),
    ({'gains__kp': [0.22, 0.22], 'limit': 1.0, 'saturation__function': 'sigmoid'}, 'saturation.function', 'tanh'),
    ({'gains__kp': [0.22, 0.22], 'limit': 1.0}, 'count', 'missing'),
])
def test_given_a_bad_or_missing_value_then_the_error_names_the_parameter(make_node, overrides, name, words):
    node = make_node(**overrides)
    defaults = {'saturation.function': 'tanh', 'enabled': False}
    with pytest.raises(ParameterError) as info:
        declare_and_read(node, SPECS, defaults=defaults)
    assert str(info.value).startswith(name) and words in str(info.value)


def test_given_a_guard_then_valid_changes_rebuild_and_invalid_ones_are_refused_whole(make_node):
    node = make_node(gains__kp=[0.22, 0.22], limit=1.0, count=2)
    values = declare_and_read(node, SPECS, defaults={'saturation.function': 'tanh', 'enabled': False})
    applied = []

    def build(v):
        if v['limit'] > 4.0 and v['enabled']:
            raise ValueError('limit above 4 N m needs enabled false')
        return ('config', v['limit'], tuple(v['gains.kp']))
    guard = ParameterGuard(node, SPECS, values, build, applied.append)

    ok = node.set_parameters_atomically([Parameter('limit', value=3.0), Parameter('gains.kp', value=[0.5, 0.6])])
    assert ok.successful and applied == [('config', 3.0, (0.5, 0.6))]
    assert guard.values['limit'] == 3.0 and guard.values['gains.kp'] == (0.5, 0.6)
    # one bad value among two: nothing changes, the reason names it
    bad = node.set_parameters_atomically([Parameter('limit', value=1.0), Parameter('count', value=11)])
    assert not bad.successful and bad.reason.startswith('count') and guard.refused == 1
    assert guard.values['limit'] == 3.0 and node.get_parameter('limit').value == 3.0
    # the build refuses a combination
    refused = node.set_parameters_atomically([Parameter('limit', value=4.5), Parameter('enabled', value=True)])
    assert not refused.successful and 'enabled false' in refused.reason and guard.refused == 2
    assert len(applied) == 1 and guard.values['enabled'] is False
    # values is a copy
    guard.values['limit'] = -1.0
    assert guard.values['limit'] == 3.0


# --- the graph-wide registry at a node's start ---------------------------------------------------------
from pathlib import Path  # noqa: E402

from pprobot_interfaces.contract import NODE_NAMES  # noqa: E402
from pprobot_interfaces.parameters import check_node_arguments  # noqa: E402
from pprobot_model import registry  # noqa: E402

CONFIG = Path(__file__).resolve().parents[2] / 'config'
CONFIG_FILES = [CONFIG / f for f in ('rig.yaml', 'plant.yaml', 'controller.yaml', 'reference.yaml',
                                     'vision.yaml')]


def _node_classes():
    from pprobot_control.controller_node import ControllerNode
    from pprobot_control.reference_node import ReferenceNode
    from pprobot_sim.plant_node import PlantNode
    from pprobot_tools.robot_markers_node import NODE_NAME, RobotMarkersNode
    from pprobot_vision.tracker_node import TrackerNode
    return {'plant': PlantNode, 'tracker': TrackerNode, 'controller': ControllerNode,
            'reference': ReferenceNode, NODE_NAME: RobotMarkersNode}


def _mains():
    from pprobot_control import controller_node, reference_node
    from pprobot_sim import plant_node
    from pprobot_tools import robot_markers_node
    from pprobot_vision import tracker_node
    return {'plant': plant_node.main, 'tracker': tracker_node.main, 'controller': controller_node.main,
            'reference': reference_node.main, 'robot_markers': robot_markers_node.main}


def test_given_the_contract_then_every_node_of_the_graph_is_in_the_registry():
    assert set(NODE_NAMES) | {'robot_markers'} <= set(registry.graph_nodes())
    assert set(_node_classes()) == set(registry.graph_nodes()) - {'recorder', 'player', 'experiment'}


@pytest.mark.parametrize('node_name', ['plant', 'tracker', 'controller', 'reference', 'robot_markers'])
def test_given_a_node_then_it_declares_exactly_the_registrys_list(ros_env, node_name):
    """One source of truth: what a node declares is what the files may set for it."""
    context = rclpy.Context()
    args = ['--ros-args'] + [a for f in CONFIG_FILES for a in ('--params-file', str(f))]
    rclpy.init(args=args, context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = None
    try:
        node = _node_classes()[node_name](context=context)
        declared = {n for n in node.list_parameters([], 0).names if not registry.is_builtin(n)}
        assert declared == registry.declared_names(node_name)
        for spec in registry.node_params(node_name):
            assert node.describe_parameter(spec.name).description == spec.description
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()


def test_given_node_arguments_then_check_node_arguments_prints_one_line_per_problem(tmp_path, capsys):
    good = ['x', '--ros-args', '--params-file', str(CONFIG / 'rig.yaml'), '-p', 'lockstep:=true']
    assert check_node_arguments('plant', good) == 0
    assert capsys.readouterr().err == ''
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    geometry: {lnk_length_m: 0.15}\n'
                   '/**/controller:\n  ros__parameters:\n    gains: {kpp: [1.0, 1.0]}\n')
    assert check_node_arguments('plant', good + ['--params-file', str(bad)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"plant: {bad}: section /**: unknown parameter 'geometry.lnk_length_m' (no node of the "
        'graph declares it); nearest: geometry.link_length_m',
        f"plant: {bad}: section /**/controller: unknown parameter 'gains.kpp' (not declared by "
        'the controller); nearest: gains.kp']


@pytest.mark.timeout(60)
@pytest.mark.parametrize('node_name', ['plant', 'tracker', 'controller', 'reference', 'robot_markers'])
@pytest.mark.parametrize('section, body, name, nearest', [
    ('/**', 'geometry:\n      lnk_length_m: 0.15', 'geometry.lnk_length_m', 'geometry.link_length_m'),
    ('/**/controller', 'gains:\n      kpp: [0.22, 0.22]', 'gains.kpp', 'gains.kp'),
], ids=['shared-section', 'controller-section'])
def test_given_a_misspelt_name_then_every_nodes_main_exits_2_before_starting(
        tmp_path, capsys, node_name, section, body, name, nearest):
    """Every node refuses the misspelling, whichever section it is in and whoever reads it."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text(f'{section}:\n  ros__parameters:\n    {body}\n')
    argv = [f'{node_name}_node', '--ros-args'] + [
        a for f in CONFIG_FILES + [bad] for a in ('--params-file', str(f))]
    assert _mains()[node_name](argv) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"{node_name}: {bad}: section {section}: unknown parameter '{name}' ("), line
    assert line.endswith(f'; nearest: {nearest}'), line
