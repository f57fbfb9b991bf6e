"""Hostile publishers for the fault suite: bad messages of every kind on every input topic.

Each kind (:data:`KINDS`) is one kind of bad message on one topic: NaN and inf values, wrong
lengths, wrong, missing and duplicate joint names, empty messages, zero, malformed and far-off
stamps, wrong frames, images of the wrong size, encoding or step or with truncated data, huge
arrays and images, CDR bytes cut short, and bursts at 20 kHz (images: 2 kHz, ten times their
rate).  Bytes are published raw (``publish(bytes)``), so the nodes receive exactly what is built
here, stamped with the graph's own time (simulated time in lockstep) unless the kind is about
the stamp.  :class:`HostileRig` holds the rig, its monitor and one publisher per input topic.

Used by test_hostile.py (every kind, the rig in lockstep: the closed loop must not notice) and
test_hostile_real_time.py (one kind a topic, the rig in real time: the real-time input paths).
"""
from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState

from faultlib import Graph, Monitor, num
from pprobot_interfaces import (
    ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, CAMERA_IMAGE, END_EFFECTOR_PX, JOINT_STATES,
    JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, REFERENCE_PX, ns_to_stamp, pixel_to_point,
)
from pprobot_interfaces.contract import CLOCK, reference_qos, stream_qos, torque_qos

NOW = object()
"""Stamp placeholder: the graph's time at publication (a fresh, valid stamp)."""


@dataclass(frozen=True)
class Kind:
    """One kind of hostile message.

    Attributes
    ----------
    topic : str
        Input topic (key of :data:`TOPICS`).
    build : callable(now_ns) -> bytes
        The serialized message, stamped from ``now_ns``, the graph's time [ns] (built once per
        publication batch, so stamps are fresh).
    reason : str or None
        Rejection reason the fed node must count (None: the middleware drops the sample before
        any node code runs, so there is nothing to count; only survival and rates are checked).
    rate_hz : float
        Publication rate.
    duration_s : float
        Length of the injection.
    """

    topic: str
    build: Callable[[int], bytes]
    reason: str | None
    rate_hz: float = 2000.0
    duration_s: float = 0.6


TOPICS = {
    # topic key: (message type, topic, QoS by lockstep, node, diagnostics part, counter prefix)
    'motor_torques': (JointState, MOTOR_TORQUES, torque_qos, 'plant', 'torque', 'rejected'),
    'joint_states': (JointState, JOINT_STATES, stream_qos, 'controller', 'control',
                     'rejected_joint_states'),
    'joint_states_absolute': (JointState, JOINT_STATES_ABSOLUTE, stream_qos, 'controller',
                              'control', 'rejected_absolute'),
    'end_effector_px': (PointStamped, END_EFFECTOR_PX, stream_qos, 'controller', 'control',
                        'rejected_vision'),
    'reference_px': (PointStamped, REFERENCE_PX, reference_qos, 'controller', 'control',
                     'rejected_reference'),
    'camera/image_raw': (Image, CAMERA_IMAGE, stream_qos, 'tracker', 'tracking', 'rejected'),
}
"""The nodes' input topics, with the QoS of their own publishers (a function of lockstep)."""

# --- message builders -------------------------------------------------------------------------

THETA = (-2.0, 0.1, 2.1)
ALPHA = (-1.2, -1.3, -1.1)
HOUR_NS = 3600 * 1_000_000_000


def _stamp(msg, stamp, now_ns: int):
    if stamp is NOW:
        msg.header.stamp = ns_to_stamp(now_ns)
    elif isinstance(stamp, FarStamp):
        msg.header.stamp = ns_to_stamp(now_ns + stamp.offset_ns)
    else:
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    return msg


def joints(names=ACTIVE_JOINTS, field='position', values=THETA, stamp=NOW):
    """A JointState with ``values`` in ``field`` (the other fields empty)."""
    def build(now_ns):
        msg = JointState(name=list(names))
        setattr(msg, field, [float(v) for v in values])
        return serialize_message(_stamp(msg, stamp, now_ns))
    return build


@dataclass(frozen=True)
class FarStamp:
    """A stamp ``offset_ns`` away from the graph's time at publication."""

    offset_ns: int


def point(xy=(64.0, 64.0), frame=CAMERA_FRAME, stamp=NOW):
    """A PointStamped (x = column, y = row)."""
    def build(now_ns):
        msg = pixel_to_point(xy, now_ns, frame)
        return serialize_message(_stamp(msg, stamp, now_ns))
    return build


def image(width=128, height=128, encoding='mono8', step=None, data_len=None, stamp=NOW):
    """An Image; ``data_len`` bytes of data (default ``step * height``)."""
    step = width * {'mono8': 1, 'rgb8': 3, '16UC1': 2}.get(encoding, 1) if step is None else step
    data = bytes(step * height if data_len is None else data_len)

    def build(now_ns):
        msg = Image(width=width, height=height, encoding=encoding, step=step, data=data)
        msg.header.frame_id = CAMERA_FRAME
        return serialize_message(_stamp(msg, stamp, now_ns))
    return build


def empty(msg_type):
    """A default-constructed message (every field empty or zero)."""
    return lambda now_ns: serialize_message(msg_type())


def cut(build, n_bytes):
    """The first ``n_bytes`` of a valid message's CDR: not deserializable."""
    return lambda now_ns: build(now_ns)[:n_bytes]


def huge(build):
    """Built once (at the first publication): a huge message costs a few ms to serialize."""
    raw = []

    def once(now_ns):
        if not raw:
            raw.append(build(now_ns))
        return raw[0]
    return once


NAN, INF = math.nan, math.inf
VALID_TORQUE = joints(field='effort', values=(0.0, 0.0, 0.0))

KINDS = {
    # plant: motor_torques
    'torque_nan': Kind('motor_torques', joints(field='effort', values=(NAN, 0.0, 0.0)), 'non_finite'),
    'torque_inf': Kind('motor_torques', joints(field='effort', values=(0.0, INF, 0.0)), 'non_finite'),
    'torque_minus_inf': Kind('motor_torques', joints(field='effort', values=(0.0, 0.0, -INF)),
                             'non_finite'),
    'torque_too_few_efforts': Kind('motor_torques', joints(field='effort', values=(0.1, 0.1)),
                                   'wrong_length'),
    'torque_too_many_efforts': Kind('motor_torques', joints(field='effort', values=(0.1,) * 4),
                                    'wrong_length'),
    'torque_wrong_names': Kind('motor_torques', joints(('a', 'b', 'c'), 'effort', (0.1,) * 3),
                               'missing_name'),
    'torque_missing_joint': Kind('motor_torques', joints(('theta1', 'theta2'), 'effort', (0.1,) * 2),
                                 'missing_name'),
    'torque_duplicate_names': Kind('motor_torques',
                                   joints(('theta1', 'theta1', 'theta3'), 'effort', (0.1,) * 3),
                                   'duplicate_name'),
    'torque_empty': Kind('motor_torques', empty(JointState), 'missing_name'),
    # 40 kB: a 10^5-value one is fragmented, and a fragmented best-effort sample never completes
    # in the depth-1 history of motor_torques that the controller refills every 0.5 ms
    'torque_huge_array': Kind('motor_torques', huge(joints(field='effort', values=np.zeros(5000))),
                              'wrong_length', rate_hz=100.0),
    'torque_cdr_cut_short': Kind('motor_torques', cut(VALID_TORQUE, 30), 'wrong_length', rate_hz=100.0),
    'torque_burst_20khz': Kind('motor_torques', joints(field='effort', values=(NAN,) * 3),
                               'non_finite', rate_hz=20000.0, duration_s=1.0),
    # controller: joint_states
    'joints_nan': Kind('joint_states', joints(values=(NAN, 0.1, 2.1)), 'non_finite'),
    'joints_inf': Kind('joint_states', joints(values=(-2.0, INF, 2.1)), 'non_finite'),
    'joints_wrong_names': Kind('joint_states', joints(('theta1', 'theta2', 'thetaX')), 'missing_name'),
    'joints_duplicate_names': Kind('joint_states', joints(('theta1', 'theta2', 'theta2')),
                                   'duplicate_name'),
    'joints_too_few_positions': Kind('joint_states', joints(values=THETA[:2]), 'wrong_length'),
    'joints_empty': Kind('joint_states', empty(JointState), 'missing_name'),
    'joints_zero_stamp': Kind('joint_states', joints(stamp=(0, 0)), 'bad_stamp'),
    'joints_nanosec_overflow': Kind('joint_states', joints(stamp=(1_800_000_000, 2_000_000_000)),
                                    'bad_stamp'),
    'joints_negative_stamp': Kind('joint_states', joints(stamp=(-5, 0)), 'bad_stamp'),
    'joints_stamp_an_hour_ahead': Kind('joint_states', joints(stamp=FarStamp(HOUR_NS)), 'bad_stamp'),
    'joints_cdr_cut_short': Kind('joint_states', cut(joints(), 40), 'wrong_length'),
    # 800 kB a sample: at 20 Hz (16 MB/s) a robustness test; at 200 Hz the 160 MB/s of DDS
    # reassembly alone takes the cores the 2 kHz loop needs
    'joints_huge_array': Kind('joint_states', huge(joints(values=np.zeros(100_000))), 'wrong_length',
                              rate_hz=20.0),
    'joints_burst_20khz': Kind('joint_states', joints(values=(NAN,) * 3), 'non_finite',
                               rate_hz=20000.0, duration_s=1.0),
    # controller: joint_states_absolute
    'absolute_nan': Kind('joint_states_absolute', joints(ALL_JOINTS, values=THETA + (NAN, -1.3, -1.1)),
                         'non_finite', rate_hz=200.0),
    'absolute_theta_only': Kind('joint_states_absolute', joints(ACTIVE_JOINTS), 'missing_name',
                                rate_hz=200.0),
    'absolute_too_few_positions': Kind('joint_states_absolute', joints(ALL_JOINTS, values=THETA),
                                       'wrong_length', rate_hz=200.0),
    'absolute_zero_stamp': Kind('joint_states_absolute', joints(ALL_JOINTS, values=THETA + ALPHA,
                                                                stamp=(0, 0)), 'bad_stamp',
                                rate_hz=200.0),
    'absolute_cdr_cut_short': Kind('joint_states_absolute', cut(joints(ALL_JOINTS, values=THETA + ALPHA), 50),
                                   'wrong_length', rate_hz=200.0),
    # controller: end_effector_px
    'vision_nan': Kind('end_effector_px', point((NAN, 64.0)), 'non_finite', rate_hz=400.0),
    'vision_inf': Kind('end_effector_px', point((64.0, -INF)), 'non_finite', rate_hz=400.0),
    'vision_wrong_frame': Kind('end_effector_px', point(frame='world'), 'wrong_frame', rate_hz=400.0),
    'vision_zero_stamp': Kind('end_effector_px', point(stamp=(0, 0)), 'bad_stamp', rate_hz=400.0),
    'vision_empty': Kind('end_effector_px', empty(PointStamped), 'wrong_frame', rate_hz=400.0),
    'vision_cdr_cut_short': Kind('end_effector_px', cut(point(), 20), 'wrong_length', rate_hz=400.0),
    # one coordinate NaN: both NaN in the camera frame is the lockstep tracker's "lost" answer
    'vision_burst_20khz': Kind('end_effector_px', point((NAN, 64.0)), 'non_finite', rate_hz=20000.0,
                               duration_s=1.0),
    # controller: reference_px
    'reference_nan': Kind('reference_px', point((NAN, 64.0)), 'non_finite', rate_hz=20.0),
    'reference_wrong_frame': Kind('reference_px', point((70.0, 60.0), frame='world'), 'wrong_frame',
                                  rate_hz=20.0),
    # tracker: camera/image_raw
    'image_rgb8': Kind('camera/image_raw', image(encoding='rgb8'), 'wrong_encoding', rate_hz=200.0),
    'image_16uc1': Kind('camera/image_raw', image(encoding='16UC1'), 'wrong_encoding', rate_hz=200.0),
    'image_64x64': Kind('camera/image_raw', image(64, 64), 'wrong_size', rate_hz=200.0),
    'image_row_padding': Kind('camera/image_raw', image(step=136), 'wrong_step', rate_hz=200.0),
    'image_truncated_data': Kind('camera/image_raw', image(data_len=1000), 'wrong_length',
                                 rate_hz=200.0),
    'image_zero_stamp': Kind('camera/image_raw', image(stamp=(0, 0)), 'bad_stamp', rate_hz=200.0),
    'image_nanosec_overflow': Kind('camera/image_raw', image(stamp=(1_800_000_000, 1_500_000_000)),
                                   'bad_stamp', rate_hz=200.0),
    'image_empty': Kind('camera/image_raw', empty(Image), 'wrong_encoding', rate_hz=200.0),
    # 256 kB, 16 times the rig's images (a 1 MB one never completes in the depth-5 history)
    'image_huge_512x512': Kind('camera/image_raw', huge(image(512, 512)), 'wrong_size',
                               rate_hz=20.0),
    # the tracker's subscription is typed: the middleware fails to deserialize these and drops
    # them before the node's code runs, so there is nothing for it to count
    'image_cdr_cut_short': Kind('camera/image_raw', cut(image(), 60), None, rate_hz=200.0),
    'image_burst_2khz': Kind('camera/image_raw', image(encoding='rgb8'), 'wrong_encoding',
                             rate_hz=2000.0, duration_s=1.0),
}

# The bursts beyond the readers' histories last: each leaves its node a backlog that reliable
# repairs can keep arriving for seconds after the drain saw it steady, and the kind after it is
# checked for "the loop does not notice" (the plant timed out for a torque during absolute_nan,
# after joints_burst_20khz, in two fresh-clone CIs of 2026-12-20, one of them on a quiet machine).
# After a burst only bursts follow, whose own checks allow a disturbed loop.
KINDS = {**{k: v for k, v in KINDS.items() if '_burst_' not in k},
         **{k: v for k, v in KINDS.items() if '_burst_' in k}}

BURSTS_MAY_DAMP = {'vision_burst_20khz'}
"""Kinds after which damping is a correct reaction in real time: 100 hostile samples per real one
evict the real ones from the keep-last-5 history of end_effector_px, so vision can go stale (in
lockstep the history holds 10 000 and the plant waits for the real answer)."""


# --- the rig ---------------------------------------------------------------------------------

class Prepared(NamedTuple):
    """A kind about to be injected (:meth:`HostileRig.prepare`)."""

    kind: Kind
    node: str
    """The node the topic feeds."""
    part: str
    """Its diagnostics part that counts the rejections."""
    counter: str | None
    """The count's key (None: the middleware drops the kind, nothing to count)."""
    counted0: float
    """The count before the injection."""
    restarted: list
    """Nodes restarted first (an earlier kind killed them)."""


class HostileRig:
    """A running rig, its monitor and one hostile publisher per input topic.

    Parameters
    ----------
    graph : Graph
    monitor : Monitor
    lockstep : bool
        The graph runs in lockstep: publishers take the lockstep QoS (reliable, so that they
        match the nodes' reliable subscriptions) and stamps are the graph's simulated time, read
        from ``/clock``; else the QoS of the rig's own publishers and the wall clock.
    """

    def __init__(self, graph: Graph, monitor: Monitor, lockstep: bool):
        self.graph, self.monitor, self.lockstep = graph, monitor, lockstep
        node = monitor.probe.node
        self.publishers = {key: node.create_publisher(t, topic, qos(lockstep))
                           for key, (t, topic, qos, *_) in TOPICS.items()}
        self._clock = None
        self._sim_ns = 0
        if lockstep:
            newest = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                reliability=ReliabilityPolicy.BEST_EFFORT)
            self._clock = node.create_subscription(Clock, CLOCK, lambda _: None, newest,
                                                   callback_group=monitor.group, raw=True)

    def now_ns(self) -> int:
        """The graph's time [ns]: the newest ``/clock`` in lockstep, else the wall clock."""
        if self._clock is None:
            return time.time_ns()
        while (r := self._clock.handle.take_message(Clock, True)) is not None:
            sec, nanosec = struct.unpack_from('<iI', r[0], 4)   # CDR little-endian after the header
            self._sim_ns = sec * 1_000_000_000 + nanosec
        return self._sim_ns

    def ensure_running(self) -> list[str]:
        """Restart the nodes an earlier kind killed (each test starts from a running rig);
        returns their names."""
        dead = [n for n, alive in self.graph.alive().items() if not alive]
        if dead:
            t = time.time_ns()
            self.graph.start(*dead)
            assert self.graph.wait_running(self.monitor, 30.0, after_ns=t), self.graph.logs()
            self.monitor.run(1.0)
        return dead

    def prepare(self, name: str) -> 'Prepared':
        """Before injecting kind ``name``: restart what an earlier kind killed and wait for a
        status of the node the topic feeds, which holds the count before the injection."""
        kind = KINDS[name]
        _, _, _, node, part, prefix = TOPICS[kind.topic]
        restarted = self.ensure_running()
        start = self.monitor.wait_status(node, part, timeout_s=10.0)
        assert start is not None, self.graph.logs()
        counter = f'{prefix}_{kind.reason}' if kind.reason else None
        return Prepared(kind, node, part, counter, num(start.values, counter, 0.0) if counter else 0.0,
                        restarted)

    def inject(self, kind: Kind) -> tuple[int, int, int]:
        """Publish ``kind`` at its rate for its duration (in batches of at most 1 ms), polling
        the monitor meanwhile; returns ``(sent, t0 ns, t1 ns)`` (wall clock)."""
        pub = self.publishers[kind.topic]
        period_ns = 1e9 / kind.rate_hz
        t0 = time.time_ns()
        end = t0 + int(kind.duration_s * 1e9)
        sent = 0
        while True:
            now = time.time_ns()
            if now >= end:
                break
            due = min(int((now - t0) / period_ns) + 1, int(kind.duration_s * kind.rate_hz))
            if due > sent:
                raw = kind.build(self.now_ns())          # a fresh stamp once per batch
                for _ in range(due - sent):
                    pub.publish(raw)
                sent = due
            self.monitor.poll()
            time.sleep(0.0005)
        return sent, t0, time.time_ns()

    def drain(self, prepared: 'Prepared', after_ns: int, timeout_s: float = 60.0) -> float | None:
        """Wait until the fed node has taken every hostile message still queued for it: two
        consecutive statuses of its part, received after ``after_ns`` [ns, wall clock], hold the
        same count.  Returns the wall time waited from ``after_ns`` [s], None after
        ``timeout_s`` (or when the kind has no count).

        A burst beyond the reader's history leaves the node thousands of messages to reject
        after the injection ends (20 000 NaN joint_states: the controller took 6.5 s on a
        loaded host, and the plant, waiting for a torque, timed out during the next kind).  Each
        kind starts from a rig that keeps up.  A reliable (lockstep) burst is first waited for
        until the node's reader acknowledged every sample: the repairs of a burst beyond the
        history can take seconds, and a count that holds still meanwhile is no sign of a
        drained node (a loaded fresh-clone CI: two equal statuses, then 12 000 rejects more over
        8 s while the next kind ran, and the plant timed out for a torque).
        """
        if prepared.counter is None:
            return None
        mon, name = self.monitor, prepared.counter
        pub = self.publishers[prepared.kind.topic]
        if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE and pub.get_subscription_count():
            step = Duration(nanoseconds=100_000_000)
            if not mon.until(lambda: pub.wait_for_all_acked(step), timeout_s):
                return None

        def done():
            found = mon.statuses(prepared.node, prepared.part, after_ns)
            return len(found) >= 2 and num(found[-1].values, name, 0.0) == num(found[-2].values, name, 0.0)
        if not mon.until(done, timeout_s):
            return None
        return (mon.statuses(prepared.node, prepared.part, after_ns)[-1].rx_ns - after_ns) * 1e-9

    def start(self) -> None:
        """Start the graph and wait until it runs, every hostile publisher is matched and (in
        lockstep) ``/clock`` is received."""
        self.graph.start()
        assert self.graph.wait_running(self.monitor, 60.0), self.graph.logs()
        for key, pub in self.publishers.items():
            assert self.monitor.until(lambda: pub.get_subscription_count() >= 1, 10.0), key
        if self.lockstep:
            assert self.monitor.until(lambda: self.now_ns() > 0, 10.0), '/clock not received'
        self.monitor.run(1.0)
