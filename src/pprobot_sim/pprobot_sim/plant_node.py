"""The plant node: the rig's dynamics, encoders and camera on the 0.5 ms master clock.

``ros2 run pprobot_sim plant_node --ros-args --params-file config/rig.yaml
[--params-file config/plant.yaml]``

Publishes (namespace ``/pprobot``, docs/ARCHITECTURE.md): ``joint_states`` every tick,
``ground_truth`` every ``ground_truth_period_s``, ``joint_states_absolute`` every
``timing.absolute_period_s``, ``camera/image_raw``
every ``timing.vision_period_s`` (stamp = exposure, published ``camera_latency_s`` later) and
``/diagnostics`` every ``diagnostics_period_s``; subscribes to ``motor_torques`` (zero-order hold
of the last valid command, torque watchdog).  Every message is stamped with its tick's time
(``ground_truth``, the state at the end of the tick, with ``(k + 1) T``).

What a tick does is :class:`~pprobot_model.rig_clock.RigClock`'s, the offline experiment's own;
this module moves torques in and samples out, in one of two modes of time (``lockstep``):

- **real time** (default): the tick runs on a wall-clock deadline
  (:class:`~pprobot_interfaces.realtime.pacers.Pacer`), as on the rig;
- **lockstep**: the plant owns simulated time, publishes ``/clock``, and steps to tick ``k + 1``
  only once it holds the torque computed from tick ``k``'s samples
  (:class:`~pprobot_sim.lockstep_gate.LockstepGate`).

The loop skeleton (frozen heap, timer slack, SCHED_FIFO, configuration swap between ticks,
chunked diagnostics) is :class:`~pprobot_interfaces.realtime.polled.PolledNode`'s.  Parameters:
every rig value of :data:`pprobot_model.rig.RIG_PARAMS` (read-only; missing ones default to the
packaged ``rig.yaml``) and :data:`pprobot_model.plant_config.PLANT_PARAMS` (changeable at runtime,
but ``lockstep``).  A bad value at start prints ``plant: <parameter>: <reason>`` and exits 2.
"""
from __future__ import annotations

import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState

from pprobot_interfaces import (
    ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, CAMERA_IMAGE, DIAGNOSTICS, GROUND_TRUTH,
    JOINT_STATES, JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, PLANT_NODE, MessageRejected,
    RejectCounter, diagnostics_qos,
)
from pprobot_interfaces.cdr import RawImage, RawJointState, joint_state_template, point_template
from pprobot_interfaces.contract import CLOCK, END_EFFECTOR_PX, clock_qos, stream_qos, torque_qos
from pprobot_interfaces.node_main import run_polled_node
from pprobot_interfaces.parameters import ParameterGuard, declare_and_read
from pprobot_interfaces.realtime import LoopStats, Pacer, PolledCallbackGroup, PolledNode
from pprobot_model.kinematics import WorkspaceError
from pprobot_model.params import ParameterError
from pprobot_model.rig import RIG_PARAMS, Rig
from pprobot_model.plant_config import PLANT_DEFAULTS, PLANT_PARAMS, PlantConfig
from pprobot_model.rig_clock import FrameSlot, RigClock
from pprobot_model.schedule import ABSOLUTE, DIAGNOSTICS as DIAGNOSTICS_DUE, TRUTH

from .lockstep_gate import LockstepGate
from .plant_diagnostics import plant_diagnostics_job

__all__ = ['PlantNode', 'main']

_STATS_WINDOW = 2000
"""Samples kept for the percentiles of /diagnostics: the last 2000 ticks."""


class _ImageSlot(FrameSlot):
    """A frame buffer that is the data of a serialized ``sensor_msgs/Image``
    (:class:`~pprobot_interfaces.cdr.RawImage`: published raw, no message conversion)."""

    def __init__(self, width: int, height: int):
        self.raw = RawImage(width, height, CAMERA_FRAME)
        super().__init__(self.raw.pixels)


class PlantNode(PolledNode):
    """The rig simulator node ``/pprobot/plant`` (see the module docstring).

    Raises
    ------
    ParameterError
        At construction, naming the first bad parameter.
    """

    def __init__(self, **kwargs):
        super().__init__(PLANT_NODE, **kwargs)
        rig_names = [s.name for s in RIG_PARAMS]
        rig_values = declare_and_read(self, RIG_PARAMS, dict(Rig.default().params),
                                      read_only=rig_names)
        node_values = declare_and_read(self, PLANT_PARAMS, PLANT_DEFAULTS, read_only=('lockstep',))
        self.rig = Rig.from_params(rig_values)
        self.config = config = PlantConfig.from_params(node_values)
        w, h = self.rig['camera.width_px'], self.rig['camera.height_px']
        try:
            self.clock = RigClock(self.rig, config, new_slot=lambda: _ImageSlot(w, h))
        except WorkspaceError as exc:
            raise ParameterError('initial.end_effector_m', str(exc)) from exc
        self.lockstep = lockstep = config.lockstep
        if lockstep:
            self.clock.schedule.check_lockstep()
        self._rig_values = rig_values
        self.guard = ParameterGuard(self, RIG_PARAMS + PLANT_PARAMS, {**rig_values, **node_values},
                                    self._build_config, self.offer_config)
        self.pacer = Pacer(self.clock.schedule.period_ns, config.max_catchup_s, config.busy_wait_s)
        self.rejects = RejectCounter(throttle_s=config.reject_warn_throttle_s)
        # motor_torques: any stamp is accepted (the watchdog, not the stamp, judges a command)
        self._read_torque = RawJointState(ACTIVE_JOINTS, 'effort', check_stamps=False).read

        qos = stream_qos(lockstep)
        self.pub_joints = self.create_publisher(JointState, JOINT_STATES, qos)
        self._pub_absolute = self.create_publisher(JointState, JOINT_STATES_ABSOLUTE, qos)
        self.pub_image = self.create_publisher(Image, CAMERA_IMAGE, stream_qos(lockstep, 100))
        self._pub_truth = self.create_publisher(PointStamped, GROUND_TRUTH, qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self.sub_torque = self.create_subscription(
            JointState, MOTOR_TORQUES, lambda _: None, torque_qos(lockstep),
            callback_group=PolledCallbackGroup(), raw=True)
        self._pub_clock = self.sub_pixel = None
        if lockstep:
            self._pub_clock = self.create_publisher(Clock, CLOCK, clock_qos())
            self._clock_msg = Clock()
            self.sub_pixel = self.create_subscription(
                PointStamped, END_EFFECTOR_PX, lambda _: None, stream_qos(True),
                callback_group=PolledCallbackGroup(), raw=True)
        self._raw_joints = joint_state_template(ACTIVE_JOINTS)
        self._raw_absolute = joint_state_template(ALL_JOINTS)
        self._raw_truth = point_template()
        self.gate = LockstepGate(self)

        # statistics (seconds) and per-stream counters
        self.tick_period, self.tick_compute, self.step_compute, self.lateness = (
            LoopStats(_STATS_WINDOW) for _ in range(4))
        self.counts = {'joint_states': 0, 'ground_truth': 0, 'joint_states_absolute': 0,
                       'camera_image': 0, 'commands': 0}
        self.last_command_stamp_ns = -1
        """Header stamp of the newest valid ``motor_torques`` taken [ns], -1 before the first."""
        self._wall_start_ns = 0
        self.diag_window = None          # (wall ns, cpu s, counts, tick) at the previous diagnostics
        self._quiet_exists = self.clock.schedule.has_quiet_ticks()
        self.ros_t0_ns = 0
        s = self.clock.schedule
        self.get_logger().info(
            f'rig ready: T = {s.period_s * 1e3:g} ms, camera every {s.vision_every} ticks '
            f'published {s.latency_ticks} ticks after exposure, absolute encoders every '
            f'{s.absolute_every} ticks, watchdog {config.watchdog_timeout_s * 1e3:g} ms')

    # --- parameters -----------------------------------------------------------------------------
    def _build_config(self, values: dict[str, Any]) -> PlantConfig:
        for spec in RIG_PARAMS:
            if values[spec.name] != self._rig_values[spec.name]:
                raise ParameterError(spec.name, 'rig parameters are read-only while the plant runs; '
                                                'restart the node with a new parameter file')
        return PlantConfig.from_params(values)

    def configure(self, old: PlantConfig, new: PlantConfig) -> None:
        self.clock.configure(new)
        self._quiet_exists = self.clock.schedule.has_quiet_ticks()
        self.pacer.set_policy(new.max_catchup_s, new.busy_wait_s)
        self.rejects.throttle_s = new.reject_warn_throttle_s
        if (new.realtime_priority, new.middleware_priority) != \
                (old.realtime_priority, old.middleware_priority):
            self.apply_realtime(new.realtime_priority, new.middleware_priority)
        if new.cpu_affinity != old.cpu_affinity:
            self.apply_cpu(new.cpu_affinity)
        self.get_logger().info(f'node parameters changed: {new}')

    # --- commands in, samples out ---------------------------------------------------------------
    def take_commands(self):
        """Every valid ``motor_torques`` queued: yields ``(tau [N m], stamp [ns])``; bad ones are
        counted by reason (warnings throttled) and dropped."""
        take = self.sub_torque.handle.take_message
        while (taken := take(JointState, True)) is not None:
            try:
                tau, stamp = self._read_torque(taken[0])
            except MessageRejected as exc:
                if self.rejects.record(exc):
                    self.get_logger().warning(f'rejected {MOTOR_TORQUES}: {exc} '
                                              f'({self.rejects.total} so far)')
                continue
            self.counts['commands'] += 1
            self.last_command_stamp_ns = stamp
            yield tuple(tau), stamp

    def _publish_encoders(self, stamp: int, flags: int) -> None:
        """The tick's incremental (every tick) and absolute (ABSOLUTE ticks) encoder samples."""
        plant, counts = self.clock.plant, self.counts
        self.pub_joints.publish(self._raw_joints.fill(stamp, plant.incremental_encoders()))
        counts['joint_states'] += 1
        if flags & ABSOLUTE:
            theta, alpha = plant.absolute_encoders()
            self._pub_absolute.publish(self._raw_absolute.fill(stamp, theta + alpha))
            counts['joint_states_absolute'] += 1

    def publish_truth(self, stamp: int) -> None:
        """The state at the end of the tick stamped ``stamp`` [ns], with its instant."""
        x, y = self.clock.plant.ground_truth()
        self._pub_truth.publish(self._raw_truth.fill(stamp + self.clock.schedule.period_ns,
                                                     (x, y, 0.0)))
        self.counts['ground_truth'] += 1

    def publish_released(self) -> list:
        """Publish the frames released at the end of the tick; returns them serialized."""
        clock, out = self.clock, []
        while (frame := clock.pop_released()) is not None:
            exposure_ns = self.ros_t0_ns + frame.exposure_tick * clock.schedule.period_ns
            msg = frame.slot.raw.fill(exposure_ns)
            self.pub_image.publish(msg)
            out.append(msg)
            self.counts['camera_image'] += 1
            clock.recycle(frame)
        return out

    # --- the loop -------------------------------------------------------------------------------
    def run(self) -> None:
        """Run the master clock until :meth:`stop`, the context's shutdown or ``stop_after_s``."""
        self.prepare_loop(1, self.config.realtime_priority, self.config.middleware_priority, self.config.cpu_affinity)
        if self.lockstep:
            self.gate.run()
        else:
            self._run_real_time()
        self._log_end()

    def _run_real_time(self) -> None:
        pacer, clock = self.pacer, self.clock
        period_ns = clock.schedule.period_ns
        last_start = pacer.start()
        self.ros_t0_ns = self.get_clock().now().nanoseconds
        self.start_windows(last_start)
        last_tick = self.config.last_tick(self.clock.schedule.period_s)
        while self.running and clock.k < last_tick:
            skip = pacer.wait()
            t_start = time.monotonic_ns()
            if skip:
                for tau, _ in self.take_commands():
                    clock.feed(tau)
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

    def _tick(self, stamp_ns: int) -> None:
        """One real-time tick: the commands in, the rig stepped, the samples out, housekeeping."""
        clock = self.clock
        for tau, _ in self.take_commands():
            clock.feed(tau)
        k = clock.k
        flags = clock.begin_tick()
        self._publish_encoders(stamp_ns, flags)
        clock.end_tick()
        if flags & TRUTH:
            self.publish_truth(stamp_ns)
        self.step_compute.add(clock.step_time_s)
        self.publish_released()
        # housekeeping, one chunk per quiet tick
        self.take_config()
        if flags & DIAGNOSTICS_DUE and k > 0:
            self.schedule_diagnostics(stamp_ns)
        if clock.schedule.is_quiet(k) or not self._quiet_exists:
            self.step_diagnostics()

    def start_windows(self, wall_ns: int | None = None) -> None:
        """The run starts now (or at monotonic ``wall_ns``): the real-time factor and the first
        diagnostics window count from here."""
        self._wall_start_ns = time.monotonic_ns() if wall_ns is None else wall_ns
        self.diag_window = (self._wall_start_ns, time.process_time(), dict(self.counts), 0)

    def publish_samples(self, stamp: int, flags: int) -> None:
        """``/clock`` and the tick's encoder samples (sent again by a resend)."""
        msg = self._clock_msg
        msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
        self._pub_clock.publish(msg)
        self._publish_encoders(stamp, flags)

    def _log_end(self) -> None:
        sim_s = self.clock.t_s
        wall_s = max((time.monotonic_ns() - self._wall_start_ns) * 1e-9, 1e-9)
        self.get_logger().info(f'{"lockstep" if self.lockstep else "real time"}: {sim_s:.3f} s '
                               f'simulated in {wall_s:.3f} s of wall time: real-time factor '
                               f'{sim_s / wall_s:.3f}')

    # --- diagnostics ----------------------------------------------------------------------------
    def diagnostics_job(self, stamp_ns: int):
        return plant_diagnostics_job(self, stamp_ns)


def main(args=None) -> int:
    """Entry point of ``plant_node``: exit code 2 on a bad parameter, 0 on a clean shutdown,
    1 when a lockstep run stopped on a timeout (:func:`~pprobot_interfaces.node_main.run_polled_node`)."""
    return run_polled_node(PLANT_NODE, PlantNode, args)


if __name__ == '__main__':
    sys.exit(main())
