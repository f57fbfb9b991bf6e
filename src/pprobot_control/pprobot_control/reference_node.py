"""reference_node: the set-point generator, ``reference_px`` on every change and nothing between.

``ros2 run pprobot_control reference_node --ros-args --params-file config/reference.yaml
[--params-file config/experiments/<x>.yaml]``

Publishes the desired image position ``X_i*`` (``reference_px``, PointStamped, x = column,
y = row [px], frame ``pprobot_camera``) with reliable, transient-local QoS, so a controller
started later still receives the current set-point.  The shapes are
:class:`pprobot_model.reference.Reference`'s (the paper's square waves, a step, a constant),
timed from the closed loop's start: the first value is published at once, each later one at
the instant it takes effect (``header.stamp`` = that instant on the node's clock).  Between two
changes the node sleeps: a one-shot timer is armed for the next change
(:meth:`~pprobot_model.reference.Reference.next_change_s`), never a fast periodic timer.

The time origin (``start_on_first_command``, default true) is the arrival of the first
``motor_torques``: the controller starts when it has every input, the reference's among them,
so the reference and the loop start together as in the offline experiment (where both start at
``t = 0``), whatever the order and the start-up times of the processes.  Until then the node
holds the value at ``t = 0``; it then drops its ``motor_torques`` subscription (a controller
restart later does not restart the reference).  With ``start_on_first_command: false`` the
origin is the node's own start.

In lockstep (``lockstep: true``, which needs ``use_sim_time: true``) the origin is the
simulated time of tick 0 (:data:`~pprobot_interfaces.contract.SIM_EPOCH_NS`) and every
set-point is published one segment ahead, stamped with the instant it takes effect
(:func:`pprobot_model.reference.set_points`, the offline experiment's own): the controller
applies it at that tick whatever the delays of this node.  QoS then keeps the last 10.

Every parameter of :data:`~pprobot_model.reference.REFERENCE_PARAMS` is changeable at runtime
(validated by a :class:`~pprobot_interfaces.parameters.ParameterGuard`, refused with the reason
otherwise).  A change of ``kind``, ``frequency_hz`` or ``step_time_s`` restarts the reference
(its time origin becomes the change); a change of ``centre_px`` or ``amplitude_px`` only
re-evaluates it, keeping its phase.  Either way the new value is published at once.
``/diagnostics`` every ``diagnostics_period_s``.  A bad parameter at start prints
``reference: <parameter>: <reason>`` on stderr and exits with code 2.
"""
from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from sensor_msgs.msg import JointState

from pprobot_interfaces.node_main import run_spinning_node
from pprobot_interfaces import (
    CAMERA_FRAME, DIAGNOSTICS, MOTOR_TORQUES, NAMESPACE, REFERENCE_NODE, REFERENCE_PX,
    command_qos, diagnostic_name, diagnostics_qos, fill_point,
    make_diagnostic_array, make_diagnostic_status,
)
from pprobot_interfaces.contract import SIM_EPOCH_NS, reference_qos
from rclpy.clock import Clock, ClockType
from pprobot_interfaces.parameters import ParameterGuard, declare_and_read
from pprobot_model.params import ParameterError, ParamSpec
from pprobot_model.registry import node_params
from pprobot_model.reference import Reference, ReferenceConfig, segment_value, set_points

__all__ = ['ReferenceNode', 'NODE_PARAMS', 'NODE_DEFAULTS', 'RESTARTING', 'segment_value', 'main']

NODE_PARAMS: tuple[ParamSpec, ...] = node_params(REFERENCE_NODE)
"""Every parameter of the node, as the graph-wide registry lists it: the reference's, then the
node's own (:data:`pprobot_model.registry.REFERENCE_NODE_OWN`)."""

NODE_DEFAULTS: dict[str, Any] = {'diagnostics_period_s': 1.0, 'start_on_first_command': True,
                                 'lockstep': False}
"""Defaults of the node's own parameters (the reference's come from config/reference.yaml)."""

RESTARTING = ('kind', 'frequency_hz', 'step_time_s')
"""Parameters whose change restarts the reference's time origin."""

_NS = 1_000_000_000
_AHEAD_CHECK_S = 0.01
"""Lockstep: how often (wall time) the node checks whether the next set-point is due out [s]."""


class ReferenceNode(Node):
    """The reference generator node ``/pprobot/reference`` (see the module docstring).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides`` ...).

    Raises
    ------
    ParameterError
        At construction, naming the first missing or bad parameter.
    """

    def __init__(self, **kwargs):
        super().__init__(REFERENCE_NODE, namespace=NAMESPACE, **kwargs)
        values = declare_and_read(self, NODE_PARAMS, NODE_DEFAULTS,
                                  read_only=('diagnostics_period_s', 'start_on_first_command',
                                             'lockstep'))
        self.lockstep = values['lockstep']
        if self.lockstep and not self.get_parameter('use_sim_time').value:
            raise ParameterError('lockstep', 'lockstep needs use_sim_time: true (the set-points '
                                 'are timed in simulated time)')
        self.reference = Reference(ReferenceConfig.from_params(values))
        self._guard = ParameterGuard(self, NODE_PARAMS, values, self._build, self._apply)
        self._clock = self.get_clock()
        self._msg = PointStamped()
        self._msg.header.frame_id = CAMERA_FRAME
        self._pub = self.create_publisher(PointStamped, REFERENCE_PX, reference_qos(self.lockstep))
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self._timer = None
        self.publications = 0
        self.restarts = 0
        self.value_px: tuple[float, float] = (math.nan, math.nan)
        self.next_change_s = math.inf
        self.t0_ns = self._clock.now().nanoseconds
        self._start_sub = None
        if self.lockstep:
            self.t0_ns = SIM_EPOCH_NS
            self._ahead = set_points(self.reference, self.t0_ns)
            self._queued: list = []          # published set-points not yet in force
            self._publish_ahead()
            self._ahead_timer = self.create_timer(_AHEAD_CHECK_S, self._publish_ahead,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            # waiting for the loop: the first motor_torques (raw: nothing is decoded) sets the origin
            self._start_sub = (self.create_subscription(JointState, MOTOR_TORQUES,
                                                        self._on_first_command, command_qos(),
                                                        raw=True)
                               if values['start_on_first_command'] else None)
            self._publish_segment(0.0, self.t0_ns)
        self._diag_timer = self.create_timer(values['diagnostics_period_s'],
                                             self._publish_diagnostics)
        self.get_logger().info(f'{self._describe()} -> {self._pub.topic_name}')

    def _describe(self) -> str:
        c = self.reference.config
        if c.kind == 'constant':
            return f'constant reference {c.centre_px} px'
        if c.kind == 'step':
            return f'step of {c.amplitude_px} px from {c.centre_px} px at {c.step_time_s:g} s'
        return (f'square waves about {c.centre_px} px, amplitude {c.amplitude_px} px, '
                f'frequency {c.frequency_hz} Hz')

    # --- publishing -----------------------------------------------------------------------------
    def _publish_segment(self, t_s: float, stamp_ns: int) -> None:
        """Publish the value of the segment starting at ``t_s`` [s] and arm the next change."""
        ref = self.reference
        self.value_px = segment_value(ref, t_s)
        fill_point(self._msg, self.value_px, stamp_ns)
        self._pub.publish(self._msg)
        self.publications += 1
        self.next_change_s = ref.next_change_s(t_s)
        self._arm()

    def _publish_ahead(self) -> None:
        """Lockstep: publish set-points until one not yet in force is out (one segment ahead)."""
        now_ns = self._clock.now().nanoseconds
        while self._queued and self._queued[0][0] <= now_ns:
            self.value_px = self._queued.pop(0)[1]
        while len(self._queued) < 1:
            item = next(self._ahead, None)
            if item is None:
                break
            stamp_ns, value = item
            fill_point(self._msg, value, stamp_ns)
            self._pub.publish(self._msg)
            self.publications += 1
            if stamp_ns <= now_ns or self.publications == 1:
                self.value_px = value
            else:
                self._queued.append(item)
        self.next_change_s = ((self._queued[0][0] - self.t0_ns) / _NS if self._queued
                              else math.inf)

    @property
    def waiting_for_loop(self) -> bool:
        """True until the first ``motor_torques`` (with ``start_on_first_command``)."""
        return self._start_sub is not None

    def _on_first_command(self, _raw: bytes) -> None:
        if self._start_sub is None:
            return
        self._stop_waiting()
        self.t0_ns = self._clock.now().nanoseconds
        self.next_change_s = self.reference.next_change_s(0.0)
        self._arm()
        self.get_logger().info('closed loop started (first motor_torques): reference time origin set')

    def _stop_waiting(self) -> None:
        sub, self._start_sub = self._start_sub, None
        if sub is not None:
            self.destroy_subscription(sub)

    def _arm(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if math.isinf(self.next_change_s) or self.waiting_for_loop or self.lockstep:
            return
        due_ns = self.t0_ns + int(round(self.next_change_s * _NS))
        delay_ns = max(due_ns - self._clock.now().nanoseconds, 1)
        self._timer = self.create_timer(delay_ns / _NS, self._on_change)

    def _on_change(self) -> None:
        # the timer fires at or after the change instant; a late wake-up (a suspended process)
        # publishes the segment it wakes up in
        now_ns = self._clock.now().nanoseconds
        t_due = self.next_change_s
        t_now = (now_ns - self.t0_ns) / _NS
        if t_now < self.reference.next_change_s(t_due):
            self._publish_segment(t_due, self.t0_ns + int(round(t_due * _NS)))
        else:
            self._publish_segment(t_now, now_ns)

    # --- parameters -----------------------------------------------------------------------------
    def _build(self, values: dict) -> tuple[ReferenceConfig, bool]:
        config = ReferenceConfig.from_params(values)
        old = self.reference.config
        restart = any(getattr(config, name) != getattr(old, name) for name in RESTARTING)
        return config, restart

    def _apply(self, built: tuple[ReferenceConfig, bool]) -> None:
        # called by the executor, on the node's only thread: no race with the change timer
        config, restart = built
        self.reference = Reference(config)
        now_ns = self._clock.now().nanoseconds
        if self.lockstep:
            # from the next tick of simulated time on; a restart moves the origin there
            if restart:
                self.t0_ns = now_ns
                self.restarts += 1
            t_s = (now_ns - self.t0_ns) / _NS
            self._queued = []
            self._ahead = set_points(self.reference, self.t0_ns, t_s)
            self._publish_ahead()
            self.get_logger().info(f'{"restarted" if restart else "re-evaluated"}: '
                                   f'{self._describe()} (lockstep)')
            return
        if restart:
            self.t0_ns = now_ns
            self.restarts += 1
            self._stop_waiting()          # an explicit restart starts the reference now
        t_s = 0.0 if self.waiting_for_loop else (now_ns - self.t0_ns) / _NS
        self._publish_segment(t_s, now_ns)
        self.get_logger().info(f'{"restarted" if restart else "re-evaluated"}: {self._describe()}; '
                               f'now {self.value_px} px')

    # --- diagnostics ----------------------------------------------------------------------------
    def diagnostic_values(self) -> dict[str, object]:
        """Current value [px], timing [s], counters (the /diagnostics key/values)."""
        c = self.reference.config
        # while waiting for the loop the reference's clock stands at 0
        t_s = 0.0 if self.waiting_for_loop else (self._clock.now().nanoseconds - self.t0_ns) / _NS
        return {
            'kind': c.kind, 'x_px': self.value_px[0], 'y_px': self.value_px[1],
            'time_since_start_s': t_s,
            'waiting_for_loop': self.waiting_for_loop,
            'next_change_in_s': self.next_change_s - t_s if math.isfinite(self.next_change_s) else -1.0,
            'publications': self.publications, 'restarts': self.restarts,
            'refused_parameter_changes': self._guard.refused,
            'subscribers': self._pub.get_subscription_count(),
        }

    def _publish_diagnostics(self) -> None:
        message = self._describe() + (' (waiting for the first motor_torques to start)'
                                      if self.waiting_for_loop else '')
        status = make_diagnostic_status(diagnostic_name(REFERENCE_NODE, 'reference'), 'OK',
                                        self.diagnostic_values(), message=message)
        self._pub_diag.publish(make_diagnostic_array(self._clock.now(), [status]))


def main(args=None) -> int:
    """Entry point of ``reference_node``; returns the exit code.

    Exit codes: 0 after a normal shutdown (Ctrl-C, SIGINT, SIGTERM); 2 when the arguments or a
    parameter are bad, with ``reference: <why>`` on stderr
    (:func:`~pprobot_interfaces.node_main.run_spinning_node`).
    """
    return run_spinning_node(REFERENCE_NODE, ReferenceNode, args)


if __name__ == '__main__':
    sys.exit(main())
