"""controller_node: the control computer of the rig, eq. 44 on the 0.5 ms master clock.

``ros2 run pprobot_control controller_node --ros-args --params-file config/rig.yaml
--params-file config/controller.yaml [--params-file config/experiments/<x>.yaml]``

Subscribes (namespace ``/pprobot``, docs/ARCHITECTURE.md) to ``joint_states``,
``joint_states_absolute``, ``end_effector_px`` and ``reference_px``; publishes ``motor_torques``
(JointState effort ``theta1..3`` [N m], stamped at the tick) every tick once every input has
arrived, and ``/diagnostics`` every ``diagnostics_period_s``.  The law and the modes (waiting,
running, damping, fault) are :class:`~pprobot_model.controller_core.ControllerCore`'s, the
offline experiment's own; this module moves samples and parameters in and torques out:

- **real time**: the main thread sleeps to absolute deadlines
  (:class:`~pprobot_interfaces.realtime.pacers.DeadlineClock`; a tick woken a period late skips
  the missed ticks), takes every queued sample (:class:`~pprobot_control.inputs.ControllerInputs`),
  runs the core and publishes a pre-serialized torque;
- **lockstep** (``lockstep: true``, with the plant's): it waits on its subscriptions and computes
  tick ``k`` the moment it holds everything the tick needs, through
  :class:`pprobot_model.lockstep.LockstepInputs` (the offline experiment's feeder, so the two
  compute the same torques); it answers every tick, and a tick the plant sends again with the
  same torque.  Timeouts then count simulated time.

The loop skeleton is :class:`~pprobot_interfaces.realtime.polled.PolledNode`'s.  Before the loop
the node logs the Proposition 2 verdict (eq. 47-48) for its gains on the rig it believes
(``check_gains_at_start:=false`` skips the scan).  Parameters: :data:`NODE_PARAMS`, the
registry's list (:func:`pprobot_model.registry.node_params`): the law's and ``law`` from
``config/controller.yaml``; the rig names the controller believes, from ``config/rig.yaml``'s
``/**`` unless its own section overrides them (:mod:`pprobot_model.belief`: a calibration
error); the timing; the mode machine's and the node's.  The timing, the other rig names
(masses, friction ..., for Proposition 2), ``diagnostics_period_s``, ``check_gains_at_start``
and ``lockstep`` are read-only, every other one is changeable at runtime.  A bad parameter
at start prints ``controller: <parameter>: <reason>`` on stderr and exits with code 2.
"""
from __future__ import annotations

import contextlib
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from pprobot_interfaces import ACTIVE_JOINTS, CONTROLLER_NODE, DIAGNOSTICS, MOTOR_TORQUES, \
    diagnostics_qos, node_clock_ns
from pprobot_interfaces.cdr import joint_state_template
from pprobot_interfaces.contract import SIM_EPOCH_NS, reference_qos, stream_qos, torque_qos
from pprobot_interfaces.node_main import run_polled_node
from pprobot_interfaces.parameters import ParameterGuard, declare_and_read
from pprobot_interfaces.realtime import DeadlineClock, LoopStats, PolledCallbackGroup, PolledNode
from pprobot_model.controller_core import CORE_DEFAULTS, ControllerCore, CoreConfig
from pprobot_model.lockstep import LockstepInputs
from pprobot_model.belief import belief_rig
from pprobot_model.control_law import CONTROLLER_DEFAULTS
from pprobot_model.params import ParameterError, ParamSpec
from pprobot_model.registry import check_loop_priorities, controller_rig_rest, node_params
from pprobot_model.rig import RIG_PARAMS, Rig

from .controller_diagnostics import controller_diagnostics
from .inputs import INPUTS, ControllerInputs, InputStream

__all__ = ['ControllerNode', 'NODE_PARAMS', 'NODE_DEFAULTS', 'main']

NODE_PARAMS: tuple[ParamSpec, ...] = node_params(CONTROLLER_NODE)
"""Every parameter of the node, as the graph-wide registry lists it: the law's, the mode machine's,
the rig's as the controller believes it, the node's own (:data:`pprobot_model.registry.CONTROLLER_NODE_OWN`)."""

_RIG_REST = tuple(s.name for s in controller_rig_rest())
"""The rig names the law does not use (masses, friction ...): read-only, for Proposition 2."""

NODE_DEFAULTS: dict[str, Any] = {
    **{n: list(v) if isinstance(v, tuple) else v for n, v in Rig.default().params.items()
       if n in _RIG_REST},
    **{k: list(v) if isinstance(v, tuple) else v for k, v in CONTROLLER_DEFAULTS.items()},
    **CORE_DEFAULTS, 'diagnostics_period_s': 1.0, 'reject_warn_throttle_s': 5.0, 'busy_wait_s': 0.0,
    'realtime_priority': 50, 'middleware_priority': 45, 'cpu_affinity': 1, 'check_gains_at_start': True,
    'lockstep': False}
"""Defaults of the parameters the files may omit (the law's have none: config/controller.yaml;
the rest of the rig's are the packaged rig.yaml's)."""

_READ_ONLY = ('timing.control_period_s', 'timing.vision_period_s', 'timing.absolute_period_s',
              'timing.vision_delay_s', 'diagnostics_period_s', 'check_gains_at_start',
              'lockstep') + _RIG_REST


class ControllerNode(PolledNode):
    """The visual PID controller node ``/pprobot/controller`` (see the module docstring).

    Raises
    ------
    ParameterError
        At construction, naming the first missing or bad parameter.
    """

    def __init__(self, **kwargs):
        super().__init__(CONTROLLER_NODE, **kwargs)
        values = declare_and_read(self, NODE_PARAMS, NODE_DEFAULTS, read_only=_READ_ONLY)
        # the rig as this node believes it: /** unless its own section says otherwise
        self._rig_values = {s.name: values[s.name] for s in RIG_PARAMS}
        self.config = self._build(values)
        self.core = ControllerCore(self.config[0])
        self._guard = ParameterGuard(self, NODE_PARAMS, values, self._build, self._offer)
        self.period_ns = int(round(values['timing.control_period_s'] * 1e9))
        self.diagnostics_period_s = values['diagnostics_period_s']
        self.check_gains_at_start = values['check_gains_at_start']
        self.pacer = DeadlineClock(self.period_ns, self.config[2])
        self.lockstep = lockstep = values['lockstep']
        polled = PolledCallbackGroup()
        self.streams = {}
        for name, (topic, msg_type) in INPUTS.items():
            qos = reference_qos(lockstep) if name == 'reference' else stream_qos(lockstep)
            sub = self.create_subscription(msg_type, topic, lambda _: None, qos,
                                           callback_group=polled, raw=True)
            self.streams[name] = InputStream(name, topic, sub, msg_type, self.config[1])
        self.inputs = ControllerInputs(self.streams, self.get_logger().warning)
        self.lockstep_inputs: LockstepInputs | None = None
        self._torque_raw = joint_state_template(ACTIVE_JOINTS, 'effort')
        self._pub_torque = self.create_publisher(JointState, MOTOR_TORQUES, torque_qos(lockstep))
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())

        window = max(16, int(round(self.diagnostics_period_s * 1e9 / self.period_ns)))
        self.period_dev = LoopStats(window)   # |tick start - previous tick start - T| [s]
        self.lateness = LoopStats(window)     # tick start - its deadline [s]
        self.compute = LoopStats(window)      # tick start to torque published [s]
        self.ticks = self.published = 0   # overruns and skipped ticks: the pacer's counts
        self.loop_start_stamp_ns = 0
        """Stamp of the first ``motor_torques`` published [ns on the node clock], 0 before it."""
        self.gain_check: str = 'not evaluated yet'
        self._diag_window = None
        self.tick_now_ns = 0
        core = self.config[0]
        self.get_logger().info(
            f'controller ready: T = {self.period_ns * 1e-6:g} ms, inputs '
            f'{", ".join(t for t, _ in INPUTS.values())} -> {self._pub_torque.topic_name}; vision '
            f'timeout {core.vision_timeout_s * 1e3:g} ms, encoder timeouts '
            f'{core.joint_state_timeout_s * 1e3:g} / {core.absolute_timeout_s * 1e3:g} ms')

    # --- parameters -----------------------------------------------------------------------------
    @staticmethod
    def _build(values: dict) -> tuple[CoreConfig, float, int, tuple[int, int], int]:
        check_loop_priorities(values['realtime_priority'], values['middleware_priority'])
        return (CoreConfig.from_params(values), values['reject_warn_throttle_s'],
                int(round(values['busy_wait_s'] * 1e9)),
                (values['realtime_priority'], values['middleware_priority']), values['cpu_affinity'])

    def _offer(self, built: tuple[CoreConfig, float, int, tuple[int, int], int]) -> None:
        self.offer_config(built)
        law = built[0].law
        self.get_logger().info(f'parameters changed: K_P = {law.kp}, K_I = {law.ki}, '
                               f'K_D = {law.kd}; applied from the next tick')

    def configure(self, old, new) -> None:
        core_config, throttle_s, busy_wait_ns, priorities, cpu = new
        self.core.configure(core_config)
        for stream in self.streams.values():
            stream.rejects.throttle_s = throttle_s
        self.pacer.busy_wait_ns = busy_wait_ns
        if priorities != old[3]:
            self.apply_realtime(*priorities)
        if cpu != old[4]:
            self.apply_cpu(cpu)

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
        """Evaluate eq. 47-48 for the start-up gains and log the verdict (scans the workspace)."""
        from pprobot_model.stability import check_gains
        try:
            law = self.core.config.law
            check = check_gains(self.rig_for_gain_check(), law)
            self.gain_check = check.report(law)
            log = self.get_logger().info if check.cond47_holds and check.cond48_holds else \
                self.get_logger().warning
            log(self.gain_check)
        except (ParameterError, ValueError) as exc:
            self.gain_check = f'Proposition 2 not evaluated: {exc}'
            self.get_logger().warning(self.gain_check)
        return self.gain_check

    # --- the loop -------------------------------------------------------------------------------
    def run(self) -> None:
        """Run the loop until :meth:`stop` or the context's shutdown."""
        self.prepare_loop(1000, *self.config[3], cpu=self.config[4])
        self._diag_window = (time.monotonic_ns(), time.process_time(), 0, 0, 0, 0)
        if self.lockstep:
            return self._run_lockstep()
        core, pacer, inputs = self.core, self.pacer, self.inputs
        clock_ns = node_clock_ns(self)
        period_ns = self.period_ns
        T_s = period_ns * 1e-9
        pub, raw = self._pub_torque, self._torque_raw
        period_dev, lateness, compute = self.period_dev, self.lateness, self.compute
        diag_period_ns = int(round(self.diagnostics_period_s * 1e9))
        with contextlib.ExitStack() as handles:
            for stream in self.streams.values():      # held for the whole loop
                handles.enter_context(stream.sub.handle)
            start = pacer.start()
            last_start = None
            next_diag = start + diag_period_ns
            while self.ticks % 256 or self.running:
                advance = pacer.wait()
                t_start = time.monotonic_ns()
                self.tick_now_ns = now_ns = clock_ns()
                self.take_config()
                inputs.poll_real_time(core, now_ns, self.ticks)
                tau = core.tick(now_ns, advance * T_s)
                if tau is not None:
                    pub.publish(raw.fill(now_ns, tau))
                    if not self.published:
                        self.loop_start_stamp_ns = now_ns
                    self.published += 1
                compute.add((time.monotonic_ns() - t_start) * 1e-9)
                lateness.add(pacer.lateness_ns * 1e-9)
                if last_start is not None:
                    period_dev.add(abs(t_start - last_start - period_ns) * 1e-9)
                last_start = t_start
                self.ticks += 1
                # housekeeping after the torque is out: one diagnostics chunk per tick
                if t_start >= next_diag and self.schedule_diagnostics(t_start):
                    next_diag += diag_period_ns * max(1, (t_start - next_diag) // diag_period_ns + 1)
                self.step_diagnostics()

    def _run_lockstep(self) -> None:
        """Compute each tick once its inputs are held, until :meth:`stop`."""
        core = self.core
        feed = self.lockstep_inputs = LockstepInputs(core, core.config.schedule(), SIM_EPOCH_NS)
        pub, raw = self._pub_torque, self._torque_raw
        waiter = self.make_waiter([st.sub for st in self.streams.values()])
        diag_period_ns = int(round(self.diagnostics_period_s * 1e9))
        next_diag = time.monotonic_ns() + diag_period_ns
        while self.running:
            resend = self.inputs.poll_lockstep(feed)
            while feed.ready():
                self.take_config()
                k, tau = feed.step()
                self.tick_now_ns = stamp = feed.stamp_ns(k)
                pub.publish(raw.fill(stamp, tau))
                if not self.published:
                    self.loop_start_stamp_ns = stamp
                self.published += 1
                self.ticks += 1
                resend = False
            if resend and feed.last_tick is not None:
                pub.publish(raw.fill(feed.stamp_ns(feed.last_tick), feed.last_tau))
            now = time.monotonic_ns()
            if now >= next_diag:
                next_diag = now + diag_period_ns
                self.publish_diagnostics_now(now)
            if not feed.ready():
                waiter.wait(0.1)

    # --- diagnostics ----------------------------------------------------------------------------
    def diagnostics_job(self, mono_ns: int):
        """Generator publishing one /diagnostics message, one summary per tick (the ages and the
        stamp are those of the tick that builds the message)."""
        cpu_s = time.process_time()
        pacer = self.pacer
        then_ns, then_cpu, then_ticks, then_overruns, then_long, then_skipped = self._diag_window
        self._diag_window = (mono_ns, cpu_s, self.ticks, pacer.overruns, pacer.overruns_long_tick,
                             pacer.skipped)
        elapsed_s = max((mono_ns - then_ns) * 1e-9, 1e-9)
        window = {'rate_hz': (self.ticks - then_ticks) / elapsed_s,
                  'overruns': pacer.overruns - then_overruns,
                  'overruns_long_tick': pacer.overruns_long_tick - then_long,
                  'skipped': pacer.skipped - then_skipped,
                  'cpu_percent': 100.0 * (cpu_s - then_cpu) / elapsed_s}
        summaries = {}
        for name in ('period_dev', 'lateness', 'compute'):
            summaries[name] = getattr(self, name).summary((50.0, 99.0, 99.9))
            yield
        msg = controller_diagnostics(self, self.tick_now_ns, window, summaries)
        for stat in (self.period_dev, self.lateness, self.compute):
            stat.reset()
        yield
        self._pub_diag.publish(msg)


def _check_gains(node: ControllerNode) -> None:
    # with the parameter services up: the scan does not delay them
    if node.check_gains_at_start:
        node.log_gain_check()
    else:
        node.gain_check = 'not evaluated (check_gains_at_start is false)'


def main(args=None) -> int:
    """Entry point of ``controller_node``; returns the exit code: 0 after a normal shutdown
    (SIGINT, SIGTERM), 2 when the arguments or a parameter are bad, with ``controller: <why>``
    on stderr (:func:`~pprobot_interfaces.node_main.run_polled_node`)."""
    return run_polled_node(CONTROLLER_NODE, ControllerNode, args, before_run=_check_gains)


if __name__ == '__main__':
    sys.exit(main())
