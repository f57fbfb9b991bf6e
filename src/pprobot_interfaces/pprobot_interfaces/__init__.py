"""The pprobot graph contract and its message <-> numpy conversions.

``pprobot_interfaces`` defines the interface between the nodes of the graph (DESIGN.md §3) in
common_interfaces messages only (sensor_msgs, geometry_msgs, std_msgs, diagnostic_msgs):

- :mod:`pprobot_interfaces.contract`: namespace, topic names, the :data:`TOPICS` table
  (type, QoS, rate, publisher, description of each topic), QoS profiles, joint names, frame ids,
  node names and image constants. No topic string appears anywhere else in the project.
- :mod:`pprobot_interfaces.conversions`: validated conversions between messages and numpy
  arrays (reading raises :class:`MessageRejected` with a stable ``reason``), preallocated
  ``fill_*`` writers for the high-rate publishers, stamp helpers, :class:`RejectCounter` and
  diagnostics helpers.
"""

from .contract import (
    ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, CAMERA_IMAGE, CONTROLLER_NODE, DIAGNOSTICS,
    END_EFFECTOR_PX, EVERY_NODE, GROUND_TRUTH, IMAGE_ENCODING, IMAGE_HEIGHT, IMAGE_WIDTH,
    JOINT_STATES, JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, NAMESPACE, NODE_NAMES, PASSIVE_JOINTS,
    PLANT_NODE, REFERENCE_NODE, REFERENCE_PX, ROBOT_FRAME, SENSOR_QOS_DEPTH, TOPICS,
    TRACKER_NODE, TopicSpec, command_qos, diagnostics_qos, latched_qos, resolve_topic,
    sensor_qos, CLOCK, SIM_EPOCH_NS, LOCKSTEP_QOS_DEPTH, lockstep_qos, lockstep_latched_qos,
    clock_qos, stream_qos, torque_qos, reference_qos,
)
from .conversions import (
    DEFAULT_STAMP_TOLERANCE_S, DIAGNOSTIC_LEVELS, NS_PER_S, REASONS, MessageRejected,
    RejectCounter, array_to_image, check_stamp, diagnostic_name, fill_image, fill_joint_state,
    fill_point, format_value, image_to_array, joint_state_to_array, make_diagnostic_array,
    make_diagnostic_status, make_image_buffer, make_joint_state, ns_to_stamp, pixel_to_point,
    point_to_pixel, point_to_position, position_to_point, stamp_to_ns,
)

__all__ = [
    # contract
    'NAMESPACE', 'JOINT_STATES', 'JOINT_STATES_ABSOLUTE', 'CAMERA_IMAGE', 'END_EFFECTOR_PX',
    'REFERENCE_PX', 'MOTOR_TORQUES', 'GROUND_TRUTH', 'DIAGNOSTICS', 'ACTIVE_JOINTS',
    'PASSIVE_JOINTS', 'ALL_JOINTS', 'ROBOT_FRAME', 'CAMERA_FRAME', 'PLANT_NODE', 'TRACKER_NODE',
    'CONTROLLER_NODE', 'REFERENCE_NODE', 'NODE_NAMES', 'EVERY_NODE', 'IMAGE_WIDTH',
    'IMAGE_HEIGHT', 'IMAGE_ENCODING', 'SENSOR_QOS_DEPTH', 'sensor_qos', 'command_qos',
    'latched_qos', 'diagnostics_qos', 'CLOCK', 'SIM_EPOCH_NS', 'LOCKSTEP_QOS_DEPTH', 'lockstep_qos',
    'lockstep_latched_qos', 'clock_qos', 'stream_qos', 'torque_qos', 'reference_qos',
    'TopicSpec', 'TOPICS', 'resolve_topic',
    # conversions
    'MessageRejected', 'REASONS', 'joint_state_to_array', 'make_joint_state', 'fill_joint_state',
    'image_to_array', 'array_to_image', 'make_image_buffer', 'fill_image', 'point_to_pixel',
    'pixel_to_point', 'point_to_position', 'position_to_point', 'fill_point', 'NS_PER_S',
    'DEFAULT_STAMP_TOLERANCE_S', 'stamp_to_ns', 'ns_to_stamp', 'check_stamp', 'RejectCounter',
    'DIAGNOSTIC_LEVELS', 'diagnostic_name', 'format_value', 'make_diagnostic_status',
    'make_diagnostic_array',
]
