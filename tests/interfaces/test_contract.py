"""The topic contract: every topic is fully described and the QoS match docs/ARCHITECTURE.md §3."""

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState

import pprobot_interfaces as pi
from pprobot_interfaces import contract

EXPECTED = {
    # name: (type, reliability, durability, depth, rate_hz, publisher)
    'joint_states': (JointState, 'best_effort', 'volatile', 5, 2000.0, 'plant'),
    'joint_states_absolute': (JointState, 'best_effort', 'volatile', 5, 1000.0 / 15, 'plant'),
    'camera/image_raw': (Image, 'best_effort', 'volatile', 5, 200.0, 'plant'),
    'end_effector_px': (PointStamped, 'best_effort', 'volatile', 5, 200.0, 'tracker'),
    'reference_px': (PointStamped, 'reliable', 'transient_local', 1, None, 'reference'),
    'motor_torques': (JointState, 'best_effort', 'volatile', 1, 2000.0, 'controller'),
    'ground_truth': (PointStamped, 'best_effort', 'volatile', 5, 200.0, 'plant'),
    '/diagnostics': (DiagnosticArray, 'reliable', 'volatile', 10, 1.0, '*'),
}

RELIABILITY = {'best_effort': ReliabilityPolicy.BEST_EFFORT,
               'reliable': ReliabilityPolicy.RELIABLE}
DURABILITY = {'volatile': DurabilityPolicy.VOLATILE,
              'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}


def test_topic_names_are_the_documented_ones():
    assert pi.NAMESPACE == '/pprobot'
    assert (pi.JOINT_STATES, pi.JOINT_STATES_ABSOLUTE, pi.CAMERA_IMAGE, pi.END_EFFECTOR_PX,
            pi.REFERENCE_PX, pi.MOTOR_TORQUES, pi.GROUND_TRUTH, pi.DIAGNOSTICS) == (
        'joint_states', 'joint_states_absolute', 'camera/image_raw', 'end_effector_px',
        'reference_px', 'motor_torques', 'ground_truth', '/diagnostics')


def test_the_table_holds_every_topic_and_only_them():
    assert set(pi.TOPICS) == set(EXPECTED)
    assert all(name == spec.name for name, spec in pi.TOPICS.items())


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_every_topic_has_type_qos_rate_publisher_and_description(name):
    spec = pi.TOPICS[name]
    msg_type, reliability, durability, depth, rate_hz, publisher = EXPECTED[name]
    assert spec.msg_type is msg_type
    qos = spec.qos
    assert isinstance(qos, QoSProfile)
    assert qos.history == HistoryPolicy.KEEP_LAST
    assert qos.depth == depth
    assert qos.reliability == RELIABILITY[reliability]
    assert qos.durability == DURABILITY[durability]
    if rate_hz is None:
        assert spec.rate_hz is None
    else:
        assert spec.rate_hz == pytest.approx(rate_hz)
    assert spec.publisher == publisher
    assert set(spec.publishers) <= set(pi.NODE_NAMES)
    assert isinstance(spec.description, str) and len(spec.description) > 20
    assert '\n' not in spec.description


def test_each_call_returns_a_fresh_qos_profile():
    first = pi.TOPICS[pi.JOINT_STATES].qos
    first.depth = 99
    assert pi.TOPICS[pi.JOINT_STATES].qos.depth == pi.SENSOR_QOS_DEPTH
    assert pi.sensor_qos() is not pi.sensor_qos()


def test_full_names_resolve_in_the_namespace_except_diagnostics():
    assert pi.TOPICS[pi.JOINT_STATES].full_name == '/pprobot/joint_states'
    assert pi.TOPICS[pi.CAMERA_IMAGE].full_name == '/pprobot/camera/image_raw'
    assert pi.TOPICS[pi.DIAGNOSTICS].full_name == '/diagnostics'
    assert pi.resolve_topic('x', '/other/') == '/other/x'


def test_topics_with_a_frame_use_the_documented_frames():
    assert pi.TOPICS[pi.CAMERA_IMAGE].frame_id == pi.CAMERA_FRAME == 'pprobot_camera'
    assert pi.TOPICS[pi.END_EFFECTOR_PX].frame_id == pi.CAMERA_FRAME
    assert pi.TOPICS[pi.REFERENCE_PX].frame_id == pi.CAMERA_FRAME
    assert pi.TOPICS[pi.GROUND_TRUTH].frame_id == pi.ROBOT_FRAME == 'pprobot_base'


def test_diagnostics_come_from_every_node():
    assert pi.TOPICS[pi.DIAGNOSTICS].publishers == pi.NODE_NAMES


def test_joint_node_and_image_constants():
    assert pi.ACTIVE_JOINTS == ('theta1', 'theta2', 'theta3')
    assert pi.PASSIVE_JOINTS == ('alpha1', 'alpha2', 'alpha3')
    assert pi.ALL_JOINTS == pi.ACTIVE_JOINTS + pi.PASSIVE_JOINTS
    assert pi.NODE_NAMES == ('plant', 'tracker', 'controller', 'reference')
    assert (pi.IMAGE_WIDTH, pi.IMAGE_HEIGHT, pi.IMAGE_ENCODING) == (128, 128, 'mono8')


def test_topic_spec_is_immutable():
    with pytest.raises(AttributeError):
        pi.TOPICS[pi.JOINT_STATES].rate_hz = 1.0


def test_package_exports_exactly_its_modules_public_names():
    assert pi.__all__ == contract.__all__ + [n for m in pi.WIRE_MODULES for n in m.__all__]
    assert len(set(pi.__all__)) == len(pi.__all__)
    for name in pi.__all__:
        assert hasattr(pi, name), name
