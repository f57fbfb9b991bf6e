"""The plant node's own parameters (not the rig's): watchdog, camera latency, pacing, lockstep.

:data:`PLANT_PARAMS` describes them once (the plant node declares them, the registry lists them,
the offline experiment reads the plant section of the files with them); :class:`PlantConfig` is
their validated, frozen value, swapped in between two ticks when one changes at runtime.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

from .params import ParamSpec, validate_params
from .registry import LOOP_PRIORITY_PARAMS, check_loop_priorities

__all__ = ['PLANT_PARAMS', 'PLANT_DEFAULTS', 'PlantConfig', 'LOCKSTEP_ON_TIMEOUT']

LOCKSTEP_ON_TIMEOUT = ('zero_torque', 'stop')


_P = ParamSpec
PLANT_PARAMS: tuple[ParamSpec, ...] = (
    _P('watchdog_timeout_s', 'float',
       'no valid motor_torques for longer than this zeroes the torque until the next valid one [s]',
       0.0, 10.0, True),
    _P('camera_latency_s', 'float',
       'delay from an exposure (the image stamp) to the image being published, rounded to ticks [s]',
       0.0, 1.0),
    _P('diagnostics_period_s', 'float', 'period of the /diagnostics status [s]', 0.1, 60.0),
    _P('ground_truth_period_s', 'float',
       'period of ground_truth, rounded to ticks (0 or one period: every tick); the samples are '
       'stamped at its multiples from tick 0 [s]', 0.0, 1.0),
    _P('max_catchup_s', 'float',
       'largest lateness made up by running the missed ticks back to back, all published; '
       'beyond it the missed ticks are stepped without publishing [s]', 0.0, 10.0),
    _P('busy_wait_s', 'float',
       'last part of the wait for each tick deadline spent spinning instead of sleeping [s]',
       0.0, 0.001),
    _P('reject_warn_throttle_s', 'float',
       'smallest interval between two warnings about rejected motor_torques of one reason [s]',
       0.0, 3600.0),
    *LOOP_PRIORITY_PARAMS,
    _P('brake_until_first_command', 'bool',
       'hold the end effector at rest until the first valid motor_torques (power-on brake) [-]'),
    _P('lockstep', 'bool',
       'lockstep simulated time: the plant publishes /clock and steps a tick only when the '
       'torque computed from it (and the pixel due at it) has arrived [-]'),
    _P('lockstep_timeout_s', 'float',
       'lockstep: wall time without the awaited input after which the plant says what it waits '
       'for and applies lockstep_on_timeout [s]', 0.0, 3600.0, True),
    _P('lockstep_on_timeout', 'str',
       'lockstep: after lockstep_timeout_s, zero_torque (step with zero torque, as the watchdog, '
       'and go on) or stop (end the run cleanly, exit code 1) [-]', choices=('zero_torque', 'stop')),
    _P('lockstep_resend_s', 'float',
       'lockstep: wall time without the awaited input after which the tick\'s samples are '
       'published again (a peer that was not matched yet) [s]', 0.0, 60.0, True),
    _P('lockstep_start_subscribers', 'int',
       'lockstep: subscribers joint_states must have before tick 0 (1: the controller; 2 with '
       'a recorder) [-]', 0, 100),
    _P('stop_after_s', 'float',
       'end the run after this much simulated time, exit code 0; 0 = run until stopped [s]',
       0.0, None),
)
"""Parameters of the plant node itself (the rig's are :data:`pprobot_model.rig.RIG_PARAMS`)."""

PLANT_DEFAULTS: dict[str, Any] = {
    'watchdog_timeout_s': 0.02,
    # 4 ms + the image hop, the tracker and the end_effector_px hop put the measurement at the
    # controller about timing.vision_delay_s (5 ms) after the exposure (bench/README.md)
    'camera_latency_s': 0.004,
    'diagnostics_period_s': 1.0,
    # the camera's rate: at 2 kHz ground_truth took 4-8 % of the graph's CPU; at 200 Hz the
    # paper run's steady-state error moves by 0.2 %, its settling time by up to 5 ms
    # (bench/README.md, "What runs at 2 kHz: ground truth")
    'ground_truth_period_s': 0.005,
    'max_catchup_s': 0.02,
    'busy_wait_s': 0.0,
    'reject_warn_throttle_s': 5.0,
    # as ros2_control's controller_manager does: try SCHED_FIFO 50, warn when it is refused
    'realtime_priority': 50,
    # just under the loop: the loop's take or send waits for a lock one of them holds, and at
    # normal scheduling the recorder or the tracker ran first (bench/README.md, "Middleware
    # threads")
    'middleware_priority': 45,
    # the controller on CPU 1: the two SCHED_FIFO loops never share a core (bench/README.md,
    # "CPU affinity")
    'cpu_affinity': 0,
    # like a rig powered on with its brakes engaged: the load torque does not move it before the
    # controller's first command (afterwards a watchdog trip only zeroes the torque)
    'brake_until_first_command': True,
    'lockstep': False,
    'lockstep_timeout_s': 5.0,
    'lockstep_on_timeout': 'zero_torque',
    'lockstep_resend_s': 1.0,
    'lockstep_start_subscribers': 1,
    'stop_after_s': 0.0,
}
"""Defaults of :data:`PLANT_PARAMS` (``config/plant.yaml`` repeats them with their rationale)."""

# per-tick event flags returned by RigClock.begin_tick (plain ints: cheap at 2 kHz)
@dataclass(frozen=True)
class PlantConfig:
    """Validated node parameters of the plant (see :data:`PLANT_PARAMS` for units and ranges)."""

    watchdog_timeout_s: float = PLANT_DEFAULTS['watchdog_timeout_s']
    camera_latency_s: float = PLANT_DEFAULTS['camera_latency_s']
    diagnostics_period_s: float = PLANT_DEFAULTS['diagnostics_period_s']
    ground_truth_period_s: float = PLANT_DEFAULTS['ground_truth_period_s']
    max_catchup_s: float = PLANT_DEFAULTS['max_catchup_s']
    busy_wait_s: float = PLANT_DEFAULTS['busy_wait_s']
    reject_warn_throttle_s: float = PLANT_DEFAULTS['reject_warn_throttle_s']
    realtime_priority: int = PLANT_DEFAULTS['realtime_priority']
    middleware_priority: int = PLANT_DEFAULTS['middleware_priority']
    cpu_affinity: int = PLANT_DEFAULTS['cpu_affinity']
    brake_until_first_command: bool = PLANT_DEFAULTS['brake_until_first_command']
    lockstep: bool = PLANT_DEFAULTS['lockstep']
    lockstep_timeout_s: float = PLANT_DEFAULTS['lockstep_timeout_s']
    lockstep_on_timeout: str = PLANT_DEFAULTS['lockstep_on_timeout']
    lockstep_resend_s: float = PLANT_DEFAULTS['lockstep_resend_s']
    lockstep_start_subscribers: int = PLANT_DEFAULTS['lockstep_start_subscribers']
    stop_after_s: float = PLANT_DEFAULTS['stop_after_s']

    def __post_init__(self):
        self.validate()

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> 'PlantConfig':
        """From flat parameters; missing ones take :data:`PLANT_DEFAULTS`, others are ignored.

        Raises
        ------
        ParameterError
            Naming the first parameter out of its range.
        """
        names = {s.name for s in PLANT_PARAMS}
        merged = dict(PLANT_DEFAULTS)
        merged.update({k: v for k, v in params.items() if k in names})
        return cls(**validate_params(PLANT_PARAMS, merged))

    def to_params(self) -> dict[str, Any]:
        """The configuration as ``{parameter name: value}``."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def validate(self) -> None:
        """Check every field against its spec; raises :class:`ParameterError`."""
        for spec in PLANT_PARAMS:
            spec.validate(getattr(self, spec.name))
        check_loop_priorities(self.realtime_priority, self.middleware_priority)

    def last_tick(self, period_s: float) -> float:
        """The tick count after which ``stop_after_s`` ends a run of period ``period_s`` [s]
        (inf: never)."""
        return int(round(self.stop_after_s / period_s)) if self.stop_after_s > 0.0 else math.inf
