"""The plant's lockstep loop, and what tick ``k`` waits for before the rig steps to ``k + 1``.

In lockstep (plant parameter ``lockstep: true``) the plant owns simulated time.  Tick ``k`` is
``SIM_EPOCH_NS + k T``; the plant publishes ``/clock`` and the tick's samples, then
:meth:`LockstepGate.await_inputs` holds the step until it has the ``motor_torques`` stamped
``k`` (computed from those samples) and, at a delivery tick, the tracker's ``end_effector_px``
for the frame exposed ``timing.vision_delay_s`` earlier (the tracker answers every frame, NaN
when it lost the marker).  Before tick 0, :meth:`~LockstepGate.await_peers` waits for the peers
(``lockstep_start_subscribers``); at the end of a run, :meth:`~LockstepGate.drain` waits for
the tracker's last answers and for every subscriber's acknowledgement, so a recorder gets the
whole run.

A peer that stops answering does not hang the graph silently: an input still missing after
``lockstep_resend_s`` of wall time makes the gate publish the tick's samples again (a peer
matched late); after ``lockstep_timeout_s`` (from tick 1 on) it logs and says in /diagnostics
what it waits for (:attr:`LockstepGate.waiting_for`), and with ``lockstep_on_timeout:
zero_torque`` the plant steps with zero torque at the pace of wall-clock time until the peer
answers again, or with ``stop`` ends the run (exit code 1).
"""
from __future__ import annotations

import math
import time

from geometry_msgs.msg import PointStamped

from pprobot_interfaces.cdr import header_stamp_ns
from pprobot_interfaces.contract import CAMERA_IMAGE, END_EFFECTOR_PX, JOINT_STATES, MOTOR_TORQUES, \
    SIM_EPOCH_NS
from pprobot_interfaces.node_main import flush_publishers
from pprobot_model.schedule import DELIVERY, DIAGNOSTICS, TRUTH

__all__ = ['LockstepGate', 'OK', 'TIMEOUT', 'LATE', 'STOP']

OK, TIMEOUT, LATE, STOP = 'ok', 'timeout', 'late', 'stop'
"""Outcomes of :meth:`LockstepGate.await_inputs`."""


class LockstepGate:
    """What the lockstep plant waits for, and how long (module docstring).

    Parameters
    ----------
    node : pprobot_sim.plant_node.PlantNode
        Its publishers, its ``motor_torques`` reader (``take_commands``), its pixel subscription,
        its waiter and its configuration (``lockstep_*``).

    Attributes
    ----------
    waiting_for : str
        What the gate waits for now ('' when nothing is overdue).
    counts : dict
        ``resends``, ``timeouts``, ``zero_torque_ticks``, ``stale_commands``, ``stale_pixels``.
    """

    def __init__(self, node):
        self.node = node
        self.waiting_for = ''
        self.counts = {'resends': 0, 'timeouts': 0, 'zero_torque_ticks': 0,
                       'stale_commands': 0, 'stale_pixels': 0}
        self.answered: set[int] = set()      # exposures [ns] the tracker has answered
        self.last_delivered = -1             # the last exposure delivered to the controller [ns]

    def run(self) -> None:
        """The lockstep loop: step tick ``k`` once its torque (and pixel) arrived, until the
        node stops, ``stop_after_s`` or a timeout with ``lockstep_on_timeout: stop``."""
        node = self.node
        clock = node.clock
        schedule = clock.schedule
        T_ns = schedule.period_ns
        node.ros_t0_ns = SIM_EPOCH_NS
        node.make_waiter([node.sub_torque, node.sub_pixel])
        if not self.await_peers():
            return
        node.start_windows()
        last_tick = node.config.last_tick(schedule.period_s)
        released: list = []         # images published at the end of the previous tick
        degraded = False            # the peer timed out: zero torque at wall-clock pace
        while node.running and clock.k < last_tick:
            k = clock.k
            stamp = SIM_EPOCH_NS + k * T_ns
            flags = clock.begin_tick()
            node.publish_samples(stamp, flags)
            exposure = stamp - schedule.delivery_ticks * T_ns if flags & DELIVERY else None

            def resend():
                node.publish_samples(stamp, flags)
                for msg in released:
                    node.pub_image.publish(msg)

            tau, outcome = self.await_inputs(k, stamp, exposure, resend, degraded)
            if outcome == STOP:
                node.exit_code = 1
                break
            degraded = outcome == TIMEOUT or (degraded and outcome == LATE)
            if outcome == OK:
                clock.feed(tau)
            else:
                self.counts['zero_torque_ticks'] += 1
            clock.end_tick(zero_torque=tau is None)
            if flags & TRUTH:
                node.publish_truth(stamp)
            released = node.publish_released()
            node.take_config()
            if flags & DIAGNOSTICS and k > 0:
                node.publish_diagnostics_now(stamp)
        if clock.k >= last_tick:
            self.drain()

    def _take_pixels(self) -> None:
        take = self.node.sub_pixel.handle.take_message
        while (taken := take(PointStamped, True)) is not None:
            answer = header_stamp_ns(taken[0])
            if answer is not None and answer > self.last_delivered:
                self.answered.add(answer)
            else:
                self.counts['stale_pixels'] += 1

    def await_peers(self) -> bool:
        """Before tick 0: wait until the controller, the tracker (and a recorder) are matched.

        False when the node was stopped first.
        """
        node = self.node
        need = node.config.lockstep_start_subscribers
        torques, pixels = (node.resolve_topic_name(t) for t in (MOTOR_TORQUES, END_EFFECTOR_PX))
        last_log = 0.0
        while node.running:
            missing = []
            if node.pub_joints.get_subscription_count() < need:
                missing.append(f'{need} subscriber(s) of {JOINT_STATES}')
            if node.pub_image.get_subscription_count() < 1:
                missing.append(f'a subscriber of {CAMERA_IMAGE}')
            if node.count_publishers(torques) < 1:
                missing.append(f'a publisher of {MOTOR_TORQUES}')
            if node.count_publishers(pixels) < 1:
                missing.append(f'a publisher of {END_EFFECTOR_PX}')
            if not missing:
                self.waiting_for = ''
                time.sleep(0.2)         # let the endpoints' matching settle
                return True
            self.waiting_for = 'tick 0: ' + ', '.join(missing)
            now = time.monotonic()
            if now - last_log > 5.0:
                node.get_logger().info(f'lockstep: waiting for {self.waiting_for}')
                last_log = now
            time.sleep(0.05)
        return False

    def await_inputs(self, k: int, stamp: int, exposure: int | None, resend, degraded: bool):
        """Wait for tick ``k``'s torque (and the pixel of ``exposure`` [ns]): ``(tau, outcome)``.

        ``resend()`` publishes the tick's samples again.  ``outcome`` is :data:`OK`,
        :data:`TIMEOUT` (tau None: step with zero torque), :data:`LATE` (``degraded``: one period
        of wall time passed without an answer) or :data:`STOP`.
        """
        node, counts = self.node, self.counts
        cfg = node.config
        tau = None
        t0 = time.monotonic()
        resend_at = t0 + cfg.lockstep_resend_s
        # tick 0 waits for the peers to start (the controller checks its gains first): the
        # timeout counts from the first answer on
        give_up = t0 + (node.clock.schedule.period_s if degraded else
                        cfg.lockstep_timeout_s if k > 0 else math.inf)
        next_log = t0 + 5.0
        while True:
            for command, command_stamp in node.take_commands():
                if command_stamp == stamp:
                    tau = command
                else:
                    counts['stale_commands'] += 1
            self._take_pixels()
            if tau is not None and (exposure is None or exposure in self.answered):
                if exposure is not None:
                    self.answered.discard(exposure)
                    self.last_delivered = exposure
                if self.waiting_for:
                    node.get_logger().info(f'lockstep: tick {k} answered, going on')
                self.waiting_for = ''
                return tau, OK
            if not node.running:
                return None, STOP
            now = time.monotonic()
            if now >= give_up:
                if degraded:
                    return None, LATE
                self.waiting_for = (f'{MOTOR_TORQUES} stamped {stamp} ns (tick {k})' if tau is None
                                    else f'{END_EFFECTOR_PX} of the exposure at {exposure} ns')
                counts['timeouts'] += 1
                stop = cfg.lockstep_on_timeout == 'stop'
                node.get_logger().error(
                    f'lockstep: no answer for {cfg.lockstep_timeout_s:g} s, waiting for '
                    f'{self.waiting_for}: ' + ('stopping the run' if stop else
                                               'zero torque at wall-clock pace until it answers'))
                node.publish_diagnostics_now(stamp)
                return None, (STOP if stop else TIMEOUT)
            if k == 0 and now >= next_log:
                self.waiting_for = f'{MOTOR_TORQUES} stamped {stamp} ns (tick 0: is the controller up?)'
                node.get_logger().info(f'lockstep: waiting for {self.waiting_for}')
                next_log = now + 5.0
            if now >= resend_at:
                resend()
                counts['resends'] += 1
                resend_at = now + cfg.lockstep_resend_s
            node.waiter.wait(min(resend_at, give_up) - now)

    def drain(self) -> None:
        """End of a run: wait for the tracker's answers to the frames already published, then for
        every subscriber of the node's reliable publishers to acknowledge every sample
        (:func:`~pprobot_interfaces.node_main.flush_publishers`; each wait bounded by
        ``lockstep_timeout_s``)."""
        node = self.node
        schedule, k = node.clock.schedule, node.clock.k
        T_ns = schedule.period_ns
        last_exposure = SIM_EPOCH_NS + (k - 1 - schedule.latency_ticks) * T_ns
        wanted = {SIM_EPOCH_NS + e * T_ns for e in range(0, k, schedule.vision_every)}
        wanted = {e for e in wanted if self.last_delivered < e <= last_exposure}
        deadline = time.monotonic() + node.config.lockstep_timeout_s
        while wanted - self.answered and time.monotonic() < deadline and node.running:
            self._take_pixels()
            node.waiter.wait(0.05)
        if wanted - self.answered:
            node.get_logger().warning(f'lockstep: {len(wanted - self.answered)} frame(s) of the '
                                      'end of the run not answered by the tracker')
        if not flush_publishers(node, node.config.lockstep_timeout_s):
            node.get_logger().warning(
                f'lockstep: a subscriber did not acknowledge every sample within '
                f'{node.config.lockstep_timeout_s:g} s of the end of the run')
