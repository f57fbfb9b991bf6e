"""The real-time plant node: the rig's dynamics, encoders and camera on the 0.5 ms master clock.

``ros2 run pprobot_sim plant_node --ros-args --params-file config/rig.yaml
[--params-file config/plant.yaml]``

Publishes (namespace ``/pprobot``, DESIGN.md §3): ``joint_states`` and ``ground_truth`` every
tick (2 kHz), ``joint_states_absolute`` every ``timing.absolute_period_s`` (15 ms),
``camera/image_raw`` every ``timing.vision_period_s`` (5 ms; stamp = exposure, published
``camera_latency_s`` later) and ``/diagnostics`` every ``diagnostics_period_s``.  Subscribes to
``motor_torques`` (zero-order hold of the last valid command, torque watchdog).

Every message is stamped with its tick's time: the node's ROS time when tick 0 ran plus ``k T``
(the sample instant of the master clock, free of publication jitter); ``ground_truth`` carries
the state at the end of the tick, stamped ``(k + 1) T``.

Two modes of time (parameter ``lockstep``):

- **real time** (default): the loop below paces the master clock on wall-clock deadlines, as
  the rig does; what the graph computes then depends on how the host schedules it.
- **lockstep**: the plant owns simulated time.  Tick ``k`` is ``SIM_EPOCH_NS + k T``; the node
  publishes ``/clock``, the tick's samples, and steps to ``k + 1`` only when it holds the
  ``motor_torques`` stamped ``k`` (computed from those samples) and, at a delivery tick, the
  tracker's ``end_effector_px`` for the frame exposed ``timing.vision_delay_s`` earlier.  The
  streams are reliable (:func:`~pprobot_interfaces.contract.lockstep_qos`).  Tick 0 waits for
  the peers (``lockstep_start_subscribers``); an input still missing after
  ``lockstep_resend_s`` of wall time makes the node publish the tick's samples again (a peer
  matched late), after ``lockstep_timeout_s`` (from tick 1 on: tick 0 waits for the peers to
  start, saying every 5 s what it waits for) it logs what it waits for (and says it in
  /diagnostics) and, with ``lockstep_on_timeout: zero_torque``, steps with zero torque at the
  pace of wall-clock time until the peer answers again, or with ``stop`` ends the run (exit
  code 1).  ``stop_after_s`` ends a run of either mode after that much simulated time and
  prints the real-time factor.

The loop (DESIGN.md §7): no executor for the hot path.  The main thread sleeps to absolute
deadlines (:class:`~pprobot_sim.rig_clock.Pacer`, timer slack 1 ns), polls ``motor_torques``
with ``take_message`` at the start of each tick and publishes preallocated, pre-serialized
messages (:class:`RawTemplate`); the garbage collector's start-up heap is frozen so no full
collection lands in the loop; the slow diagnostics work is cut into chunks run on ticks without
sensor events; the loop thread asks for SCHED_FIFO (``realtime_priority``, default 50 as
ros2_control's controller manager does; a refusal is a warning).  A single-threaded executor in
a daemon thread serves only the parameter services (the torque subscription's callback group is
never executable, so the executor never takes from it).

Parameters: every rig value of :data:`pprobot_model.rig.RIG_PARAMS` (``config/rig.yaml``;
missing ones default to the packaged copy of that file), read-only while running; and the node
parameters of :data:`pprobot_sim.rig_clock.PLANT_PARAMS`, changeable at runtime, validated by a
:class:`~pprobot_interfaces.parameters.ParameterGuard`.  A bad value at start prints
``plant: <parameter>: <reason>`` on stderr and exits with code 2.
"""
from __future__ import annotations

import gc
import math
import struct
import sys
import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image, JointState

from pprobot_interfaces import (
    ACTIVE_JOINTS, ALL_JOINTS, CAMERA_IMAGE, DIAGNOSTICS, GROUND_TRUTH, JOINT_STATES,
    JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, NAMESPACE, PLANT_NODE, MessageRejected, RejectCounter,
    command_qos, diagnostic_name, diagnostics_qos, fill_image,
    joint_state_to_array, make_diagnostic_array, make_diagnostic_status, make_image_buffer,
    make_joint_state, position_to_point, sensor_qos,
)
from pprobot_interfaces.parameters import ParameterGuard, check_node_arguments, declare_and_read
from pprobot_interfaces.contract import (CLOCK, END_EFFECTOR_PX, SIM_EPOCH_NS, clock_qos,
                                         stream_qos, torque_qos)
from pprobot_interfaces.realtime import (PolledCallbackGroup, RawTemplate, Waiter,
                                         apply_realtime_priority, header_stamp_ns,
                                         run_polled_node)
from rosgraph_msgs.msg import Clock
from pprobot_model.kinematics import WorkspaceError
from pprobot_model.params import ParameterError
from pprobot_model.rig import RIG_PARAMS, Rig
from pprobot_model.timing import LoopStats, set_timer_slack_ns

from .rig_clock import (ABSOLUTE, ACTIVE, DELIVERY, DIAGNOSTICS as DIAGNOSTICS_DUE,
                        PLANT_DEFAULTS, PLANT_PARAMS, TRIPPED, FrameSlot, Pacer, PlantConfig,
                        RigClock)

__all__ = ['PlantNode', 'PolledCallbackGroup', 'RawTemplate', 'effort_from_cdr', 'main']

_STATS_WINDOW = 2000
"""Samples kept for the percentiles of /diagnostics: the last 2000 ticks (1 s at 2 kHz)."""

_U32 = struct.Struct('<I')
_EFFORT = struct.Struct('<3d')
_ACTIVE_CDR = tuple(name.encode() + b'\0' for name in ACTIVE_JOINTS)


def _align(offset: int, n: int) -> int:
    # CDR aligns relative to the end of the 4-byte encapsulation header
    return 4 + ((offset - 4 + n - 1) & -n)


def effort_from_cdr(raw: bytes) -> tuple[float, float, float] | None:
    """Efforts [N m] of a serialized ``JointState`` named exactly ``theta1..3`` with 3 efforts.

    The node's fast path for ``motor_torques``: reading three doubles from the CDR bytes costs
    ~2 µs where ``deserialize_message`` costs ~20 µs.  Anything else (other names or order,
    another effort length, big-endian CDR, truncated bytes) returns None and the caller
    deserializes the message and validates it with ``joint_state_to_array``, which gives the
    reason.  Finiteness is the caller's check.  ``position`` and ``velocity`` may have any
    length, as ``joint_state_to_array(..., 'effort')`` allows.
    """
    try:
        if raw[1] != 1:                                   # CDR_LE encapsulation
            return None
        o = 12                                            # after encapsulation + stamp
        o = _align(o + 4 + _U32.unpack_from(raw, o)[0], 4)   # frame_id
        if _U32.unpack_from(raw, o)[0] != 3:
            return None
        o += 4
        for name in _ACTIVE_CDR:
            n = _U32.unpack_from(raw, o)[0]
            if raw[o + 4:o + 4 + n] != name:
                return None
            o = _align(o + 4 + n, 4)
        for _ in range(2):                                # position, velocity
            count = _U32.unpack_from(raw, o)[0]
            o += 4
            if count:
                o = _align(_align(o, 8) + 8 * count, 4)
        if _U32.unpack_from(raw, o)[0] != 3:
            return None
        o = _align(o + 4, 8)
        if o + _EFFORT.size > len(raw):
            return None
        return _EFFORT.unpack_from(raw, o)
    except (struct.error, IndexError):
        return None


def _set_position(msg: JointState, values: tuple) -> None:
    msg.position = list(values)


def _set_point(msg: PointStamped, values: tuple) -> None:
    msg.point.x, msg.point.y, msg.point.z = values


class _ImageSlot(FrameSlot):
    """A frame buffer that is the data of a preallocated ``sensor_msgs/Image``."""

    def __init__(self, width: int, height: int):
        self.msg = make_image_buffer(width, height)
        super().__init__(np.frombuffer(self.msg.data, dtype=np.uint8).reshape(height, width))


class PlantNode(Node):
    """The rig simulator node ``/pprobot/plant`` (see the module docstring).

    Raises
    ------
    ParameterError
        At construction, naming the first bad parameter.
    """

    def __init__(self, **kwargs):
        super().__init__(PLANT_NODE, namespace=NAMESPACE, **kwargs)
        rig_names = [s.name for s in RIG_PARAMS]
        rig_values = declare_and_read(self, RIG_PARAMS, dict(Rig.default().params),
                                      read_only=rig_names)
        node_values = declare_and_read(self, PLANT_PARAMS, PLANT_DEFAULTS,
                                       read_only=('lockstep',))
        self.rig = Rig.from_params(rig_values)
        config = PlantConfig.from_params(node_values)
        w, h = self.rig['camera.width_px'], self.rig['camera.height_px']
        try:
            self.clock = RigClock(self.rig, config, new_slot=lambda: _ImageSlot(w, h))
        except WorkspaceError as exc:
            raise ParameterError('initial.end_effector_m', str(exc)) from exc
        self.lockstep = config.lockstep
        if self.lockstep:
            self.clock.schedule.check_lockstep()
        self.exit_code = 0
        self.config = config
        self._pending_config: PlantConfig | None = None
        self._rig_values = rig_values
        self.guard = ParameterGuard(self, RIG_PARAMS + PLANT_PARAMS, {**rig_values, **node_values},
                                    self._build_config, self._apply_config)

        self.pacer = Pacer(self.clock.schedule.period_ns, config.max_catchup_s, config.busy_wait_s)
        self.rejects = RejectCounter(throttle_s=config.reject_warn_throttle_s)

        lockstep = self.lockstep
        qos = stream_qos(lockstep)
        self._pub_joints = self.create_publisher(JointState, JOINT_STATES, qos)
        self._pub_absolute = self.create_publisher(JointState, JOINT_STATES_ABSOLUTE, qos)
        self._pub_image = self.create_publisher(Image, CAMERA_IMAGE, stream_qos(lockstep, 100))
        self._pub_truth = self.create_publisher(PointStamped, GROUND_TRUTH, qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self._sub_torque = self.create_subscription(
            JointState, MOTOR_TORQUES, self.on_torque, torque_qos(lockstep),
            callback_group=PolledCallbackGroup())
        if lockstep:
            self._pub_clock = self.create_publisher(Clock, CLOCK, clock_qos())
            self._clock_msg = Clock()
            self._sub_pixel = self.create_subscription(
                PointStamped, END_EFFECTOR_PX, lambda _: None, stream_qos(True),
                callback_group=PolledCallbackGroup(), raw=True)

        self._raw_joints = RawTemplate(make_joint_state(0, ACTIVE_JOINTS, position=(0.0,) * 3),
                                       _set_position, 3)
        self._raw_absolute = RawTemplate(make_joint_state(0, ALL_JOINTS, position=(0.0,) * 6),
                                         _set_position, 6)
        self._raw_truth = RawTemplate(position_to_point((0.0, 0.0), 0), _set_point, 3)

        # statistics (seconds) and per-stream counters
        self.tick_period = LoopStats(_STATS_WINDOW)
        self.tick_compute = LoopStats(_STATS_WINDOW)
        self.step_compute = LoopStats(_STATS_WINDOW)
        self.lateness = LoopStats(_STATS_WINDOW)
        self.counts = {'joint_states': 0, 'ground_truth': 0, 'joint_states_absolute': 0,
                       'camera_image': 0, 'commands': 0}
        # lockstep: what the loop waits for, and how often it had to resend or give up
        self.waiting_for = ''
        self.lockstep_counts = {'resends': 0, 'timeouts': 0, 'zero_torque_ticks': 0,
                                'stale_commands': 0, 'stale_pixels': 0}
        self._wall_start_ns = 0
        self._window = None          # (wall ns, cpu s, counts, tick) at the previous diagnostics
        self._diag_job = None
        self._quiet_exists = self.clock.schedule.has_quiet_ticks()
        self._stop = threading.Event()
        self.ros_t0_ns = 0
        self.get_logger().info(
            f'rig ready: T = {self.clock.schedule.period_s * 1e3:g} ms, camera every '
            f'{self.clock.schedule.vision_every} ticks published {self.clock.schedule.latency_ticks} '
            f'ticks after exposure, absolute encoders every {self.clock.schedule.absolute_every} '
            f'ticks, watchdog {config.watchdog_timeout_s * 1e3:g} ms')

    # --- parameters -----------------------------------------------------------------------------
    def _build_config(self, values: dict[str, Any]) -> PlantConfig:
        for spec in RIG_PARAMS:
            if values[spec.name] != self._rig_values[spec.name]:
                raise ParameterError(spec.name, 'rig parameters are read-only while the plant runs; '
                                                'restart the node with a new parameter file')
        return PlantConfig.from_params(values)

    def _apply_config(self, config: PlantConfig) -> None:
        # called from the executor thread: the loop swaps it in between two ticks
        self._pending_config = config

    def _take_config(self) -> None:
        config, self._pending_config = self._pending_config, None
        old, self.config = self.config, config
        self.clock.configure(config)
        self._quiet_exists = self.clock.schedule.has_quiet_ticks()
        self.pacer.set_policy(config.max_catchup_s, config.busy_wait_s)
        self.rejects.throttle_s = config.reject_warn_throttle_s
        if config.realtime_priority != old.realtime_priority:
            self._apply_realtime(config.realtime_priority)
        self.get_logger().info(f'node parameters changed: {config}')

    def _apply_realtime(self, priority: int) -> None:
        if self.lockstep:       # no deadline to keep: normal scheduling (see run_lockstep)
            return
        apply_realtime_priority(self.get_logger(), priority)

    # --- commands -------------------------------------------------------------------------------
    def on_torque(self, msg: JointState) -> None:
        """A ``motor_torques`` message: validated by name, length and finiteness, then held.

        A bad one is counted by reason (warnings throttled); the last good command stays.
        """
        tau = self._validate(msg)
        if tau is not None:
            self.clock.feed(tau)
            self.counts['commands'] += 1

    def _poll_commands(self) -> None:
        for tau, _stamp in self._take_commands():
            self.clock.feed(tau)

    def _take_commands(self):
        """Every valid ``motor_torques`` queued: yields ``(tau, stamp_ns)``; bad ones are counted."""
        take = self._sub_torque.handle.take_message
        isfinite = math.isfinite
        while True:
            taken = take(JointState, True)
            if taken is None:
                return
            raw = taken[0]
            tau = effort_from_cdr(raw)
            if tau is not None and isfinite(tau[0]) and isfinite(tau[1]) and isfinite(tau[2]):
                stamp = header_stamp_ns(raw)
            else:     # not the canonical layout, or bad: the conversions say why
                try:
                    msg = deserialize_message(raw, JointState)
                except Exception as exc:      # bytes that are no JointState (rclpy RMWError)
                    if self.rejects.record('wrong_length'):
                        self.get_logger().warning(f'rejected {MOTOR_TORQUES}: undecodable CDR '
                                                  f'({exc}) ({self.rejects.total} so far)')
                    continue
                tau = self._validate(msg)
                if tau is None:
                    continue
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self.counts['commands'] += 1
            yield tau, stamp

    def _validate(self, msg: JointState):
        try:
            return tuple(joint_state_to_array(msg, ACTIVE_JOINTS, 'effort').tolist())
        except MessageRejected as exc:
            if self.rejects.record(exc):
                self.get_logger().warning(f'rejected {MOTOR_TORQUES}: {exc} '
                                          f'({self.rejects.total} so far)')
            return None

    # --- the loop -------------------------------------------------------------------------------
    def run(self) -> None:
        """Run the master clock until shutdown, :meth:`stop` or ``stop_after_s``."""
        if self.lockstep:
            return self.run_lockstep()
        set_timer_slack_ns(1)
        if self.config.realtime_priority > 0:
            self._apply_realtime(self.config.realtime_priority)
        gc.collect()
        gc.freeze()       # start-up objects leave the collector: no ~8 ms full collection later
        pacer, clock = self.pacer, self.clock
        period_ns = clock.schedule.period_ns
        ctx = self.context
        start_ns = pacer.start()
        self.ros_t0_ns = self.get_clock().now().nanoseconds
        self._wall_start_ns = start_ns
        self._window = (start_ns, time.process_time(), dict(self.counts), 0)
        last_start = start_ns
        last_tick = self._last_tick()
        while not self._stop.is_set() and ctx.ok() and clock.k < last_tick:
            skip = pacer.wait()
            t_start = time.monotonic_ns()
            if skip:
                self._poll_commands()
                for _ in range(skip):
                    clock.skip_tick()
                pacer.skip(skip)
                self.get_logger().warning(
                    f'loop stalled {pacer.lateness_ns * 1e-6:.1f} ms (> max_catchup_s): '
                    f'{skip} ticks stepped without publishing', throttle_duration_sec=5.0)
            self._tick(self.ros_t0_ns + clock.k * period_ns)
            t_end = time.monotonic_ns()
            self.tick_period.add((t_start - last_start) * 1e-9)
            self.tick_compute.add((t_end - t_start) * 1e-9)
            self.lateness.add(pacer.lateness_ns * 1e-9)
            last_start = t_start
            pacer.done()
        self._log_end()

    def _last_tick(self) -> float:
        """The tick count after which ``stop_after_s`` ends the run (inf: never)."""
        if self.config.stop_after_s <= 0.0:
            return math.inf
        return int(round(self.config.stop_after_s / self.clock.schedule.period_s))

    def _log_end(self) -> None:
        sim_s = self.clock.t_s
        wall_s = max((time.monotonic_ns() - self._wall_start_ns) * 1e-9, 1e-9)
        self.get_logger().info(f'{"lockstep" if self.lockstep else "real time"}: {sim_s:.3f} s '
                               f'simulated in {wall_s:.3f} s of wall time: real-time factor '
                               f'{sim_s / wall_s:.3f}')

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current tick (thread-safe)."""
        self._stop.set()
        waiter = getattr(self, '_waiter', None)
        if waiter is not None:
            waiter.wake()

    # --- lockstep -------------------------------------------------------------------------------
    def run_lockstep(self) -> None:
        """Lockstep: step tick ``k`` once its torque (and pixel) arrived (module docstring).

        At normal scheduling whatever ``realtime_priority`` says: there is no deadline to keep,
        and a SCHED_FIFO loop that never sleeps long would starve the recorder.
        """
        gc.collect()
        gc.freeze()
        clock = self.clock
        schedule = clock.schedule
        T_ns = schedule.period_ns
        self.ros_t0_ns = SIM_EPOCH_NS
        self._waiter = Waiter(self, [self._sub_torque, self._sub_pixel])
        self._answered: set[int] = set()
        self._last_delivered = -1
        if not self._await_peers():
            return
        self._wall_start_ns = time.monotonic_ns()
        self._window = (self._wall_start_ns, time.process_time(), dict(self.counts), 0)
        last_tick = self._last_tick()
        released: list = []         # images published at the end of the previous tick
        degraded = False            # the peer timed out: zero torque at wall-clock pace
        while not self._stop.is_set() and self.context.ok() and clock.k < last_tick:
            k = clock.k
            stamp = SIM_EPOCH_NS + k * T_ns
            flags = clock.begin_tick()
            self._publish_samples(stamp, flags)
            exposure = stamp - schedule.delivery_ticks * T_ns if flags & DELIVERY else None
            tau, outcome = self._await_inputs(k, stamp, exposure, flags, released, degraded)
            if outcome == 'stop':
                self.exit_code = 1
                break
            degraded = outcome == 'timeout' or (degraded and tau is None)
            if tau is not None:
                clock.feed(tau)
            else:
                self.lockstep_counts['zero_torque_ticks'] += 1
            clock.end_tick(zero_torque=tau is None)
            x, y = clock.plant.ground_truth()
            self._pub_truth.publish(self._raw_truth.fill(stamp + T_ns, (x, y, 0.0)))
            self.counts['ground_truth'] += 1
            released = self._publish_released()
            if self._pending_config is not None:
                self._take_config()
            if flags & DIAGNOSTICS_DUE and k > 0:
                for _ in self._diagnostics_job(stamp):
                    pass
        if clock.k >= last_tick:
            self._drain(schedule)
        self._log_end()

    def _drain(self, schedule) -> None:
        """End of a lockstep run: wait for the tracker's answers to the frames already published
        and for every subscriber to acknowledge every sample, so a recorder gets the whole run
        (each wait bounded by ``lockstep_timeout_s``)."""
        from rclpy.duration import Duration
        T_ns = schedule.period_ns
        last_exposure = SIM_EPOCH_NS + (self.clock.k - 1 - schedule.latency_ticks) * T_ns
        wanted = {SIM_EPOCH_NS + e * T_ns for e in range(0, self.clock.k, schedule.vision_every)
                  if SIM_EPOCH_NS + e * T_ns <= last_exposure and
                  SIM_EPOCH_NS + e * T_ns > self._last_delivered}
        deadline = time.monotonic() + self.config.lockstep_timeout_s
        take = self._sub_pixel.handle.take_message
        while wanted - self._answered and time.monotonic() < deadline and not self._stop.is_set():
            while (taken := take(PointStamped, True)) is not None:
                answer = header_stamp_ns(taken[0])
                if answer is not None:
                    self._answered.add(answer)
            self._waiter.wait(0.05)
        if wanted - self._answered:
            self.get_logger().warning(f'lockstep: {len(wanted - self._answered)} frame(s) of the '
                                      'end of the run not answered by the tracker')
        timeout = Duration(seconds=self.config.lockstep_timeout_s)
        for pub in (self._pub_joints, self._pub_absolute, self._pub_image, self._pub_truth,
                    self._pub_clock):
            pub.wait_for_all_acked(timeout)

    def _await_peers(self) -> bool:
        """Before tick 0: wait until the controller, the tracker (and a recorder) are matched."""
        need = self.config.lockstep_start_subscribers
        torques, pixels = (self.resolve_topic_name(t) for t in (MOTOR_TORQUES, END_EFFECTOR_PX))
        last_log = 0.0
        while not self._stop.is_set() and self.context.ok():
            missing = []
            if self._pub_joints.get_subscription_count() < need:
                missing.append(f'{need} subscriber(s) of {JOINT_STATES}')
            if self._pub_image.get_subscription_count() < 1:
                missing.append(f'a subscriber of {CAMERA_IMAGE}')
            if self.count_publishers(torques) < 1:
                missing.append(f'a publisher of {MOTOR_TORQUES}')
            if self.count_publishers(pixels) < 1:
                missing.append(f'a publisher of {END_EFFECTOR_PX}')
            if not missing:
                self.waiting_for = ''
                time.sleep(0.2)         # let the endpoints' matching settle
                return True
            self.waiting_for = 'tick 0: ' + ', '.join(missing)
            now = time.monotonic()
            if now - last_log > 5.0:
                self.get_logger().info(f'lockstep: waiting for {self.waiting_for}')
                last_log = now
            time.sleep(0.05)
        return False

    def _publish_samples(self, stamp: int, flags: int) -> None:
        """``/clock`` and the tick's encoder samples (sent again by a resend)."""
        msg = self._clock_msg
        msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
        self._pub_clock.publish(msg)
        self._publish_encoders(stamp, flags)

    def _publish_encoders(self, stamp: int, flags: int) -> None:
        """The tick's incremental (every tick) and absolute (at ABSOLUTE ticks) encoder samples."""
        plant, counts = self.clock.plant, self.counts
        self._pub_joints.publish(self._raw_joints.fill(stamp, plant.incremental_encoders()))
        counts['joint_states'] += 1
        if flags & ABSOLUTE:
            theta, alpha = plant.absolute_encoders()
            self._pub_absolute.publish(self._raw_absolute.fill(stamp, theta + alpha))
            counts['joint_states_absolute'] += 1

    def _publish_released(self) -> list:
        """Publish the frames released at the end of the tick; returns their messages."""
        clock, out = self.clock, []
        frame = clock.pop_released()
        while frame is not None:
            slot = frame.slot
            exposure_ns = self.ros_t0_ns + frame.exposure_tick * clock.schedule.period_ns
            msg = fill_image(slot.msg, slot.pixels, exposure_ns)
            self._pub_image.publish(msg)
            out.append(msg)
            self.counts['camera_image'] += 1
            clock.recycle(frame)
            frame = clock.pop_released()
        return out

    def _await_inputs(self, k: int, stamp: int, exposure: int | None, flags: int,
                      released: list, degraded: bool):
        """Wait for tick ``k``'s torque (and the pixel of ``exposure``): ``(tau, outcome)``.

        ``outcome`` is ``'ok'``, ``'timeout'`` (tau None: step with zero torque), ``'late'``
        (degraded: one period of wall time passed without an answer) or ``'stop'``.
        """
        cfg, counts = self.config, self.lockstep_counts
        take_pixel = self._sub_pixel.handle.take_message
        answered = self._answered          # exposures [ns] the tracker has answered
        tau = None
        t0 = time.monotonic()
        resend_at = t0 + cfg.lockstep_resend_s
        # tick 0 waits for the peers to start (the controller checks its gains first): the
        # timeout counts from the first answer on
        give_up = t0 + (self.clock.schedule.period_s if degraded else
                        cfg.lockstep_timeout_s if k > 0 else math.inf)
        next_log = t0 + 5.0
        while True:
            for command, command_stamp in self._take_commands():
                if command_stamp == stamp:
                    tau = command
                else:
                    counts['stale_commands'] += 1
            while (taken := take_pixel(PointStamped, True)) is not None:
                answer = header_stamp_ns(taken[0])
                if answer is not None and answer > self._last_delivered:
                    answered.add(answer)
                else:
                    counts['stale_pixels'] += 1
            pixel = exposure is None or exposure in answered
            if tau is not None and pixel:
                if exposure is not None:
                    answered.discard(exposure)
                    self._last_delivered = exposure
                if self.waiting_for:
                    self.get_logger().info(f'lockstep: tick {k} answered, going on')
                self.waiting_for = ''
                return tau, 'ok'
            if self._stop.is_set() or not self.context.ok():
                return None, 'stop'
            now = time.monotonic()
            if now >= give_up:
                if degraded:
                    return None, 'late'
                self.waiting_for = (f'{MOTOR_TORQUES} stamped {stamp} ns (tick {k})' if tau is None
                                    else f'{END_EFFECTOR_PX} of the exposure at {exposure} ns')
                counts['timeouts'] += 1
                self.get_logger().error(
                    f'lockstep: no answer for {cfg.lockstep_timeout_s:g} s, waiting for '
                    f'{self.waiting_for}: ' + ('stopping the run' if cfg.lockstep_on_timeout == 'stop'
                                               else 'zero torque at wall-clock pace until it answers'))
                for _ in self._diagnostics_job(stamp):
                    pass
                return None, ('stop' if cfg.lockstep_on_timeout == 'stop' else 'timeout')
            if k == 0 and now >= next_log:
                self.waiting_for = f'{MOTOR_TORQUES} stamped {stamp} ns (tick 0: is the controller up?)'
                self.get_logger().info(f'lockstep: waiting for {self.waiting_for}')
                next_log = now + 5.0
            if now >= resend_at:
                self._publish_samples(stamp, flags)
                for msg in released:
                    self._pub_image.publish(msg)
                counts['resends'] += 1
                resend_at = now + cfg.lockstep_resend_s
            self._waiter.wait(min(resend_at, give_up) - now)

    def _tick(self, stamp_ns: int) -> None:
        clock = self.clock
        plant = clock.plant
        counts = self.counts
        self._poll_commands()
        k = clock.k
        flags = clock.begin_tick()
        self._publish_encoders(stamp_ns, flags)
        clock.end_tick()
        # the state at the end of the tick, stamped with its instant (as in lockstep)
        x, y = plant.ground_truth()
        self._pub_truth.publish(self._raw_truth.fill(stamp_ns + clock.schedule.period_ns,
                                                     (x, y, 0.0)))
        counts['ground_truth'] += 1
        self.step_compute.add(clock.step_time_s)
        frame = clock.pop_released()
        while frame is not None:
            slot = frame.slot
            exposure_ns = self.ros_t0_ns + frame.exposure_tick * clock.schedule.period_ns
            self._pub_image.publish(fill_image(slot.msg, slot.pixels, exposure_ns))
            counts['camera_image'] += 1
            clock.recycle(frame)
            frame = clock.pop_released()
        # housekeeping, one chunk per quiet tick
        if self._pending_config is not None:
            self._take_config()
        if flags & DIAGNOSTICS_DUE and k > 0 and self._diag_job is None:
            self._diag_job = self._diagnostics_job(stamp_ns)
        if self._diag_job is not None and (clock.schedule.is_quiet(k) or not self._quiet_exists):
            try:
                next(self._diag_job)
            except StopIteration:
                self._diag_job = None

    # --- diagnostics ----------------------------------------------------------------------------
    def _diagnostics_job(self, stamp_ns: int):
        """Generator publishing one /diagnostics message; each step fits in a tick's slack."""
        now_ns, cpu_s = time.monotonic_ns(), time.process_time()
        counts = dict(self.counts)
        then_ns, then_cpu_s, then_counts, then_k = self._window
        k = self.clock.k
        self._window = (now_ns, cpu_s, counts, k)
        wall_s = max((now_ns - then_ns) * 1e-9, 1e-9)
        sim_s = (k - then_k) * self.clock.schedule.period_s
        # rates per second of the node's time: simulated time in lockstep
        elapsed_s = max(sim_s, 1e-9) if self.lockstep else wall_s
        rates = {name: (counts[name] - then_counts[name]) / elapsed_s for name in counts}
        rates['real_time_factor'] = sim_s / wall_s
        cpu_percent = 100.0 * (cpu_s - then_cpu_s) / wall_s
        summaries = {}
        for name in ('tick_period', 'tick_compute', 'step_compute', 'lateness'):
            summaries[name] = getattr(self, name).summary()
            yield
        msg = self._diagnostics_message(stamp_ns, rates, cpu_percent, summaries)
        yield
        self._pub_diag.publish(msg)

    def _diagnostics_message(self, stamp_ns: int, rates: dict, cpu_percent: float,
                             summaries: dict) -> DiagnosticArray:
        clock, pacer, schedule = self.clock, self.pacer, self.clock.schedule
        nominal = {
            'joint_states': 1.0 / schedule.period_s,
            'ground_truth': 1.0 / schedule.period_s,
            'joint_states_absolute': 1.0 / (schedule.absolute_every * schedule.period_s),
            'camera_image': 1.0 / (schedule.vision_every * schedule.period_s),
        }
        us = 1e6
        tp, tc, sc, la = (summaries[n] for n in ('tick_period', 'tick_compute', 'step_compute',
                                                 'lateness'))
        slow = [n for n, hz in nominal.items() if rates[n] < 0.99 * hz]
        level = 'ERROR' if self.waiting_for and self.lockstep_counts['timeouts'] else \
            'WARN' if slow or pacer.stalls or self.waiting_for else 'OK'
        loop = make_diagnostic_status(
            diagnostic_name(PLANT_NODE, 'loop'), level, {
                'tick_rate_hz': rates['joint_states'],
                'tick_period_p50_us': tp['p50_s'] * us, 'tick_period_p99_us': tp['p99_s'] * us,
                'tick_period_max_us': tp['max_s'] * us,
                'lateness_p50_us': la['p50_s'] * us, 'lateness_p99_us': la['p99_s'] * us,
                'tick_compute_p50_us': tc['p50_s'] * us, 'tick_compute_p99_us': tc['p99_s'] * us,
                'step_compute_p50_us': sc['p50_s'] * us, 'step_compute_p99_us': sc['p99_s'] * us,
                'overruns': pacer.overruns, 'stalls': pacer.stalls,
                'skipped_ticks': pacer.skipped, 'cpu_percent': cpu_percent,
                'ticks': clock.k, 'sim_time_s': clock.t_s, 'lockstep': self.lockstep,
                'real_time_factor': rates['real_time_factor'],
                'lockstep_waiting_for': self.waiting_for,
                **{f'lockstep_{n}': v for n, v in self.lockstep_counts.items()},
            }, message=(f'lockstep: waiting for {self.waiting_for}' if self.waiting_for else
                        f'below nominal rate: {", ".join(slow)}' if slow else
                        f'{rates["joint_states"]:.1f} Hz' + (
                            f' simulated, real-time factor {rates["real_time_factor"]:.2f}'
                            if self.lockstep else '')))
        streams = make_diagnostic_status(
            diagnostic_name(PLANT_NODE, 'streams'), 'WARN' if slow else 'OK', {
                **{f'{n}_hz': rates[n] for n in nominal},
                **{f'{n}_nominal_hz': hz for n, hz in nominal.items()},
                'camera_frames_skipped': clock.frames_skipped,
                'camera_latency_ticks': schedule.latency_ticks,
            })
        wd = clock.watchdog
        torque = make_diagnostic_status(
            diagnostic_name(PLANT_NODE, 'torque'), 'WARN' if wd.state == TRIPPED else 'OK', {
                'watchdog': wd.state, 'watchdog_trips': wd.trips, 'brake': clock.braked,
                'watchdog_timeout_s': self.config.watchdog_timeout_s,
                'command_age_s': (-1.0 if wd.last_feed_tick is None
                                  else (clock.k - wd.last_feed_tick) * schedule.period_s),
                'commands_hz': rates['commands'], 'commands_total': self.counts['commands'],
                'tau1_nm': clock.tau[0], 'tau2_nm': clock.tau[1], 'tau3_nm': clock.tau[2],
                **self.rejects.as_diagnostic_values('rejected'),
            }, message={ACTIVE: 'holding the last valid command',
                        TRIPPED: 'watchdog: no valid command, zero torque'}.get(
                            wd.state, 'waiting for the first command: brake engaged' if clock.braked
                            else 'waiting for the first command: zero torque'))
        plant = clock.plant
        info = clock.last_step
        mechanics = make_diagnostic_status(
            diagnostic_name(PLANT_NODE, 'mechanics'),
            'WARN' if info is not None and info.at_stop else 'OK', {
                'at_stop': bool(info is not None and info.at_stop),
                'stop_count': plant.stop_count, 'saturation_count': plant.saturation_count,
            })
        return make_diagnostic_array(stamp_ns, (loop, streams, torque, mechanics))


def main(args=None):
    """Entry point of ``plant_node``: exit code 2 on a bad parameter, 0 on a clean shutdown.

    SIGINT and SIGTERM stop the loop at a tick boundary (rclpy's own signal handlers would shut
    the context down in the middle of a tick), then the node is destroyed and rclpy shut down
    (:func:`~pprobot_interfaces.realtime.run_polled_node`).  A name in a parameter file that no
    node of the graph declares is refused first
    (:func:`~pprobot_interfaces.parameters.check_node_arguments`).
    """
    if check_node_arguments(PLANT_NODE, args):
        return 2
    return run_polled_node(PLANT_NODE, PlantNode, args)


if __name__ == '__main__':
    sys.exit(main())
