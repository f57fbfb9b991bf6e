"""robot_markers_node: the 3-RRR mechanism as ``visualization_msgs/MarkerArray``, for RViz / Foxglove.

``ros2 run pprobot_tools robot_markers_node --ros-args --params-file config/rig.yaml``

Publishes ``/pprobot/robot_markers`` (frame ``pprobot_base``) every ``1 / publish_rate_hz``
(30 Hz): the base triangle, the proximal and distal links, the active and passive joints, the
end effector, its set-point and the tracked position, the camera's field of view, the camera
frame and the image axes (:mod:`pprobot_tools.robot_markers`; the geometry is
:func:`pprobot_model.mechanism.mechanism_drawing`, the core's kinematics and camera model).

Inputs, polled (``take_message``, newest sample kept) at each publication, so the node costs
nothing between two frames whatever the input rates:

- ``joint_source: absolute`` (default): ``joint_states_absolute`` (theta and alpha, 66.7 Hz):
  the legs are drawn with the measured passive angles;
- ``joint_source: incremental``: ``joint_states`` (theta only, 2 kHz), alpha from eq. 10;
- ``reference_px`` (set-point) and ``end_effector_px`` (tracked pixel), unprojected onto the
  robot plane with the camera model of the rig parameters (``/**`` of ``config/rig.yaml``).

Nothing is published before the first joint state.  A bad message (missing joint, non-finite
value, singular angles) is rejected and counted by reason (``/diagnostics``, throttled
warnings); the node keeps running.  A bad parameter at start prints
``robot_markers: <parameter>: <reason>`` on stderr and exits with code 2.
"""
from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from pprobot_interfaces.node_main import run_spinning_node
from pprobot_interfaces import (
    ACTIVE_JOINTS, DIAGNOSTICS, END_EFFECTOR_PX, JOINT_STATES, JOINT_STATES_ABSOLUTE, NAMESPACE,
    PASSIVE_JOINTS, REFERENCE_PX, MessageRejected, RejectCounter, diagnostic_name,
    diagnostics_qos, joint_state_to_array, latched_qos, make_diagnostic_array,
    make_diagnostic_status, point_to_pixel, sensor_qos,
)
from pprobot_interfaces.parameters import declare_and_read
from pprobot_interfaces.realtime import PolledCallbackGroup
from pprobot_model.kinematics import fk
from pprobot_model.mechanism import DEFAULT_CAMERA_HEIGHT_M, mechanism_drawing
from pprobot_model.params import ParamSpec
from pprobot_model.registry import MARKERS_NODE, MARKERS_NODE_OWN
from pprobot_model.rig import RIG_PARAMS, Rig

from .robot_markers import MarkerArrayWriter

__all__ = ['RobotMarkersNode', 'NODE_NAME', 'ROBOT_MARKERS', 'NODE_PARAMS', 'NODE_DEFAULTS',
           'markers_qos', 'main']

NODE_NAME = MARKERS_NODE
ROBOT_MARKERS = 'robot_markers'
"""Topic of the MarkerArray, relative to ``/pprobot``."""

NODE_PARAMS: tuple[ParamSpec, ...] = MARKERS_NODE_OWN
"""The node's own parameters (it declares the rig's first), as the graph-wide registry lists them."""
NODE_DEFAULTS = {'publish_rate_hz': 30.0, 'camera_height_m': DEFAULT_CAMERA_HEIGHT_M,
                 'joint_source': 'absolute', 'diagnostics_period_s': 1.0}


def markers_qos() -> QoSProfile:
    """QoS of ``robot_markers``: reliable, keep-last 1 (a late frame is replaced by the next)."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


class RobotMarkersNode(Node):
    """The node ``/pprobot/robot_markers`` (see the module docstring).

    Raises
    ------
    ParameterError
        At construction, naming the first bad parameter.
    """

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, namespace=NAMESPACE, **kwargs)
        names = [s.name for s in RIG_PARAMS]
        rig_values = declare_and_read(self, RIG_PARAMS, dict(Rig.default().params), read_only=names)
        values = declare_and_read(self, NODE_PARAMS, NODE_DEFAULTS,
                                  read_only=[s.name for s in NODE_PARAMS])
        self.rig = Rig.from_params(rig_values)
        self.camera_height_m = values['camera_height_m']
        self.joint_source = values['joint_source']
        polled = PolledCallbackGroup()
        topic = JOINT_STATES_ABSOLUTE if self.joint_source == 'absolute' else JOINT_STATES
        self._subs = {
            'joints': self.create_subscription(JointState, topic, lambda _: None, sensor_qos(),
                                               callback_group=polled, raw=True),
            'reference': self.create_subscription(PointStamped, REFERENCE_PX, lambda _: None,
                                                  latched_qos(), callback_group=polled, raw=True),
            'tracked': self.create_subscription(PointStamped, END_EFFECTOR_PX, lambda _: None,
                                                sensor_qos(), callback_group=polled, raw=True),
        }
        self._types = {'joints': JointState, 'reference': PointStamped, 'tracked': PointStamped}
        self._pub = self.create_publisher(MarkerArray, ROBOT_MARKERS, markers_qos())
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self._writer = MarkerArrayWriter()
        self.rejects = RejectCounter()
        self.theta = self.alpha = self.set_point_px = self.tracked_px = None
        self.received = {k: 0 for k in self._subs}
        self.published = 0
        self.publish_time_s = 0.0
        self._timer = self.create_timer(1.0 / values['publish_rate_hz'], self.publish_markers)
        self._diag_timer = self.create_timer(values['diagnostics_period_s'],
                                             self._publish_diagnostics)
        self.get_logger().info(f'drawing {topic} at {values["publish_rate_hz"]:g} Hz on '
                               f'{self._pub.topic_name}')

    # --- inputs -----------------------------------------------------------------------------------
    def _newest(self, key: str):
        """The newest queued sample of a polled subscription, deserialized, or None."""
        take = self._subs[key].handle.take_message
        data = None
        while True:
            got = take(self._types[key], True)
            if got is None:
                break
            data = got[0]
            self.received[key] += 1
        return None if data is None else deserialize_message(data, self._types[key])

    def _reject(self, exc: MessageRejected, what: str) -> None:
        if self.rejects.record(exc):
            self.get_logger().warning(f'rejected {what}: {exc} ({self.rejects.total} so far)')

    def poll_inputs(self) -> None:
        """Take the newest joint state, set-point and tracked pixel; reject bad ones."""
        msg = self._newest('joints')
        if msg is not None:
            try:
                theta = joint_state_to_array(msg, ACTIVE_JOINTS)
                alpha = joint_state_to_array(msg, PASSIVE_JOINTS) \
                    if self.joint_source == 'absolute' else None
                fk(self.rig, theta)          # singular angles (no FK) are rejected here
                self.theta, self.alpha = theta, alpha
            except MessageRejected as exc:
                self._reject(exc, 'joint state')
            except ValueError as exc:                      # SingularityError: no FK
                self._reject(MessageRejected('singular', str(exc)), 'joint state')
        for key in ('reference', 'tracked'):
            msg = self._newest(key)
            if msg is None:
                continue
            try:
                px = point_to_pixel(msg)
            except MessageRejected as exc:
                self._reject(exc, key)
                continue
            if key == 'reference':
                self.set_point_px = px
            else:
                self.tracked_px = px

    # --- output -----------------------------------------------------------------------------------
    def drawing(self):
        """The current :class:`~pprobot_model.mechanism.MechanismDrawing`, or None before the
        first joint state."""
        if self.theta is None:
            return None
        return mechanism_drawing(self.rig, self.theta, self.alpha, self.set_point_px,
                                 self.tracked_px, self.camera_height_m)

    def publish_markers(self) -> None:
        t0 = time.perf_counter()
        self.poll_inputs()
        d = self.drawing()
        if d is None:
            return
        # serialized in place (MarkerArrayWriter): rclpy's conversion of ~20 markers costs ~20x more
        self._pub.publish(self._writer.serialize(d, self.get_clock().now().nanoseconds))
        self.published += 1
        self.publish_time_s = time.perf_counter() - t0

    def _publish_diagnostics(self) -> None:
        values = {'published': self.published, 'publish_time_s': self.publish_time_s,
                  'joint_source': self.joint_source, 'rejected_messages': self.rejects.total,
                  **{f'received_{k}': v for k, v in self.received.items()},
                  **{f'rejected_{k}': v for k, v in self.rejects.counts.items()}}
        level = 'OK' if self.theta is not None else 'WARN'
        status = make_diagnostic_status(diagnostic_name(NODE_NAME, 'markers'), level, values,
                                        message='drawing' if self.theta is not None
                                        else 'waiting for joint states')
        self._pub_diag.publish(make_diagnostic_array(self.get_clock().now(), [status]))


def main(args=None) -> int:
    """Entry point of ``robot_markers_node``; 0 after a normal shutdown, 2 on bad parameters
    (:func:`~pprobot_interfaces.node_main.run_spinning_node`)."""
    return run_spinning_node(NODE_NAME, RobotMarkersNode, args)


if __name__ == '__main__':
    sys.exit(main())
