"""The real-time plant node: the rig's dynamics, encoders and camera on the 0.5 ms master clock.

``ros2 run pprobot_sim plant_node --ros-args --params-file config/rig.yaml
[--params-file config/plant.yaml]``

Publishes (namespace ``/pprobot``, DESIGN.md §3): ``joint_states`` and ``ground_truth`` every
tick (2 kHz), ``joint_states_absolute`` every ``timing.absolute_period_s`` (15 ms),
``camera/image_raw`` every ``timing.vision_period_s`` (5 ms; stamp = exposure, published
``camera_latency_s`` later) and ``/diagnostics`` every ``diagnostics_period_s``.  Subscribes to
``motor_torques`` (zero-order hold of the last valid command, torque watchdog).

Every message is stamped with its tick's time on the node's clock: the node's ROS time when tick 0
ran plus ``k T`` (the sample instant of the master clock, free of publication jitter).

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
from pprobot_interfaces.parameters import ParameterGuard, declare_and_read
from pprobot_interfaces.realtime import (PolledCallbackGroup, RawTemplate, apply_realtime_priority,
                                         run_polled_node)
from pprobot_model.kinematics import WorkspaceError
from pprobot_model.params import ParameterError
from pprobot_model.rig import RIG_PARAMS, Rig
from pprobot_model.timing import LoopStats, set_timer_slack_ns

from .rig_clock import (ABSOLUTE, ACTIVE, DIAGNOSTICS as DIAGNOSTICS_DUE, PLANT_DEFAULTS,
                        PLANT_PARAMS, TRIPPED, FrameSlot, Pacer, PlantConfig, RigClock)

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
        node_values = declare_and_read(self, PLANT_PARAMS, PLANT_DEFAULTS)
        self.rig = Rig.from_params(rig_values)
        config = PlantConfig.from_params(node_values)
        w, h = self.rig['camera.width_px'], self.rig['camera.height_px']
        try:
            self.clock = RigClock(self.rig, config, new_slot=lambda: _ImageSlot(w, h))
        except WorkspaceError as exc:
            raise ParameterError('initial.end_effector_m', str(exc)) from exc
        self.config = config
        self._pending_config: PlantConfig | None = None
        self._rig_values = rig_values
        self.guard = ParameterGuard(self, RIG_PARAMS + PLANT_PARAMS, {**rig_values, **node_values},
                                    self._build_config, self._apply_config)

        self.pacer = Pacer(self.clock.schedule.period_ns, config.max_catchup_s, config.busy_wait_s)
        self.rejects = RejectCounter(throttle_s=config.reject_warn_throttle_s)

        qos = sensor_qos()
        self._pub_joints = self.create_publisher(JointState, JOINT_STATES, qos)
        self._pub_absolute = self.create_publisher(JointState, JOINT_STATES_ABSOLUTE, qos)
        self._pub_image = self.create_publisher(Image, CAMERA_IMAGE, qos)
        self._pub_truth = self.create_publisher(PointStamped, GROUND_TRUTH, qos)
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self._sub_torque = self.create_subscription(
            JointState, MOTOR_TORQUES, self.on_torque, command_qos(),
            callback_group=PolledCallbackGroup())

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
        self._window = None          # (wall ns, cpu s, counts) at the previous diagnostics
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
        apply_realtime_priority(self.get_logger(), priority)

    # --- commands -------------------------------------------------------------------------------
    def on_torque(self, msg: JointState) -> None:
        """A ``motor_torques`` message: validated by name, length and finiteness, then held.

        A bad one is counted by reason (warnings throttled); the last good command stays.
        """
        try:
            tau = joint_state_to_array(msg, ACTIVE_JOINTS, 'effort')
        except MessageRejected as exc:
            if self.rejects.record(exc):
                self.get_logger().warning(f'rejected {MOTOR_TORQUES}: {exc} '
                                          f'({self.rejects.total} so far)')
            return
        self.clock.feed(tau)
        self.counts['commands'] += 1

    def _poll_commands(self) -> None:
        take = self._sub_torque.handle.take_message
        isfinite = math.isfinite
        while True:
            taken = take(JointState, True)
            if taken is None:
                return
            raw = taken[0]
            tau = effort_from_cdr(raw)
            if tau is not None and isfinite(tau[0]) and isfinite(tau[1]) and isfinite(tau[2]):
                self.clock.feed(tau)
                self.counts['commands'] += 1
            else:     # not the canonical layout, or bad: the conversions say why
                try:
                    msg = deserialize_message(raw, JointState)
                except Exception as exc:      # bytes that are no JointState (rclpy RMWError)
                    if self.rejects.record('wrong_length'):
                        self.get_logger().warning(f'rejected {MOTOR_TORQUES}: undecodable CDR '
                                                  f'({exc}) ({self.rejects.total} so far)')
                    continue
                self.on_torque(msg)

    # --- the loop -------------------------------------------------------------------------------
    def run(self) -> None:
        """Run the master clock until shutdown (or :meth:`stop`)."""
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
        self._window = (start_ns, time.process_time(), dict(self.counts))
        last_start = start_ns
        while not self._stop.is_set() and ctx.ok():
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

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current tick (thread-safe)."""
        self._stop.set()

    def _tick(self, stamp_ns: int) -> None:
        clock = self.clock
        plant = clock.plant
        counts = self.counts
        self._poll_commands()
        k = clock.k
        flags = clock.begin_tick()
        self._pub_joints.publish(self._raw_joints.fill(stamp_ns, plant.incremental_encoders()))
        x, y = plant.ground_truth()
        self._pub_truth.publish(self._raw_truth.fill(stamp_ns, (x, y, 0.0)))
        counts['joint_states'] += 1
        counts['ground_truth'] += 1
        if flags & ABSOLUTE:
            theta, alpha = plant.absolute_encoders()
            self._pub_absolute.publish(self._raw_absolute.fill(stamp_ns, theta + alpha))
            counts['joint_states_absolute'] += 1
        clock.end_tick()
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
        then_ns, then_cpu_s, then_counts = self._window
        self._window = (now_ns, cpu_s, counts)
        elapsed_s = max((now_ns - then_ns) * 1e-9, 1e-9)
        rates = {name: (counts[name] - then_counts[name]) / elapsed_s for name in counts}
        cpu_percent = 100.0 * (cpu_s - then_cpu_s) / elapsed_s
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
        loop = make_diagnostic_status(
            diagnostic_name(PLANT_NODE, 'loop'), 'WARN' if slow or pacer.stalls else 'OK', {
                'tick_rate_hz': rates['joint_states'],
                'tick_period_p50_us': tp['p50_s'] * us, 'tick_period_p99_us': tp['p99_s'] * us,
                'tick_period_max_us': tp['max_s'] * us,
                'lateness_p50_us': la['p50_s'] * us, 'lateness_p99_us': la['p99_s'] * us,
                'tick_compute_p50_us': tc['p50_s'] * us, 'tick_compute_p99_us': tc['p99_s'] * us,
                'step_compute_p50_us': sc['p50_s'] * us, 'step_compute_p99_us': sc['p99_s'] * us,
                'overruns': pacer.overruns, 'stalls': pacer.stalls,
                'skipped_ticks': pacer.skipped, 'cpu_percent': cpu_percent,
                'ticks': clock.k, 'sim_time_s': clock.t_s,
            }, message=(f'below nominal rate: {", ".join(slow)}' if slow else
                        f'{rates["joint_states"]:.1f} Hz'))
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
    (:func:`~pprobot_interfaces.realtime.run_polled_node`).
    """
    return run_polled_node(PLANT_NODE, PlantNode, args)


if __name__ == '__main__':
    sys.exit(main())
