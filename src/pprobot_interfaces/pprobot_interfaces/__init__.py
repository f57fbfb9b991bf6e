"""The pprobot graph contract, its wire layer and the nodes' real-time loop layer.

``pprobot_interfaces`` defines the interface between the nodes of the graph (docs/ARCHITECTURE.md §3) in
common_interfaces messages only (sensor_msgs, geometry_msgs, std_msgs, diagnostic_msgs):

- :mod:`pprobot_interfaces.contract`: namespace, topic names, the :data:`TOPICS` table
  (type, QoS, rate, publisher, description of each topic), QoS profiles, joint names, frame ids,
  node names and image constants. No topic string appears anywhere else in the project.
- the wire layer, every message's bytes <-> values in one place, one module per concept:
  :mod:`.stamps`, :mod:`.joint_state`, :mod:`.image`, :mod:`.point`, :mod:`.diagnostics`,
  :mod:`.rejects` (readers validate and raise :class:`MessageRejected` with a stable ``reason``;
  ``fill_*`` writers refill preallocated messages), and :mod:`.cdr`, the raw-CDR readers and
  templates of the high-rate streams;
- :mod:`.parameters`: parameter declaration from the core's specs, runtime changes guarded;
- :mod:`.realtime`: the real-time loop layer (scheduling, pacers, loop statistics, the polled
  node skeleton) and :mod:`.node_main`, the two shapes of a node's ``main()``.

This package re-exports the contract and the wire layer's validated conversions.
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
from . import contract, diagnostics, image, joint_state, point, rejects, stamps
from .rejects import REASONS, MessageRejected, RejectCounter
from .stamps import (DEFAULT_STAMP_TOLERANCE_S, NS_PER_S, check_stamp, node_clock_ns, ns_to_stamp,
                     stamp_to_ns, write_stamp)
from .joint_state import fill_joint_state, joint_state_to_array, make_joint_state
from .image import array_to_image, fill_image, image_to_array, make_image_buffer
from .point import fill_point, pixel_to_point, point_to_pixel, point_to_position, position_to_point
from .diagnostics import (DIAGNOSTIC_LEVELS, diagnostic_name, format_value, make_diagnostic_array,
                          make_diagnostic_status)

WIRE_MODULES = (rejects, stamps, joint_state, image, point, diagnostics)
"""The wire layer's validated conversions, one module per concept (re-exported here)."""

__all__ = list(contract.__all__) + [name for m in WIRE_MODULES for name in m.__all__]
