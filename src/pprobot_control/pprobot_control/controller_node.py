"""controller_node: the control computer of the rig, eq. 44 on the 0.5 ms master clock.

``ros2 run pprobot_control controller_node --ros-args --params-file config/rig.yaml
--params-file config/controller.yaml [--params-file config/experiments/<x>.yaml]``

Subscribes (namespace ``/pprobot``, DESIGN.md §3) to ``joint_states`` (incremental encoders,
2 kHz), ``joint_states_absolute`` (theta and alpha, 15 ms), ``end_effector_px`` (the tracker,
200 Hz) and ``reference_px`` (transient-local); publishes ``motor_torques`` (JointState effort
``theta1..3`` [N m], stamped at the tick) every tick once every input has arrived, and
``/diagnostics`` every ``diagnostics_period_s``.  The law and the modes (waiting, running,
damping, fault) are :class:`~pprobot_control.controller_core.ControllerCore`'s; this module only
moves samples and parameters in and torques out.

The loop (DESIGN.md §7): no executor on the hot path.  The main thread sleeps to absolute
deadlines (:class:`~pprobot_control.pacing.DeadlineClock`, timer slack 1 µs, optionally
SCHED_FIFO with ``realtime_priority``; a tick woken a period late skips the missed ticks),
takes every queued sample of the subscriptions with ``take_message`` at the start of the tick
(as raw CDR, read by :class:`RawJointState` and :func:`parse_point_stamped`: ~3-15 µs a
sample instead of 40-100 µs for a message), runs the core and publishes a preallocated
serialized message (:class:`RawTorques`).  The diagnostics summaries are cut into chunks, one per tick after the torque is out, so no
other Python thread competes for the GIL during a tick.  A single-threaded executor in a daemon
thread serves only the parameter services: the subscriptions belong to a callback group that is
never executable.  A runtime parameter change is validated by a
:class:`~pprobot_interfaces.parameters.ParameterGuard` and handed over as one new frozen
configuration, which the loop swaps in between two ticks.

In lockstep (``lockstep: true``, with the plant's) the node does not pace itself: it waits on its
subscriptions and computes tick ``k`` the moment it holds everything the tick needs, through
:class:`pprobot_model.lockstep.LockstepInputs` (the offline experiment's own feeder, so the two
compute the same torques); it answers every tick, zero while it waits for its first inputs,
stamped with the tick's simulated time, and answers a tick the plant sends again with the same
torque.  Timeouts then count simulated time.  The streams are reliable
(:func:`~pprobot_interfaces.contract.lockstep_qos`).

Before the loop starts the node logs the Proposition 2 verdict (eq. 47-48) for its gains on the
rig of its parameter files (about 3 s: the workspace is scanned; ``check_gains_at_start:=false``
skips it).  Parameters: :data:`NODE_PARAMS` (the law's and ``law`` from
``config/controller.yaml``; the rig names the controller believes, from ``config/rig.yaml``'s
``/**`` unless its own section overrides them: :mod:`pprobot_model.belief`; the timing; the
mode machine's and the node's with :data:`NODE_DEFAULTS`); the timing, ``diagnostics_period_s``
and ``check_gains_at_start`` are read-only, every other one is changeable at runtime.  The other
rig names (masses, friction, ...) are declared read-only too, for Proposition 2
(:meth:`ControllerNode.rig_for_gain_check`).  A bad parameter at start
prints ``controller: <parameter>: <reason>`` on stderr and exits with code 2.
"""
from __future__ import annotations

import contextlib
import gc
import math
import struct
import sys
import threading
import time
from types import SimpleNamespace
from typing import Any, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from pprobot_interfaces import (
    DEFAULT_STAMP_TOLERANCE_S, ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, CONTROLLER_NODE, DIAGNOSTICS, END_EFFECTOR_PX,
    JOINT_STATES, JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, NAMESPACE, REFERENCE_PX,
    MessageRejected, RejectCounter, check_stamp, command_qos, diagnostic_name, diagnostics_qos,
    joint_state_to_array, latched_qos, make_diagnostic_array,
    make_diagnostic_status, make_joint_state, point_to_pixel, sensor_qos,
)
from pprobot_interfaces.parameters import ParameterGuard, declare_and_read
from pprobot_interfaces.contract import SIM_EPOCH_NS, reference_qos, stream_qos, torque_qos
from pprobot_interfaces.realtime import (PolledCallbackGroup, RawTemplate, Waiter,
                                         apply_realtime_priority, run_polled_node)
from pprobot_model.lockstep import LockstepInputs
from pprobot_model.belief import belief_rig
from pprobot_model.control_law import CONTROLLER_DEFAULTS, CONTROLLER_GROUPS, CONTROLLER_PARAMS
from pprobot_model.params import ParameterError, ParamSpec, check_owned_groups
from pprobot_model.rig import RIG_PARAMS, Rig
from pprobot_model.stability import gain_check_report
from pprobot_model.timing import LoopStats, set_realtime_priority

from pprobot_model.controller_core import (CONFIG_PARAMS, CORE_DEFAULTS, DAMPING, FAULT, RUNNING,
                                           WAITING, ControllerCore, CoreConfig)
from .pacing import DeadlineClock, set_timer_slack_ns

__all__ = ['ControllerNode', 'NODE_PARAMS', 'NODE_DEFAULTS', 'PolledCallbackGroup', 'RawJointState',
           'RawTorques', 'gain_check_report', 'parse_point_stamped', 'set_realtime_priority', 'main']

NODE_PARAMS: tuple[ParamSpec, ...] = CONFIG_PARAMS + (
    ParamSpec('diagnostics_period_s', 'float', '/diagnostics publication period [s]',
              0.0, 3600.0, True),
    ParamSpec('reject_warn_throttle_s', 'float',
              'smallest interval between two warnings about rejected messages of one reason [s]',
              0.0, 3600.0),
    ParamSpec('busy_wait_s', 'float',
              'last part of the wait for each tick deadline spent spinning instead of sleeping [s]',
              0.0, 0.0004),
    ParamSpec('realtime_priority', 'int',
              'SCHED_FIFO priority of the loop thread, 0 = normal scheduling (needs CAP_SYS_NICE) [-]',
              0, 99),
    ParamSpec('check_gains_at_start', 'bool',
              'evaluate and log Proposition 2 (eq. 47-48) before the loop starts, ~3 s [-]'),
    ParamSpec('lockstep', 'bool',
              'lockstep simulated time: compute each tick when its inputs have arrived, paced by '
              'the plant, instead of on wall-clock deadlines [-]'),
)
"""Every parameter of the node: the law's, the mode machine's, the rig's timing, the node's own."""

NODE_DEFAULTS: dict[str, Any] = {**{k: list(v) if isinstance(v, tuple) else v for k, v in CONTROLLER_DEFAULTS.items()},
                                 **CORE_DEFAULTS, 'diagnostics_period_s': 1.0,
                                 'reject_warn_throttle_s': 5.0, 'busy_wait_s': 0.0,
                                 'realtime_priority': 50, 'check_gains_at_start': True,
                                 'lockstep': False}
"""Defaults of the parameters the files may omit (the law's have none: config/controller.yaml)."""

_READ_ONLY = ('timing.control_period_s', 'timing.vision_period_s', 'timing.absolute_period_s',
              'timing.vision_delay_s', 'diagnostics_period_s', 'check_gains_at_start', 'lockstep')
_INPUTS = {'joint_states': JOINT_STATES, 'absolute': JOINT_STATES_ABSOLUTE,
           'vision': END_EFFECTOR_PX, 'reference': REFERENCE_PX}
_REFERENCE_POLL_TICKS = 8
"""The reference subscription is polled every 8 ticks (4 ms): it changes a few times a second."""
_LEVELS = {RUNNING: 'OK', WAITING: 'WARN', DAMPING: 'WARN', FAULT: 'ERROR'}
_MESSAGES = {RUNNING: 'running: eq. 44',
             WAITING: 'waiting for every input: publishing nothing',
             DAMPING: 'damping: vision stale, tau = -(S^T)^+ K_D Xdot, integral frozen',
             FAULT: 'fault: zero torque'}


_LE = struct.Struct('<iI')
_BE = struct.Struct('>iI')


class RawJointState:
    """Reads the serialized CDR of a ``sensor_msgs/JointState`` without building the message.

    ``take_message(JointState, raw=True)`` costs ~3 µs against ~40 µs for rclpy's conversion to
    a Python message (Header, Time, lists); at 2 kHz that is ~7 % of a core.  :meth:`parse`
    returns a light object with the attributes :func:`~pprobot_interfaces.joint_state_to_array`
    and :func:`~pprobot_interfaces.check_stamp` read (``name``, ``position``, ``velocity``,
    ``effort``, ``header.stamp.sec/nanosec``), so the validation, and its rejection reasons, are
    the contract's own; :meth:`read` applies them and adds a fast path for a publisher's fixed
    layout.  Layout: XCDR1 as rclpy writes it (4-byte encapsulation header, then the fields
    aligned to their size relative to the end of that header).

    Parameters
    ----------
    names : sequence of str
        The joints :meth:`read` returns, in order (e.g. ``ACTIVE_JOINTS``).

    Attributes
    ----------
    fast, slow : int
        Messages read by the fast path and by the full parse.
    """

    @staticmethod
    def parse(raw: bytes, strict: bool = False) -> SimpleNamespace:
        """The fields of a serialized JointState; raises MessageRejected('wrong_length') if malformed.

        ``strict``: a position array whose length is not the number of names is refused before
        it is unpacked (``joint_state_to_array`` would refuse it anyway; a hostile 10^5-value
        array would otherwise cost ~2 ms), and other fields of the wrong length are skipped.
        """
        try:
            little = raw[1] == 1
            o = '<' if little else '>'
            sec, nanosec = (_LE if little else _BE).unpack_from(raw, 4)
            u32 = struct.Struct(o + 'I')
            pos = 12
            n = u32.unpack_from(raw, pos)[0]          # frame_id length, NUL included
            pos += 4 + n
            pos += -(pos - 4) % 4
            count = u32.unpack_from(raw, pos)[0]
            pos += 4
            names = []
            for _ in range(count):
                pos += -(pos - 4) % 4
                n = u32.unpack_from(raw, pos)[0]
                names.append(raw[pos + 4:pos + 3 + n].decode())
                pos += 4 + n
            fields = []
            positions_at = None
            for i in range(3):                         # position, velocity, effort
                pos += -(pos - 4) % 4
                n = u32.unpack_from(raw, pos)[0]
                pos += 4
                if n:
                    pos += -(pos - 4) % 8
                    if strict and n != count:
                        if i == 0:
                            raise MessageRejected('wrong_length', f'{n} positions for {count} names')
                        fields.append(())
                        pos += 8 * n
                        continue
                    if i == 0:
                        positions_at = pos
                    fields.append(struct.unpack_from(f'{o}{n}d', raw, pos))
                    pos += 8 * n
                else:
                    fields.append(())
        except (struct.error, IndexError, UnicodeDecodeError) as exc:
            raise MessageRejected('wrong_length', f'malformed JointState CDR ({exc})') from None
        stamp = SimpleNamespace(sec=sec, nanosec=nanosec)
        return SimpleNamespace(header=SimpleNamespace(stamp=stamp), name=names,
                               position=fields[0], velocity=fields[1], effort=fields[2],
                               position_at=positions_at)

    def __init__(self, names: Sequence[str]):
        self.names = tuple(names)
        self._layout: tuple[bytes, int] | None = None
        self.fast = self.slow = 0

    def read(self, raw: bytes) -> tuple[list[float], int]:
        """Positions of :attr:`names` [rad] and the stamp [ns] of a serialized JointState.

        Raises MessageRejected exactly as ``joint_state_to_array`` and ``check_stamp`` do on
        the parsed message.  Fast path: once a valid message listed exactly :attr:`names`, in
        order, every message with the same bytes from ``frame_id`` to the position count (same
        frame, names and length: the publisher's fixed layout) is read with one ``unpack``;
        anything unusual (another layout, a non-finite value, a bad stamp) takes the full path.
        """
        layout = self._layout
        if layout is not None:
            key, at = layout
            if raw.startswith(key, 12):
                sec, nanosec = _LE.unpack_from(raw, 4) if raw[1] == 1 else _BE.unpack_from(raw, 4)
                values = self._values.unpack_from(raw, at)
                if sec >= 0 and 0 <= nanosec < 1_000_000_000 and (sec or nanosec) and \
                        all(map(math.isfinite, values)):
                    self.fast += 1
                    return list(values), sec * 1_000_000_000 + nanosec
        self.slow += 1
        m = RawJointState.parse(raw, strict=True)
        theta = joint_state_to_array(m, self.names).tolist()
        stamp = check_stamp(m.header.stamp)
        if tuple(m.name) == self.names and m.position_at is not None:
            self._layout = (bytes(raw[12:m.position_at]), m.position_at)
            self._values = struct.Struct(('<' if raw[1] == 1 else '>') + f'{len(self.names)}d')
        return theta, stamp


def parse_point_stamped(raw: bytes) -> SimpleNamespace:
    """The fields of a serialized ``geometry_msgs/PointStamped`` (XCDR1, as rclpy writes it).

    Returns a light object with ``header.stamp.sec/nanosec``, ``header.frame_id`` and
    ``point.x/y/z``, the attributes :func:`~pprobot_interfaces.point_to_pixel` and
    :func:`~pprobot_interfaces.check_stamp` read: ~5 µs instead of the ~40-90 µs of a
    non-raw ``take_message``.  Raises MessageRejected('wrong_length') if malformed.
    """
    try:
        o = '<' if raw[1] == 1 else '>'
        sec, nanosec, n = struct.unpack_from(o + 'iII', raw, 4)
        frame_id = raw[16:15 + n].decode()
        pos = 16 + n
        pos += -(pos - 4) % 8
        x, y, z = struct.unpack_from(o + '3d', raw, pos)
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise MessageRejected('wrong_length', f'malformed PointStamped CDR ({exc})') from None
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id=frame_id)
    return SimpleNamespace(header=header, point=SimpleNamespace(x=x, y=y, z=z))


def _set_effort(msg: JointState, values: tuple) -> None:
    msg.effort = list(values)


class RawTorques(RawTemplate):
    """``motor_torques`` serialized once; each tick patches the stamp and the three efforts.

    A :class:`~pprobot_interfaces.realtime.RawTemplate` of the JointState ``theta1..3`` with
    three efforts: what is published is exactly what ``publish(msg)`` would send, for about
    half its cost (no Python-to-C message conversion).  ``fill(stamp_ns, tau)``.
    """

    def __init__(self):
        super().__init__(make_joint_state(0, ACTIVE_JOINTS, effort=(0.0,) * 3), _set_effort, 3)


class _Stream:
    """One polled subscription: its handle, its message type and its reject counter."""

    __slots__ = ('name', 'topic', 'sub', 'msg_type', 'rejects', 'taken')

    def __init__(self, name, topic, sub, msg_type, throttle_s):
        self.name, self.topic, self.sub, self.msg_type = name, topic, sub, msg_type
        self.rejects = RejectCounter(throttle_s=throttle_s)
        self.taken = 0


class ControllerNode(Node):
    """The visual PID controller node ``/pprobot/controller`` (see the module docstring).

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
        super().__init__(CONTROLLER_NODE, namespace=NAMESPACE, **kwargs)
        # a misspelt gains.* / saturation.* / velocity.* name in a file would be ignored silently
        check_owned_groups(self._parameter_overrides, CONTROLLER_PARAMS, CONTROLLER_GROUPS)
        values = declare_and_read(self, NODE_PARAMS, NODE_DEFAULTS, read_only=_READ_ONLY)
        # the rest of the rig as this node believes it (read-only; for Proposition 2): /** unless
        # its own section says otherwise, names absent from the files from the packaged rig.yaml
        rest = tuple(s for s in RIG_PARAMS if s.name not in values)
        packaged = {k: list(v) if isinstance(v, tuple) else v for k, v in Rig.default().params.items()}
        self._rig_values = {**{s.name: values[s.name] for s in RIG_PARAMS if s.name in values},
                            **declare_and_read(self, rest, packaged, read_only=[s.name for s in rest])}
        built = self._build(values)
        self.core = ControllerCore(built[0])
        self._config_next = built             # replaced by the parameter thread, read per tick
        self._config_used = built
        self._guard = ParameterGuard(self, NODE_PARAMS, values, self._build, self._apply)
        self.period_ns = int(round(values['timing.control_period_s'] * 1e9))
        self.diagnostics_period_s = values['diagnostics_period_s']
        self.check_gains_at_start = values['check_gains_at_start']
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self.pacer = DeadlineClock(self.period_ns, int(round(values['busy_wait_s'] * 1e9)))

        self.lockstep = values['lockstep']
        self.exit_code = 0
        polled = PolledCallbackGroup()
        throttle = values['reject_warn_throttle_s']
        self._streams = {}
        lockstep = self.lockstep
        for name, topic, msg_type, qos in (
                ('joint_states', JOINT_STATES, JointState, stream_qos(lockstep)),
                ('absolute', JOINT_STATES_ABSOLUTE, JointState, stream_qos(lockstep)),
                ('vision', END_EFFECTOR_PX, PointStamped, stream_qos(lockstep)),
                ('reference', REFERENCE_PX, PointStamped, reference_qos(lockstep))):
            sub = self.create_subscription(msg_type, topic, lambda msg: None, qos,
                                           callback_group=polled, raw=True)
            self._streams[name] = _Stream(name, topic, sub, msg_type, throttle)
        self._torque_raw = RawTorques()
        self._pub_torque = self.create_publisher(JointState, MOTOR_TORQUES, torque_qos(lockstep))
        self.inputs: LockstepInputs | None = None
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())

        window = max(16, int(round(self.diagnostics_period_s * 1e9 / self.period_ns)))
        self.period_dev = LoopStats(window)   # |tick start - previous tick start - T| [s]
        self.lateness = LoopStats(window)     # tick start - its deadline [s]
        self.compute = LoopStats(window)      # tick start to torque published [s]
        self.ticks = 0
        self.overruns = 0                     # tick periods longer than 2 T (1 ms)
        self.published = 0
        self.loop_start_stamp_ns = 0
        """Stamp of the first ``motor_torques`` published [ns on the node clock], 0 before it."""
        self.gain_check: str = 'not evaluated yet'
        self._stop = threading.Event()
        self._diag_job = None
        self._diag_window = None
        self.tick_now_ns = 0
        self.get_logger().info(
            f'controller ready: T = {self.period_ns * 1e-6:g} ms, {JOINT_STATES}, '
            f'{JOINT_STATES_ABSOLUTE}, {END_EFFECTOR_PX}, {REFERENCE_PX} -> '
            f'{self._pub_torque.topic_name}; vision timeout '
            f'{built[0].vision_timeout_s * 1e3:g} ms, encoder timeouts '
            f'{built[0].joint_state_timeout_s * 1e3:g} / {built[0].absolute_timeout_s * 1e3:g} ms')

    # --- parameters -----------------------------------------------------------------------------
    @staticmethod
    def _build(values: dict) -> tuple[CoreConfig, float, int, int]:
        return (CoreConfig.from_params(values), values['reject_warn_throttle_s'],
                int(round(values['busy_wait_s'] * 1e9)), values['realtime_priority'])

    def _apply(self, built: tuple[CoreConfig, float, int, int]) -> None:
        # the parameter thread: one reference swap; the loop takes it between two ticks
        self._config_next = built
        law = built[0].law
        self.get_logger().info(f'parameters changed: K_P = {law.kp}, K_I = {law.ki}, '
                               f'K_D = {law.kd}; applied from the next tick')

    def _take_config(self, built) -> None:
        old, self._config_used = self._config_used, built
        core_config, throttle_s, busy_wait_ns, priority = built
        self.core.configure(core_config)
        for stream in self._streams.values():
            stream.rejects.throttle_s = throttle_s
        self.pacer.busy_wait_ns = busy_wait_ns
        if priority != old[3]:
            self._apply_realtime(priority)

    def _apply_realtime(self, priority: int) -> None:
        if self.lockstep:       # no deadline to keep: normal scheduling (see run_lockstep)
            return
        apply_realtime_priority(self.get_logger(), priority)

    @property
    def refused_changes(self) -> int:
        """Runtime parameter changes refused so far."""
        return self._guard.refused

    def rig_for_gain_check(self):
        """The rig this node believes (:func:`pprobot_model.belief.belief_rig`), for Proposition 2.

        Every rig name is a declared parameter of the node (read with the public API): the
        ones the law uses at their current values, the others read-only.
        """
        return belief_rig({**self._rig_values, **self.core.config.law.to_params()})

    def log_gain_check(self) -> str:
        """Evaluate eq. 47-48 for the start-up gains and log the verdict (takes ~3 s)."""
        from pprobot_model.stability import check_gains
        try:
            law = self.core.config.law
            check = check_gains(self.rig_for_gain_check(), law)
            self.gain_check = gain_check_report(check, law)
            if check.cond47_holds and check.cond48_holds:
                self.get_logger().info(self.gain_check)
            else:
                self.get_logger().warning(self.gain_check)
        except (ParameterError, ValueError) as exc:
            self.gain_check = f'Proposition 2 not evaluated: {exc}'
            self.get_logger().warning(self.gain_check)
        return self.gain_check

    # --- the loop -------------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask :meth:`run` to return after the current tick (thread-safe, signal-safe)."""
        self._stop.set()
        waiter = getattr(self, '_waiter', None)
        if waiter is not None:
            waiter.wake()

    def run(self) -> None:
        """Run the 2 kHz loop until :meth:`stop` or the context's shutdown."""
        if self.lockstep:
            return self.run_lockstep()
        set_timer_slack_ns(1000)
        if self._config_used[3] > 0:
            self._apply_realtime(self._config_used[3])
        gc.collect()
        gc.freeze()          # start-up objects leave the collector: no long collection later
        core, pacer, ctx = self.core, self.pacer, self.context
        clock = self.get_clock()
        # without sim time the ROS clock is the system clock: time.time_ns() reads it in 0.1 µs
        # instead of ~5 µs through rclpy.Clock
        clock_ns = (lambda: clock.now().nanoseconds) if self._sim_time else time.time_ns
        period_ns = self.period_ns
        T_s = period_ns * 1e-9
        two_periods = 2 * period_ns
        pub, raw = self._pub_torque, self._torque_raw
        period_dev, lateness, compute = self.period_dev, self.lateness, self.compute
        diag_period_ns = int(round(self.diagnostics_period_s * 1e9))
        stop = self._stop
        poll = self._make_poll()
        handles = contextlib.ExitStack()
        for stream in self._streams.values():      # held for the whole loop, released after it
            handles.enter_context(stream.sub.handle)
        start = pacer.start()
        last_start = None
        next_diag = start + diag_period_ns
        self._diag_window = (start, time.process_time(), 0, 0, 0)
        try:
            while True:
                if self.ticks % 256 == 0 and (stop.is_set() or not ctx.ok()):
                    break
                advance = pacer.wait()
                t_start = time.monotonic_ns()
                now_ns = clock_ns()
                self.tick_now_ns = now_ns
                built = self._config_next
                if built is not self._config_used:
                    self._take_config(built)
                poll(now_ns, self.ticks)
                tau = core.tick(now_ns, advance * T_s)
                if tau is not None:
                    pub.publish(raw.fill(now_ns, tau))
                    if not self.published:
                        self.loop_start_stamp_ns = now_ns
                    self.published += 1
                t_end = time.monotonic_ns()
                compute.add((t_end - t_start) * 1e-9)
                lateness.add(pacer.lateness_ns * 1e-9)
                if last_start is not None:
                    period = t_start - last_start
                    period_dev.add(abs(period - period_ns) * 1e-9)
                    if period > two_periods:
                        self.overruns += 1
                last_start = t_start
                self.ticks += 1
                # housekeeping after the torque is out: one diagnostics chunk per tick
                if self._diag_job is None and t_start >= next_diag:
                    next_diag += diag_period_ns * max(1, (t_start - next_diag) // diag_period_ns + 1)
                    self._diag_job = self._diagnostics_job(t_start)
                if self._diag_job is not None:
                    try:
                        next(self._diag_job)
                    except StopIteration:
                        self._diag_job = None
        finally:
            handles.close()

    def run_lockstep(self) -> None:
        """Lockstep: compute each tick once its inputs are held, until :meth:`stop`.

        At normal scheduling whatever ``realtime_priority`` says (no deadline to keep).
        """
        gc.collect()
        gc.freeze()
        core = self.core
        inputs = self.inputs = LockstepInputs(core, core.config.schedule(), SIM_EPOCH_NS)
        pub, raw = self._pub_torque, self._torque_raw
        streams = self._streams
        self._waiter = Waiter(self, [st.sub for st in streams.values()])
        poll = self._make_lockstep_poll(inputs)
        diag_period_ns = int(round(self.diagnostics_period_s * 1e9))
        start = time.monotonic_ns()
        next_diag = start + diag_period_ns
        self._diag_window = (start, time.process_time(), 0, 0, 0)
        ctx, stop = self.context, self._stop
        while not stop.is_set() and ctx.ok():
            resend = poll()
            while inputs.ready():
                built = self._config_next
                if built is not self._config_used:
                    self._take_config(built)
                k, tau = inputs.step()
                stamp = inputs.stamp_ns(k)
                self.tick_now_ns = stamp
                pub.publish(raw.fill(stamp, tau))
                if not self.published:
                    self.loop_start_stamp_ns = stamp
                self.published += 1
                self.ticks += 1
                resend = False
            if resend and inputs.last_tick is not None:
                pub.publish(raw.fill(inputs.stamp_ns(inputs.last_tick), inputs.last_tau))
            now = time.monotonic_ns()
            if now >= next_diag:
                next_diag = now + diag_period_ns
                for _ in self._diagnostics_job(now):
                    pass
            if not inputs.ready():
                self._waiter.wait(0.1)

    def _make_lockstep_poll(self, inputs: LockstepInputs):
        """The lockstep input stage: ``poll() -> bool`` takes every queued sample of every input
        and offers it to ``inputs`` (a pixel that is NaN is the tracker's "lost" answer); True
        when the plant sent the last computed tick again (it did not get its torque)."""
        streams = self._streams
        js, ab, vi, rf = (streams[n] for n in ('joint_states', 'absolute', 'vision', 'reference'))
        read_js, read_ab = RawJointState(ACTIVE_JOINTS).read, RawJointState(ALL_JOINTS).read
        reject = self._reject

        def points(stream):
            take = stream.sub.handle.take_message
            while (taken := take(PointStamped, True)) is not None:
                stream.taken += 1
                try:
                    m = parse_point_stamped(taken[0])
                    stamp = check_stamp(m.header.stamp)
                    if math.isnan(m.point.x) and math.isnan(m.point.y) and stream is vi:
                        yield None, stamp
                    else:
                        yield point_to_pixel(m, CAMERA_FRAME).tolist(), stamp
                except MessageRejected as exc:
                    reject(stream, exc)

        def joints(stream, read):
            take = stream.sub.handle.take_message
            while (taken := take(JointState, True)) is not None:
                stream.taken += 1
                try:
                    yield read(taken[0])
                except MessageRejected as exc:
                    reject(stream, exc)

        def poll() -> bool:
            resend = False
            for theta, stamp in joints(js, read_js):
                if inputs.last_tick is not None and stamp == inputs.stamp_ns(inputs.last_tick):
                    resend = True
                else:
                    inputs.offer_joint_state(theta, stamp)
            for angles, stamp in joints(ab, read_ab):
                inputs.offer_absolute(angles[:3], angles[3:], stamp)
            for Xi, stamp in points(vi):
                inputs.offer_vision(Xi, stamp)
            for Xi, stamp in points(rf):
                inputs.offer_reference(Xi, stamp)
            return resend

        return poll

    def _reject(self, stream: _Stream, exc: MessageRejected) -> None:
        if stream.rejects.record(exc):
            self.get_logger().warning(
                f'dropped {stream.topic}: {exc} ({stream.rejects.count(exc.reason)} so far)')

    def _make_poll(self):
        """The per-tick input stage: a closure over the subscriptions' handles and the core.

        ``poll(now_ns, tick)`` takes every queued sample of the inputs (oldest first) and feeds
        the core: every incremental encoder sample (for the velocity), the newest absolute
        sample (S is rebuilt once), the newest vision sample and, every
        ``_REFERENCE_POLL_TICKS`` ticks, the newest reference (it changes at most a few times a
        second).  The handles must be held (``with handle:``) by the caller while it polls.
        """
        core = self.core
        reject = self._reject
        streams = self._streams
        js, ab, vi, rf = (streams[n] for n in ('joint_states', 'absolute', 'vision', 'reference'))
        take_js, take_ab = js.sub.handle.take_message, ab.sub.handle.take_message
        take_vi, take_rf = vi.sub.handle.take_message, rf.sub.handle.take_message
        read_js, read_ab = RawJointState(ACTIVE_JOINTS).read, RawJointState(ALL_JOINTS).read
        stamp_of, to_pixel, parse_point = check_stamp, point_to_pixel, parse_point_stamped
        feed_js, feed_ab, feed_vi, feed_rf = core.joint_state, core.absolute, core.vision, core.reference

        def newest_point(take, stream, now_ns=None):
            """Newest valid sample; with ``now_ns`` its stamp must be near the node clock (the
            reference is exempt: transient-local, a late joiner gets it with its old stamp)."""
            latest = None
            while (taken := take(PointStamped, True)) is not None:
                stream.taken += 1
                try:
                    m = parse_point(taken[0])
                    sample = (to_pixel(m, CAMERA_FRAME).tolist(), stamp_of(m.header.stamp))
                    if now_ns is not None:
                        near(sample[1], now_ns)
                    latest = sample
                except MessageRejected as exc:
                    reject(stream, exc)
            return latest

        tol_ns = int(DEFAULT_STAMP_TOLERANCE_S * 1e9)

        def near(stamp: int, now_ns: int) -> int:
            # a stamp far from the node's clock (a sender with a wrong clock, a forged message)
            # would corrupt the velocity estimate and the staleness checks: refuse it
            if not -tol_ns <= now_ns - stamp <= tol_ns:
                raise MessageRejected('bad_stamp', f'stamp {(stamp - now_ns) * 1e-9:+.3f} s from the '
                                      f'node clock (tolerance {DEFAULT_STAMP_TOLERANCE_S:g} s)')
            return stamp

        def poll(now_ns: int, tick: int) -> None:
            while (taken := take_js(JointState, True)) is not None:
                js.taken += 1
                try:
                    theta, stamp = read_js(taken[0])
                    near(stamp, now_ns)
                except MessageRejected as exc:
                    reject(js, exc)
                    continue
                feed_js(theta, stamp, now_ns)
            latest = None
            while (taken := take_ab(JointState, True)) is not None:
                ab.taken += 1
                try:
                    angles, stamp = read_ab(taken[0])
                    latest = (angles[:3], angles[3:], near(stamp, now_ns))
                except MessageRejected as exc:
                    reject(ab, exc)
            if latest is not None:
                feed_ab(latest[0], latest[1], latest[2], now_ns)
            latest = newest_point(take_vi, vi, now_ns)
            if latest is not None:
                feed_vi(latest[0], latest[1], now_ns)
            if tick % _REFERENCE_POLL_TICKS == 0:
                latest = newest_point(take_rf, rf)
                if latest is not None:
                    feed_rf(latest[0], latest[1], now_ns)

        return poll

    # --- diagnostics ----------------------------------------------------------------------------
    def _diagnostics_job(self, mono_ns: int):
        """Generator publishing one /diagnostics message, one summary per tick.

        The ages and the stamp are those of the tick that builds the message.
        """
        cpu_s = time.process_time()
        then_ns, then_cpu, then_ticks, then_overruns, then_skipped = self._diag_window
        self._diag_window = (mono_ns, cpu_s, self.ticks, self.overruns, self.pacer.skipped)
        elapsed_s = max((mono_ns - then_ns) * 1e-9, 1e-9)
        window = {'rate_hz': (self.ticks - then_ticks) / elapsed_s,
                  'overruns': self.overruns - then_overruns,
                  'skipped': self.pacer.skipped - then_skipped,
                  'cpu_percent': 100.0 * (cpu_s - then_cpu) / elapsed_s}
        summaries = {}
        for name in ('period_dev', 'lateness', 'compute'):
            summaries[name] = getattr(self, name).summary((50.0, 99.0, 99.9))
            yield
        msg = self._diagnostics_message(self.tick_now_ns, window, summaries)
        yield
        self._pub_diag.publish(msg)

    def diagnostic_values(self, now_ns: int) -> dict[str, object]:
        """The control status's key/values: mode, ages [ms], transitions, counters, rejects."""
        core = self.core
        law = core.config.law
        values: dict[str, object] = {'mode': core.mode}
        for name in _INPUTS:
            age = core.age_s(name, now_ns)
            values[f'{name}_age_ms'] = -1.0 if math.isnan(age) else age * 1e3
        values.update({
            'jacobian_conditioning': core.conditioning,
            'integral_x_px_s': core.pid.integral[0], 'integral_y_px_s': core.pid.integral[1],
            'tau1_nm': core.tau[0], 'tau2_nm': core.tau[1], 'tau3_nm': core.tau[2],
            'kp': list(law.kp), 'ki': list(law.ki), 'kd': list(law.kd),
            'refused_parameter_changes': self._guard.refused,
        })
        values.update((f'transitions_{k}', v) for k, v in core.transitions.items())
        values.update(core.counters)
        if core.singular_reason:
            values['singular_reason'] = core.singular_reason
        values['lockstep'] = self.lockstep
        if self.inputs is not None:
            values['lockstep_waiting_for'] = self.inputs.missing()
            values.update((f'lockstep_{k}', v) for k, v in self.inputs.counters.items())
        for stream in self._streams.values():
            counts = stream.rejects.counts
            values[f'{stream.name}_taken'] = stream.taken
            values[f'rejected_{stream.name}_total'] = sum(counts.values())
            values.update((f'rejected_{stream.name}_{r}', n) for r, n in sorted(counts.items()))
        values['gain_check'] = self.gain_check
        return values

    def _diagnostics_message(self, now_ns: int, window: dict, s: dict) -> DiagnosticArray:
        us = 1e6
        dev, late, comp = s['period_dev'], s['lateness'], s['compute']
        nominal_hz = 1e9 / self.period_ns
        slow = window['rate_hz'] < 0.99 * nominal_hz
        loop = make_diagnostic_status(
            diagnostic_name(CONTROLLER_NODE, 'loop'), 'WARN' if slow or window['overruns'] else 'OK', {
                'rate_hz': window['rate_hz'], 'nominal_rate_hz': nominal_hz,
                'period_dev_p50_us': dev['p50_s'] * us, 'period_dev_p99_us': dev['p99_s'] * us,
                'period_dev_p99_9_us': dev['p99_9_s'] * us, 'period_dev_max_us': dev['max_s'] * us,
                'lateness_p50_us': late['p50_s'] * us, 'lateness_p99_us': late['p99_s'] * us,
                'compute_p50_us': comp['p50_s'] * us, 'compute_p99_us': comp['p99_s'] * us,
                'compute_max_us': comp['max_s'] * us,
                'overruns': window['overruns'], 'overruns_total': self.overruns,
                'skipped_ticks': window['skipped'], 'skipped_ticks_total': self.pacer.skipped,
                'ticks_total': self.ticks, 'torques_published_total': self.published,
                'loop_start_stamp_ns': self.loop_start_stamp_ns,
                'cpu_percent': window['cpu_percent'],
            }, message=f'{window["rate_hz"]:.1f} Hz')
        mode = self.core.mode
        control = make_diagnostic_status(
            diagnostic_name(CONTROLLER_NODE, 'control'), _LEVELS[mode],
            self.diagnostic_values(now_ns), message=_MESSAGES[mode])
        for stat in (self.period_dev, self.lateness, self.compute):
            stat.reset()
        return make_diagnostic_array(now_ns, (loop, control))


def _check_gains(node: ControllerNode) -> None:
    # with the parameter services up: the ~3 s scan does not delay them
    if node.check_gains_at_start:
        node.log_gain_check()
    else:
        node.gain_check = 'not evaluated (check_gains_at_start is false)'


def main(args=None) -> int:
    """Entry point of ``controller_node``; returns the exit code.

    Exit codes: 0 after a normal shutdown (SIGINT, SIGTERM, Ctrl-C); 2 when the arguments or a
    parameter are bad, with ``controller: <why>`` on stderr.  SIGINT and SIGTERM stop the loop
    at a tick boundary (rclpy's own handlers would shut the context down in mid-tick); the
    Proposition 2 check runs before the loop (:func:`~pprobot_interfaces.realtime.run_polled_node`).
    """
    return run_polled_node(CONTROLLER_NODE, ControllerNode, args, before_run=_check_gains)


if __name__ == '__main__':
    sys.exit(main())
