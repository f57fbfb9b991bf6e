"""tracker_node: the vision computer of the rig, camera images in, marker pixels out.

Subscribes ``camera/image_raw`` (mono8, 128 x 128) and publishes ``end_effector_px``
(PointStamped, x = column, y = row, px, ``header.stamp`` copied from the image) for every frame
in which :class:`~pprobot_vision.tracker.MarkerTracker` is confident; a lost frame publishes
nothing.  Images of the wrong size, encoding, step or length, or with an unset stamp, are
dropped and counted by reason, with a warning at most every ``warn_throttle_s`` per reason.
``/diagnostics`` at ``diagnostics_period_s``: processing time p50/p99, image age (stamp to
end of processing), lost frames by reason, re-acquisitions, rejected images by reason.

In lockstep (``lockstep: true``, with the plant's) the plant waits for an answer to every
frame: a lost frame is answered with a point whose x and y are NaN ("no measurement", which the
lockstep controller treats as no new sample), an image whose stamp was already measured (the
plant sent it again) is answered again without measuring it twice (the tracker's region of
interest would move), and the streams are reliable.

Executor, by measurement (``bench/tracker.py``; the figures are in bench/README.md):
``events`` (``EventsExecutor``) gives a lower image -> pixel latency at less CPU than
``single_threaded``, and is the default.  Most of the latency is not the tracker's: after the
5 ms sleep between images every call runs with cold caches (``roi_paced_us`` in the bench).

Run: ``ros2 run pprobot_vision tracker_node --ros-args --params-file config/vision.yaml``.
A bad parameter prints ``tracker: <parameter>: <why>`` on stderr and exits with code 2.
"""
from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Image

from pprobot_interfaces.node_main import run_spinning_node
from pprobot_interfaces.contract import (
    CAMERA_FRAME, CAMERA_IMAGE, DIAGNOSTICS, END_EFFECTOR_PX, NAMESPACE, TRACKER_NODE,
    diagnostics_qos, stream_qos,
)
from pprobot_interfaces import (
    MessageRejected, RejectCounter, check_stamp, diagnostic_name, image_to_array,
    make_diagnostic_array, make_diagnostic_status, node_clock_ns,
)
from pprobot_interfaces.cdr import point_template, read_image
from pprobot_interfaces.parameters import ParameterGuard, declare_and_read
from pprobot_model.params import ParamSpec
from pprobot_model.registry import TRACKER_EXECUTORS, node_params
from pprobot_interfaces.realtime import LoopStats

from .tracker import LOST_REASONS, MarkerTracker, TrackerConfig

__all__ = ['TrackerNode', 'NODE_PARAMS', 'EXECUTORS', 'main']

EXECUTORS = TRACKER_EXECUTORS
"""Values of the ``executor`` parameter."""

NODE_PARAMS: tuple[ParamSpec, ...] = node_params(TRACKER_NODE)
"""Every parameter of the node, as the graph-wide registry lists it: the tracker's, then the
node's own (:data:`pprobot_model.registry.TRACKER_NODE_OWN`)."""

_READ_ONLY = ('diagnostics_period_s', 'executor', 'lockstep')
_DEFAULTS = {**TrackerConfig().as_params(), 'diagnostics_period_s': 1.0,
             'warn_throttle_s': 5.0, 'executor': 'events', 'lockstep': False}
_LOST = (math.nan, math.nan, 0.0)
_SPIN_TIMEOUT_S = 0.5
"""Longest wait of one ``spin_once`` [s] (the loop re-checks ``rclpy.ok()`` after it)."""
_STATS_WINDOW = 1000
"""Images over which the processing-time and image-age percentiles are taken."""


class TrackerNode(Node):
    """Tracks the end-effector marker in ``camera/image_raw`` and publishes its pixels.

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides`` ...).

    Raises
    ------
    ParameterError
        If a parameter is missing, of the wrong kind or out of its range; the message starts
        with the parameter's name.
    """

    def __init__(self, **kwargs):
        super().__init__(TRACKER_NODE, namespace=NAMESPACE, **kwargs)
        values = declare_and_read(self, NODE_PARAMS, _DEFAULTS, read_only=_READ_ONLY)
        self.executor_kind: str = values['executor']
        self._tracker = MarkerTracker(TrackerConfig.from_params(values))   # loads its search
        self._rejects = RejectCounter(throttle_s=values['warn_throttle_s'])
        self._lost = RejectCounter(throttle_s=values['warn_throttle_s'])
        self._guard = ParameterGuard(self, NODE_PARAMS, values, self._build, self._apply)
        self._processing = LoopStats(_STATS_WINDOW)
        self._age = LoopStats(_STATS_WINDOW)
        self._frames = 0
        self._fixes = 0
        self._reacquisitions = 0
        self._last_reason = ''
        self._frames_at_report = 0
        self._rejects_at_report = 0
        self._now_ns = node_clock_ns(self)
        self._point = point_template(CAMERA_FRAME)     # published raw: fill(stamp, (x, y, 0))
        self._answer = None                            # the last bytes published
        self.lockstep = values['lockstep']
        self._last_stamp_ns = None
        self.repeats = 0
        self._publisher = self.create_publisher(PointStamped, END_EFFECTOR_PX,
                                                stream_qos(self.lockstep))
        self._diagnostics = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self._subscription = self.create_subscription(Image, CAMERA_IMAGE, self._on_image,
                                                      stream_qos(self.lockstep, 100), raw=True)
        self._timer = self.create_timer(values['diagnostics_period_s'],
                                        self._publish_diagnostics)
        self.get_logger().info(
            f'tracking {self._subscription.topic_name} -> {self._publisher.topic_name} '
            f'({self.executor_kind} executor)')

    # --- parameters -------------------------------------------------------------------------------
    @staticmethod
    def _build(values: dict) -> tuple[TrackerConfig, float]:
        return TrackerConfig.from_params(values), values['warn_throttle_s']

    def _apply(self, built: tuple[TrackerConfig, float]) -> None:
        # parameter callbacks run on the executor's thread, between two image callbacks
        self._tracker.config, throttle_s = built
        self._rejects.throttle_s = self._lost.throttle_s = throttle_s

    # --- images -----------------------------------------------------------------------------------
    def _on_image(self, raw: bytes) -> None:
        start = time.perf_counter()
        try:
            msg = read_image(raw)
            pixels = image_to_array(msg)
            stamp_ns = check_stamp(msg.header.stamp)
        except MessageRejected as exc:
            if self._rejects.record(exc):
                self.get_logger().warning(
                    f'dropped {CAMERA_IMAGE}: {exc} '
                    f'({self._rejects.count(exc.reason)} so far)')
            return
        if self.lockstep and stamp_ns == self._last_stamp_ns:
            self._publisher.publish(self._answer)     # the same answer again
            self.repeats += 1
            return
        self._last_stamp_ns = stamp_ns
        self._frames += 1
        result = self._tracker.update(pixels)
        if not result.found and self.lockstep:
            self._answer = self._point.fill(stamp_ns, _LOST)
            self._publisher.publish(self._answer)
        if result.found:
            self._answer = self._point.fill(stamp_ns, (result.x_px, result.y_px, 0.0))
            self._publisher.publish(self._answer)
            self._fixes += 1
            self._last_reason = ''
            if result.reacquired:
                self._reacquisitions += 1
        else:
            self._last_reason = result.reason
            if self._lost.record(result.reason):
                self.get_logger().warning(
                    f'marker lost: {result.reason} '
                    f'({self._lost.count(result.reason)} frames so far)')
        self._processing.add(time.perf_counter() - start)
        self._age.add((self._now_ns() - stamp_ns) * 1e-9)

    # --- diagnostics ------------------------------------------------------------------------------
    def diagnostic_values(self) -> dict[str, object]:
        """Counters and timing as a flat dict (the /diagnostics key/values, in order).

        Times: ``processing_*_us`` [µs] from the image callback's start to the publication;
        ``image_age_*_ms`` [ms] from the image's stamp (the exposure) to the end of its
        processing, on the node's ROS clock (meaningful when the camera stamps with the same
        clock, as the plant does).
        """
        processing = self._processing.summary()
        age = self._age.summary()
        values: dict[str, object] = {
            'frames': self._frames,
            'fixes_published': self._fixes,
            'lost_frames': self._lost.total,
        }
        values.update((f'lost_{reason}', self._lost.count(reason)) for reason in LOST_REASONS)
        values.update({
            'reacquisitions': self._reacquisitions,
            'tracking': self._tracker.tracking,
            'processing_p50_us': processing['p50_s'] * 1e6,
            'processing_p99_us': processing['p99_s'] * 1e6,
            'processing_max_us': self._processing.max_s * 1e6,
            'image_age_p50_ms': age['p50_s'] * 1e3,
            'image_age_p99_ms': age['p99_s'] * 1e3,
            'lockstep': self.lockstep, 'lockstep_repeated_answers': self.repeats,
        })
        values.update(self._rejects.as_diagnostic_values('rejected'))
        return values

    def _publish_diagnostics(self) -> None:
        values = self.diagnostic_values()
        new_frames = self._frames - self._frames_at_report
        new_rejects = self._rejects.total - self._rejects_at_report
        self._frames_at_report = self._frames
        self._rejects_at_report = self._rejects.total
        level, message = 'OK', 'tracking'
        if new_rejects:
            level, message = 'WARN', f'{new_rejects} images rejected since the last report'
        elif new_frames == 0:
            level, message = 'WARN', f'no images on {self._subscription.topic_name}'
        elif self._last_reason:
            level, message = 'WARN', f'marker lost ({self._last_reason})'
        status = make_diagnostic_status(diagnostic_name(TRACKER_NODE, 'tracking'), level,
                                        values, message)
        self._diagnostics.publish(make_diagnostic_array(self.get_clock().now(), [status]))


def _make_executor(kind: str):
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def main(args=None) -> int:
    """Entry point of ``tracker_node``; returns the exit code.

    Exit codes: 0 after a normal shutdown (Ctrl-C, SIGINT, SIGTERM or an external
    ``rclpy.shutdown``); 2 when the arguments or a parameter are bad (unreadable parameter
    file, value of the wrong kind or out of range), with ``tracker: <why>`` on stderr
    (:func:`~pprobot_interfaces.node_main.run_spinning_node`, with the executor of the node's
    ``executor`` parameter).
    """
    return run_spinning_node(TRACKER_NODE, TrackerNode, args,
                             make_executor=lambda node: _make_executor(node.executor_kind),
                             spin_timeout_s=_SPIN_TIMEOUT_S)


if __name__ == '__main__':
    sys.exit(main())
