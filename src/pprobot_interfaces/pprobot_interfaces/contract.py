"""The pprobot graph contract: topic names, message types, QoS, joint names, frame ids.

This module is the one place where the interface between the nodes is written down
(docs/ARCHITECTURE.md §3). Every other package imports its names from here; no topic string, frame id,
joint name or QoS setting is spelled anywhere else.

Topic names are relative: a node created with ``namespace=NAMESPACE`` resolves
``JOINT_STATES`` to ``/pprobot/joint_states``. ``DIAGNOSTICS`` is global (``/diagnostics``), as
every ROS diagnostics tool expects. :data:`TOPICS` describes every topic of the graph so that
the recorder and the benchmarks can iterate over it.

QoS profiles are returned by functions (``sensor_qos()`` ...) because
:class:`rclpy.qos.QoSProfile` is mutable: each caller gets its own copy.
"""

from dataclasses import dataclass
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState

from pprobot_model.lockstep import SIM_EPOCH_NS

__all__ = [
    'NAMESPACE',
    'JOINT_STATES', 'JOINT_STATES_ABSOLUTE', 'CAMERA_IMAGE', 'END_EFFECTOR_PX',
    'REFERENCE_PX', 'MOTOR_TORQUES', 'GROUND_TRUTH', 'DIAGNOSTICS',
    'ACTIVE_JOINTS', 'PASSIVE_JOINTS', 'ALL_JOINTS',
    'ROBOT_FRAME', 'CAMERA_FRAME',
    'PLANT_NODE', 'TRACKER_NODE', 'CONTROLLER_NODE', 'REFERENCE_NODE', 'NODE_NAMES',
    'EVERY_NODE',
    'IMAGE_WIDTH', 'IMAGE_HEIGHT', 'IMAGE_ENCODING',
    'SENSOR_QOS_DEPTH', 'sensor_qos', 'command_qos', 'latched_qos', 'diagnostics_qos',
    'CLOCK', 'SIM_EPOCH_NS', 'LOCKSTEP_QOS_DEPTH', 'lockstep_qos', 'lockstep_latched_qos',
    'clock_qos', 'stream_qos', 'torque_qos', 'reference_qos',
    'TopicSpec', 'TOPICS', 'resolve_topic',
]

# --- names ------------------------------------------------------------------------------------

NAMESPACE = '/pprobot'
"""Namespace of every pprobot node (``Node(name, namespace=NAMESPACE)``)."""

JOINT_STATES = 'joint_states'
JOINT_STATES_ABSOLUTE = 'joint_states_absolute'
CAMERA_IMAGE = 'camera/image_raw'
END_EFFECTOR_PX = 'end_effector_px'
REFERENCE_PX = 'reference_px'
MOTOR_TORQUES = 'motor_torques'
GROUND_TRUTH = 'ground_truth'
DIAGNOSTICS = '/diagnostics'
CLOCK = '/clock'
"""Simulated time (rosgraph_msgs/Clock), published by the plant in lockstep only."""

ACTIVE_JOINTS = ('theta1', 'theta2', 'theta3')
"""Active (motor) joints, in leg order; positions in rad, efforts in N·m."""
PASSIVE_JOINTS = ('alpha1', 'alpha2', 'alpha3')
"""Passive elbow joints (relative angles), in leg order; rad."""
ALL_JOINTS = ACTIVE_JOINTS + PASSIVE_JOINTS
"""Names of ``joint_states_absolute``, in the order the plant publishes them."""

ROBOT_FRAME = 'pprobot_base'
"""Robot plane frame: origin at the base-triangle centroid, metres (docs/ARCHITECTURE.md §5)."""
CAMERA_FRAME = 'pprobot_camera'
"""Image frame: pixels, x = column, y = row, pixel centres at integer values (OpenCV)."""

PLANT_NODE = 'plant'
TRACKER_NODE = 'tracker'
CONTROLLER_NODE = 'controller'
REFERENCE_NODE = 'reference'
NODE_NAMES = (PLANT_NODE, TRACKER_NODE, CONTROLLER_NODE, REFERENCE_NODE)
EVERY_NODE = '*'
"""``TopicSpec.publisher`` of a topic that every node publishes (diagnostics)."""

IMAGE_WIDTH = 128
"""Camera image width, px (Dalsa CA-D1-0128A)."""
IMAGE_HEIGHT = 128
"""Camera image height, px."""
IMAGE_ENCODING = 'mono8'
"""The only image encoding of the graph (one byte per pixel, so endianness is irrelevant)."""

# --- QoS --------------------------------------------------------------------------------------

SENSOR_QOS_DEPTH = 5
"""Keep-last depth of the sensor streams."""


def sensor_qos() -> QoSProfile:
    """QoS of the sensor streams: best-effort, keep-last 5, volatile.

    Used by ``joint_states``, ``joint_states_absolute``, ``camera/image_raw``,
    ``end_effector_px`` and ``ground_truth``. A late sample is worth less than the next one,
    so nothing is retransmitted. Compatible with ``rclpy.qos.qos_profile_sensor_data``.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=SENSOR_QOS_DEPTH,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def command_qos() -> QoSProfile:
    """QoS of ``motor_torques``: best-effort, keep-last 1, volatile.

    A design choice to be re-measured (docs/ARCHITECTURE.md §3 "reliable or best-effort by
    measurement"): at 2 kHz a retransmitted torque arrives after the next one is due, and the
    plant holds the last torque (zero-order hold), so only the newest sample is kept.
    A reliable subscriber cannot match this best-effort publisher; a best-effort subscriber
    matches both, so the plant should subscribe best-effort.
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def latched_qos() -> QoSProfile:
    """QoS of ``reference_px``: reliable, transient-local, keep-last 1.

    The reference changes rarely; a controller that starts late still receives the current
    set-point (the publisher keeps the last one for late joiners).
    """
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def diagnostics_qos() -> QoSProfile:
    """QoS of ``/diagnostics``: reliable, keep-last 10, volatile (the ROS default)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


# --- lockstep --------------------------------------------------------------------------------

LOCKSTEP_QOS_DEPTH = 10000
"""Keep-last depth of the streams in lockstep (5 s of the 2 kHz streams): a recorder that falls
behind the loop for seconds (it is not part of the step condition) still gets every tick."""


def lockstep_qos(depth: int = LOCKSTEP_QOS_DEPTH) -> QoSProfile:
    """QoS of every stream in lockstep: reliable, keep-last ``depth``, volatile.

    In lockstep simulated time waits for the samples, so a lost one would stall the loop and a
    bag must hold every tick: the streams are reliable, with room for a recorder that falls
    behind.  A best-effort subscriber still matches.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def lockstep_latched_qos() -> QoSProfile:
    """QoS of ``reference_px`` in lockstep: reliable, transient-local, keep-last 10.

    The reference publishes each set-point ahead of the instant it takes effect, so two may be
    in flight: the controller must get both, a late joiner the last few.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def clock_qos() -> QoSProfile:
    """QoS of ``/clock``: reliable, keep-last 10 (rclpy's time source subscribes best-effort)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def stream_qos(lockstep: bool, depth: int = LOCKSTEP_QOS_DEPTH) -> QoSProfile:
    """The sensor streams' QoS: :func:`sensor_qos`, or :func:`lockstep_qos` in lockstep."""
    return lockstep_qos(depth) if lockstep else sensor_qos()


def torque_qos(lockstep: bool) -> QoSProfile:
    """``motor_torques``' QoS: :func:`command_qos`, or :func:`lockstep_qos` in lockstep."""
    return lockstep_qos() if lockstep else command_qos()


def reference_qos(lockstep: bool) -> QoSProfile:
    """``reference_px``' QoS: :func:`latched_qos`, or :func:`lockstep_latched_qos` in lockstep."""
    return lockstep_latched_qos() if lockstep else latched_qos()


# --- the topic table --------------------------------------------------------------------------

@dataclass(frozen=True)
class TopicSpec:
    """One topic of the graph.

    Attributes
    ----------
    name : str
        Topic name, relative to :data:`NAMESPACE` unless it starts with ``/``.
    msg_type : type
        Message class (``sensor_msgs.msg.JointState`` ...).
    make_qos : callable
        Returns a fresh :class:`~rclpy.qos.QoSProfile` for this topic (see :attr:`qos`).
    rate_hz : float or None
        Nominal publication rate, Hz; ``None`` for "on change".
    publisher : str
        Name of the publishing node, or :data:`EVERY_NODE`.
    description : str
        One line: content, units, frame.
    frame_id : str
        ``header.frame_id`` of the messages ('' when the message has no frame meaning).
    """

    name: str
    msg_type: type
    make_qos: Callable[[], QoSProfile]
    rate_hz: float | None
    publisher: str
    description: str
    frame_id: str = ''

    @property
    def qos(self) -> QoSProfile:
        """A fresh QoS profile for this topic."""
        return self.make_qos()

    @property
    def full_name(self) -> str:
        """Fully qualified topic name (``/pprobot/joint_states``, ``/diagnostics``)."""
        return resolve_topic(self.name)

    @property
    def publishers(self) -> tuple[str, ...]:
        """Names of the nodes that publish this topic."""
        return NODE_NAMES if self.publisher == EVERY_NODE else (self.publisher,)


def resolve_topic(name: str, namespace: str = NAMESPACE) -> str:
    """Fully qualified name of topic ``name`` for a node in ``namespace``.

    Parameters
    ----------
    name : str
        Relative (``'joint_states'``) or absolute (``'/diagnostics'``) topic name.
    namespace : str
        Node namespace, absolute.

    Returns
    -------
    str
        ``'/pprobot/joint_states'`` for the defaults; absolute names are returned unchanged.
    """
    if name.startswith('/'):
        return name
    return namespace.rstrip('/') + '/' + name


TOPICS: dict[str, TopicSpec] = {
    spec.name: spec for spec in (
        TopicSpec(
            JOINT_STATES, JointState, sensor_qos, 2000.0, PLANT_NODE,
            'theta1..3 positions from the incremental motor encoders, joint side, rad, '
            'quantised; no velocity'),
        TopicSpec(
            JOINT_STATES_ABSOLUTE, JointState, sensor_qos, 1000.0 / 15.0, PLANT_NODE,
            'theta1..3 and alpha1..3 positions from the absolute encoders (4096 counts/turn), '
            'rad, every 15 ms'),
        TopicSpec(
            CAMERA_IMAGE, Image, sensor_qos, 200.0, PLANT_NODE,
            'mono8 128x128 camera image; header.stamp = exposure time, published after the '
            'camera latency',
            CAMERA_FRAME),
        TopicSpec(
            END_EFFECTOR_PX, PointStamped, sensor_qos, 200.0, TRACKER_NODE,
            'tracked marker position, px, x = column, y = row (sub-pixel, OpenCV pixel '
            'centres); header.stamp copied from the image',
            CAMERA_FRAME),
        TopicSpec(
            REFERENCE_PX, PointStamped, latched_qos, None, REFERENCE_NODE,
            'desired image position X_i*, px, x = column, y = row; published on change',
            CAMERA_FRAME),
        TopicSpec(
            MOTOR_TORQUES, JointState, command_qos, 2000.0, CONTROLLER_NODE,
            'effort = active joint torques tau_a, N·m, names theta1..3, stamped at the '
            'control tick'),
        TopicSpec(
            GROUND_TRUTH, PointStamped, sensor_qos, 200.0, PLANT_NODE,
            'true end-effector position X, m, robot frame, every ground_truth_period_s of the '
            'plant (evaluation only; the controller never reads it)',
            ROBOT_FRAME),
        TopicSpec(
            DIAGNOSTICS, DiagnosticArray, diagnostics_qos, 1.0, EVERY_NODE,
            'loop rate, jitter, deadline misses, stale inputs, rejected messages, mode'),
    )
}
"""Every topic of the graph, by (relative) name, in data-flow order."""
