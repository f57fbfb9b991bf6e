"""The controller's input stage: every queued sample of its four subscriptions, read and fed.

The controller takes its samples itself, with ``take_message(..., raw=True)`` at the start of a
tick (no executor on the hot path), reads them with the wire layer's raw-CDR readers
(:mod:`pprobot_interfaces.cdr`) and validates them as the contract does; a bad sample is counted
by reason on its stream (:class:`InputStream`) and dropped.  Two stages, one per mode of time:

- :meth:`ControllerInputs.poll_real_time` feeds the core directly: every incremental encoder
  sample (for the velocity), the newest absolute sample (S is rebuilt once), the newest vision
  sample and, every :data:`REFERENCE_POLL_TICKS` ticks, the newest reference; a stamp far from
  the node's clock is refused;
- :meth:`ControllerInputs.poll_lockstep` offers every sample to
  :class:`pprobot_model.lockstep.LockstepInputs`, which hands it to the core at the tick the rig
  delivers it (a NaN pixel is the tracker's "lost" answer); a stamp far from the simulated time
  of the tick awaited is refused (a forged stamp on the tick grid would otherwise move the
  controller's tick and stall the graph).

Both stages check a sample in one order (structure and values, frame, stamp, the stamp's
distance), so a bad sample is counted under the same reason in either mode.
"""
from __future__ import annotations

import math
from typing import Callable

from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState

from pprobot_interfaces import (ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, DEFAULT_STAMP_TOLERANCE_S,
                                END_EFFECTOR_PX, JOINT_STATES, JOINT_STATES_ABSOLUTE, REFERENCE_PX,
                                MessageRejected, RejectCounter, check_stamp, point_to_pixel)
from pprobot_interfaces.cdr import RawJointState, read_point_stamped

__all__ = ['InputStream', 'ControllerInputs', 'INPUTS', 'REFERENCE_POLL_TICKS']

INPUTS = {'joint_states': (JOINT_STATES, JointState), 'absolute': (JOINT_STATES_ABSOLUTE, JointState),
          'vision': (END_EFFECTOR_PX, PointStamped), 'reference': (REFERENCE_PX, PointStamped)}
"""The controller's inputs: name -> (topic, message type)."""

REFERENCE_POLL_TICKS = 8
"""The reference is polled every 8 ticks in real time: it changes a few times a second."""


class InputStream:
    """One polled subscription: its handle, its message type, its reject counter and count."""

    __slots__ = ('name', 'topic', 'sub', 'msg_type', 'rejects', 'taken')

    def __init__(self, name: str, topic: str, sub, msg_type, throttle_s: float):
        self.name, self.topic, self.sub, self.msg_type = name, topic, sub, msg_type
        self.rejects = RejectCounter(throttle_s=throttle_s)
        self.taken = 0


class ControllerInputs:
    """The two input stages over the four streams (module docstring).

    Parameters
    ----------
    streams : dict of str -> InputStream
        Keyed as :data:`INPUTS`.
    warn : callable(str)
        Logs a warning (throttled per reason by each stream's counter).
    """

    def __init__(self, streams: dict[str, InputStream], warn: Callable[[str], None]):
        self.streams = streams
        self._warn = warn
        self._read_js = RawJointState(ACTIVE_JOINTS).read
        self._read_ab = RawJointState(ALL_JOINTS).read
        self._tolerance_ns = int(DEFAULT_STAMP_TOLERANCE_S * 1e9)

    def reject(self, stream: InputStream, exc: MessageRejected) -> None:
        """Count ``exc`` on ``stream``; warn unless throttled."""
        if stream.rejects.record(exc):
            self._warn(f'dropped {stream.topic}: {exc} ({stream.rejects.count(exc.reason)} so far)')

    def _near(self, stamp: int, now_ns: int, clock: str) -> int:
        # a stamp far from the node's clock (a sender with a wrong clock, a forged message)
        # would corrupt the velocity estimate and the staleness checks: refuse it
        if not -self._tolerance_ns <= now_ns - stamp <= self._tolerance_ns:
            raise MessageRejected('bad_stamp', f'stamp {(stamp - now_ns) * 1e-9:+.3f} s from {clock} '
                                  f'(tolerance {DEFAULT_STAMP_TOLERANCE_S:g} s)')
        return stamp

    def joints(self, name: str, now_ns: int | None = None, clock: str = 'the node clock'):
        """Every queued sample of a JointState stream: yields ``(angles [rad], stamp [ns])``;
        with ``now_ns`` a stamp farther than the tolerance from it (``clock`` names it in the
        reason) is refused."""
        stream = self.streams[name]
        read = self._read_js if name == 'joint_states' else self._read_ab
        take = stream.sub.handle.take_message
        while (taken := take(JointState, True)) is not None:
            stream.taken += 1
            try:
                angles, stamp = read(taken[0])
                if now_ns is not None:
                    self._near(stamp, now_ns, clock)
            except MessageRejected as exc:
                self.reject(stream, exc)
                continue
            yield angles, stamp

    def points(self, name: str, now_ns: int | None = None, clock: str = 'the node clock',
               lost_allowed: bool = False):
        """Every queued sample of a PointStamped stream: yields ``(Xi [px] or None, stamp [ns])``;
        ``now_ns`` and ``clock`` as in :meth:`joints`.  With ``lost_allowed`` a sample in the
        camera frame with both coordinates NaN is the tracker's "lost" answer (None)."""
        stream = self.streams[name]
        take = stream.sub.handle.take_message
        while (taken := take(PointStamped, True)) is not None:
            stream.taken += 1
            try:
                m = read_point_stamped(taken[0])
                lost = (lost_allowed and math.isnan(m.point.x) and math.isnan(m.point.y)
                        and m.header.frame_id == CAMERA_FRAME)
                xi = None if lost else point_to_pixel(m, CAMERA_FRAME).tolist()
                stamp = check_stamp(m.header.stamp)
                if now_ns is not None:
                    self._near(stamp, now_ns, clock)
            except MessageRejected as exc:
                self.reject(stream, exc)
                continue
            yield xi, stamp

    def poll_real_time(self, core, now_ns: int, tick: int) -> None:
        """Feed ``core`` every queued sample (module docstring); the handles must be held."""
        for theta, stamp in self.joints('joint_states', now_ns):
            core.joint_state(theta, stamp, now_ns)
        latest = None
        for latest in self.joints('absolute', now_ns):
            pass
        if latest is not None:
            core.absolute(latest[0][:3], latest[0][3:], latest[1], now_ns)
        latest = None
        for latest in self.points('vision', now_ns):
            pass
        if latest is not None:
            core.vision(latest[0], latest[1], now_ns)
        if tick % REFERENCE_POLL_TICKS == 0:
            latest = None
            # the reference is exempt from the stamp check: transient-local, a late joiner
            # gets it with its old stamp
            for latest in self.points('reference'):
                pass
            if latest is not None:
                core.reference(latest[0], latest[1], now_ns)

    def poll_lockstep(self, inputs) -> bool:
        """Offer every queued sample to ``inputs`` (a LockstepInputs); True when the plant sent
        the last computed tick again (it did not get its torque)."""
        resend = False
        last = inputs.stamp_ns(inputs.last_tick) if inputs.last_tick is not None else None
        awaited, clock = inputs.expected_ns(), 'the tick awaited'
        for theta, stamp in self.joints('joint_states', awaited, clock):
            if stamp == last:
                resend = True
            else:
                inputs.offer_joint_state(theta, stamp)
        for angles, stamp in self.joints('absolute', awaited, clock):
            inputs.offer_absolute(angles[:3], angles[3:], stamp)
        for Xi, stamp in self.points('vision', awaited, clock, lost_allowed=True):
            inputs.offer_vision(Xi, stamp)
        for Xi, stamp in self.points('reference'):
            inputs.offer_reference(Xi, stamp)
        return resend
