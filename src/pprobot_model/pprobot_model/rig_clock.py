"""The plant side of the closed loop: the rig's schedule and stepping logic, without ROS.

One piece of code for the three drivers of the plant: the offline experiment
(:func:`pprobot_model.experiment.run_experiment` steps it in a loop), the lockstep plant node
(it steps when the controller's torque for the tick has arrived) and the real-time plant node
(it steps on wall-clock deadlines, :class:`pprobot_interfaces.realtime.pacers.Pacer`).

The rig runs on one master clock of period ``T = timing.control_period_s`` (0.5 ms).  Tick ``k``
covers ``[k T, (k + 1) T)``; at its start

1. the exposure due at the tick is captured (:meth:`RigClock.begin_tick`);
2. the sensors are sampled on the state at ``t_k = k T``: the incremental encoders and the ground
   truth every tick, the absolute encoders every ``timing.absolute_period_s``, the camera exposes
   every ``timing.vision_period_s`` (ticks ``k`` multiple of the period in ticks, ``k = 0``
   included, as in :func:`pprobot_model.experiment.run_experiment`);
3. the commands received for the tick are fed (:meth:`RigClock.feed`: in real time those that
   arrived since the previous tick, in lockstep the one computed from this tick's samples), the
   torque watchdog decides the torque held during the tick, the plant is stepped to
   ``t_{k+1}`` with it (zero-order hold) and a frame exposed earlier is rendered
   (:meth:`RigClock.end_tick`);
4. frames whose camera latency has elapsed are released (:meth:`RigClock.pop_released`).

A :class:`RigClock` driven tick by tick with a torque sequence therefore follows exactly the
trajectory of a bare :class:`~pprobot_model.plant.Plant` stepped with the same torques (the
nodes add only the transport and the pacing).

The image of an exposure is the marker at the exposure's true image position, rendered one tick
after the exposure (or at the exposure tick for a latency under one tick) so that the
render never shares a tick with the absolute encoders, whose ticks are exposure ticks.
"""
from __future__ import annotations

import math

import time
from collections import deque
from dataclasses import dataclass, fields
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .camera import MarkerRenderer
from .params import ParameterError, ParamSpec, validate_params
from .plant import Plant, StepInfo
from .rig import Rig

__all__ = ['PLANT_PARAMS', 'PLANT_DEFAULTS', 'PlantConfig', 'Schedule', 'Watchdog', 'WAITING',
           'ACTIVE', 'TRIPPED', 'Frame', 'FrameSlot', 'RigClock', 'ABSOLUTE', 'EXPOSURE',
           'RENDER', 'RELEASE', 'DIAGNOSTICS', 'DELIVERY', 'LOCKSTEP_ON_TIMEOUT']

_P = ParamSpec
PLANT_PARAMS: tuple[ParamSpec, ...] = (
    _P('watchdog_timeout_s', 'float',
       'no valid motor_torques for longer than this zeroes the torque until the next valid one [s]',
       0.0, 10.0, True),
    _P('camera_latency_s', 'float',
       'delay from an exposure (the image stamp) to the image being published, rounded to ticks [s]',
       0.0, 1.0),
    _P('diagnostics_period_s', 'float', 'period of the /diagnostics status [s]', 0.1, 60.0),
    _P('max_catchup_s', 'float',
       'largest lateness made up by running the missed ticks back to back, all published; '
       'beyond it the missed ticks are stepped without publishing [s]', 0.0, 10.0),
    _P('busy_wait_s', 'float',
       'last part of the wait for each tick deadline spent spinning instead of sleeping [s]',
       0.0, 0.001),
    _P('reject_warn_throttle_s', 'float',
       'smallest interval between two warnings about rejected motor_torques of one reason [s]',
       0.0, 3600.0),
    _P('realtime_priority', 'int',
       'SCHED_FIFO priority of the loop thread, 0 = normal scheduling (needs CAP_SYS_NICE) [-]',
       0, 99),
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
    'max_catchup_s': 0.02,
    'busy_wait_s': 0.0,
    'reject_warn_throttle_s': 5.0,
    # as ros2_control's controller_manager does: try SCHED_FIFO 50, warn when it is refused
    'realtime_priority': 50,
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
ABSOLUTE = 1      #: the absolute encoders are sampled this tick
EXPOSURE = 2      #: the camera exposes this tick
RENDER = 4        #: a frame is rendered at the end of this tick
RELEASE = 8       #: a frame is released at the end of this tick
DIAGNOSTICS = 16  #: a diagnostics period starts this tick
DELIVERY = 32     #: the measurement of an earlier exposure reaches the controller this tick

LOCKSTEP_ON_TIMEOUT = ('zero_torque', 'stop')

WAITING = 'waiting'   #: no valid command received yet: zero torque
ACTIVE = 'active'     #: the last valid command is held
TRIPPED = 'tripped'   #: the watchdog fired: zero torque until the next valid command


@dataclass(frozen=True)
class PlantConfig:
    """Validated node parameters of the plant (see :data:`PLANT_PARAMS` for units and ranges)."""

    watchdog_timeout_s: float = PLANT_DEFAULTS['watchdog_timeout_s']
    camera_latency_s: float = PLANT_DEFAULTS['camera_latency_s']
    diagnostics_period_s: float = PLANT_DEFAULTS['diagnostics_period_s']
    max_catchup_s: float = PLANT_DEFAULTS['max_catchup_s']
    busy_wait_s: float = PLANT_DEFAULTS['busy_wait_s']
    reject_warn_throttle_s: float = PLANT_DEFAULTS['reject_warn_throttle_s']
    realtime_priority: int = PLANT_DEFAULTS['realtime_priority']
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

    def last_tick(self, period_s: float) -> float:
        """The tick count after which ``stop_after_s`` ends a run of period ``period_s`` [s]
        (inf: never)."""
        return _ticks(self.stop_after_s, period_s) if self.stop_after_s > 0.0 else math.inf


def _ticks(duration_s: float, period_s: float) -> int:
    return int(round(duration_s / period_s))


@dataclass(frozen=True)
class Schedule:
    """Which event happens on which tick, in whole ticks of the master clock.

    Attributes
    ----------
    period_s, period_ns : float, int
        Master clock period ``T`` [s], [ns].
    vision_every, absolute_every, diagnostics_every : int
        Periods of the exposures, the absolute encoders and the diagnostics [ticks]
        (each at least 1, rounded as the offline experiment rounds them).
    latency_ticks : int
        Exposure to release of an image [ticks] (``camera_latency_s`` rounded).
    render_delay_ticks : int
        Exposure to render [ticks]: 1, or 0 when the latency is under one tick.
    watchdog_ticks : float
        The watchdog fires when the last valid command is older than this [ticks].
    delivery_ticks : int
        Exposure to the measurement reaching the controller [ticks] (``timing.vision_delay_s``
        rounded): the controller uses the pixel of the exposure at tick ``k`` from tick
        ``k + delivery_ticks`` on (:data:`DELIVERY`).
    """

    period_s: float
    period_ns: int
    vision_every: int
    absolute_every: int
    diagnostics_every: int
    latency_ticks: int
    render_delay_ticks: int
    watchdog_ticks: float
    delivery_ticks: int = 0

    @classmethod
    def from_rig(cls, rig: Rig, config: PlantConfig | None = None) -> 'Schedule':
        """The schedule of ``rig``'s timing parameters and the plant's ``config``."""
        return cls.from_timing(rig['timing.control_period_s'], rig['timing.vision_period_s'],
                               rig['timing.absolute_period_s'], rig['timing.vision_delay_s'],
                               config)

    @classmethod
    def from_timing(cls, control_period_s: float, vision_period_s: float,
                    absolute_period_s: float, vision_delay_s: float,
                    config: PlantConfig | None = None) -> 'Schedule':
        """The schedule of the rig's four timing parameters [s] (the controller knows only these)
        and the plant's ``config`` (default :class:`PlantConfig`)."""
        config = config or PlantConfig()
        T = control_period_s
        latency = _ticks(config.camera_latency_s, T)
        return cls(
            period_s=T, period_ns=int(round(T * 1e9)),
            vision_every=max(1, _ticks(vision_period_s, T)),
            absolute_every=max(1, _ticks(absolute_period_s, T)),
            diagnostics_every=max(1, _ticks(config.diagnostics_period_s, T)),
            latency_ticks=latency, render_delay_ticks=min(1, latency),
            watchdog_ticks=round(config.watchdog_timeout_s / T, 6),
            delivery_ticks=_ticks(vision_delay_s, T))

    def check_lockstep(self) -> None:
        """Raise :class:`ParameterError` when an image would be published after the controller
        needs its pixel (lockstep cannot then hold the rig's timing)."""
        if self.latency_ticks > self.delivery_ticks:
            raise ParameterError('camera_latency_s', f'{self.latency_ticks} ticks is more than '
                                 f'timing.vision_delay_s ({self.delivery_ticks} ticks): the image '
                                 'would reach the tracker after its pixel is due')

    def events(self, k: int) -> int:
        """Event flags (:data:`ABSOLUTE`, :data:`EXPOSURE`, ...) of tick ``k`` >= 0."""
        flags = 0
        if k % self.absolute_every == 0:
            flags |= ABSOLUTE
        phase = k % self.vision_every
        if phase == 0:
            flags |= EXPOSURE
        if k >= self.render_delay_ticks and (k - self.render_delay_ticks) % self.vision_every == 0:
            flags |= RENDER
        if k >= self.latency_ticks and (k - self.latency_ticks) % self.vision_every == 0:
            flags |= RELEASE
        if k % self.diagnostics_every == 0:
            flags |= DIAGNOSTICS
        if k >= self.delivery_ticks and (k - self.delivery_ticks) % self.vision_every == 0:
            flags |= DELIVERY
        return flags

    def is_quiet(self, k: int) -> bool:
        """True when tick ``k`` samples no absolute encoder and exposes, renders or releases no
        frame: where the node does its slow housekeeping (diagnostics), one chunk per tick."""
        return self.events(k) & (ABSOLUTE | EXPOSURE | RENDER | RELEASE) == 0

    def has_quiet_ticks(self) -> bool:
        """False when every tick has a sensor event (e.g. a camera every tick): the housekeeping
        then runs on any tick."""
        return any(self.is_quiet(k) for k in range(min(self.vision_every * self.absolute_every,
                                                       100_000)))

    def slots_needed(self) -> int:
        """Largest number of frames exposed but not yet released, plus one."""
        return self.latency_ticks // self.vision_every + 2


class Watchdog:
    """Torque watchdog: zero torque when no valid command arrived for ``timeout_ticks``.

    States: :data:`WAITING` (no command yet), :data:`ACTIVE`, :data:`TRIPPED` (fired; the next
    valid command makes it active again, as a drive's amplifier enable would).

    Parameters
    ----------
    timeout_ticks : float
        Largest age of the last valid command [ticks] with which it is still applied.
    """

    def __init__(self, timeout_ticks: float):
        self.timeout_ticks = timeout_ticks
        self.reset()

    def reset(self) -> None:
        """Back to :data:`WAITING`, no trips."""
        self.state = WAITING
        self.last_feed_tick = None
        self.trips = 0

    def feed(self, k: int) -> None:
        """A valid command arrived before tick ``k`` started."""
        self.last_feed_tick = k
        self.state = ACTIVE

    def update(self, k: int) -> bool:
        """Advance to tick ``k``; True when the last valid command may be applied in it."""
        if self.state == ACTIVE:
            if k - self.last_feed_tick > self.timeout_ticks:
                self.state = TRIPPED
                self.trips += 1
                return False
            return True
        return False

    def age_ticks(self, k: int) -> int | None:
        """Age of the last valid command at tick ``k`` [ticks], None before the first one."""
        return None if self.last_feed_tick is None else k - self.last_feed_tick


class FrameSlot:
    """A buffer a frame is rendered into: ``pixels``, (height, width) uint8.

    The node subclasses it (or sets attributes) to keep the image message that owns the memory.
    """

    def __init__(self, pixels: np.ndarray):
        self.pixels = pixels


@dataclass
class Frame:
    """One camera exposure on its way out.

    Attributes
    ----------
    exposure_tick, render_tick, release_tick : int
        Ticks of the exposure (the image stamp), of the render and of the release.
    Xi_px : (2,) px
        True image position of the marker at the exposure, (column, row).
    slot : FrameSlot
        Where it is (or will be) rendered.
    rendered : bool
    """

    exposure_tick: int
    render_tick: int
    release_tick: int
    Xi_px: tuple
    slot: FrameSlot
    rendered: bool = False


class RigClock:
    """The rig stepped tick by tick: plant, torque hold and watchdog, sensor schedule, camera.

    Parameters
    ----------
    rig : Rig
    config : PlantConfig, optional
    new_slot : callable() -> FrameSlot, optional
        Makes a frame buffer when every existing one is in flight (default: a plain array).
    render : bool
        Render the exposed frames (False: a frame carries only its true image position
        ``Xi_px``, for a driver that measures it by projection).

    Attributes
    ----------
    plant : Plant
        The dynamics and sensors; read the sensors between :meth:`begin_tick` and
        :meth:`end_tick` to get the samples of tick :attr:`k`.
    k : int
        The current tick (simulated time ``k T`` at its start).
    tau : (3,) N m
        Torque held during the last tick stepped (from :meth:`end_tick`), before saturation.
    tau_command : (3,) N m
        Last valid command (what the watchdog holds while active).
    events : int
        Event flags of the current tick (from :meth:`begin_tick`).
    last_step : StepInfo or None
    step_time_s, render_time_s : float
        Compute time of the last plant step and of the last render [s].
    """

    ZERO = (0.0, 0.0, 0.0)

    def __init__(self, rig: Rig, config: PlantConfig | None = None,
                 new_slot: Callable[[], FrameSlot] | None = None, render: bool = True):
        self.rig = rig
        self.render = render
        self.config = config or PlantConfig()
        self.schedule = Schedule.from_rig(rig, self.config)
        self.plant = Plant(rig)
        # no renderer (and no noise bank to draw) for a driver that does not render
        self.renderer = MarkerRenderer(rig) if render else None
        self.watchdog = Watchdog(self.schedule.watchdog_ticks)
        h, w = rig['camera.height_px'], rig['camera.width_px']
        self._new_slot = new_slot or (lambda: FrameSlot(np.zeros((h, w), dtype=np.uint8)))
        self._free: list[FrameSlot] = [self._new_slot() for _ in range(self.schedule.slots_needed())]
        self._pending: deque[Frame] = deque()
        self.reset()

    def reset(self) -> None:
        """Back to tick 0: plant at rest at its initial position, watchdog waiting, no frame."""
        self.plant.reset()
        if self.renderer is not None:
            self.renderer.reset()
        self.watchdog.reset()
        self.k = 0
        self.tau = self.ZERO
        self.tau_command = self.ZERO
        self.last_step: StepInfo | None = None
        self.step_time_s = 0.0
        self.render_time_s = 0.0
        self.frames_exposed = 0
        self.frames_skipped = 0
        self.skipped_ticks = 0
        self.events = 0
        while self._pending:
            self._free.append(self._pending.popleft().slot)

    def configure(self, config: PlantConfig) -> None:
        """Apply new node parameters between two ticks.

        Frames already exposed keep their release tick; the watchdog keeps its state and uses
        the new timeout from the next tick on.
        """
        self.config = config
        self.schedule = Schedule.from_rig(self.rig, config)
        self.watchdog.timeout_ticks = self.schedule.watchdog_ticks

    @property
    def t_s(self) -> float:
        """Simulated time at the start of the current tick [s]."""
        return self.k * self.schedule.period_s

    @property
    def braked(self) -> bool:
        """True while the power-on brake holds the end effector (no valid command yet)."""
        return self.config.brake_until_first_command and self.watchdog.state == WAITING

    def feed(self, tau: Sequence[float]) -> None:
        """A valid command ``tau`` (3,) [N m], finite, to hold from the current tick on.

        Fed before :meth:`end_tick` of tick :attr:`k`: in real time the commands that arrived
        since the previous tick, in lockstep (and offline) the one computed from tick ``k``'s
        samples.  Validation by name, length and finiteness is the caller's (the node's
        conversions).
        """
        self.tau_command = (float(tau[0]), float(tau[1]), float(tau[2]))
        self.watchdog.feed(self.k)

    def begin_tick(self) -> int:
        """Start tick :attr:`k`: capture an exposure if one is due; return the event flags."""
        k = self.k
        flags = self.schedule.events(k)
        if flags & EXPOSURE:
            self._expose(k)
        self.events = flags
        return flags

    def _expose(self, k: int) -> None:
        s = self.schedule
        slot = self._free.pop() if self._free else self._new_slot()
        self._pending.append(Frame(k, k + s.render_delay_ticks, k + s.latency_ticks,
                                   self.plant.image_px(), slot))
        self.frames_exposed += 1

    def end_tick(self, zero_torque: bool = False) -> StepInfo:
        """Step the plant through tick :attr:`k`, render a due frame, ``k += 1``.

        The torque held during the tick is the last valid command while the watchdog is
        active, zero otherwise (or with ``zero_torque``: the lockstep plant's safe behaviour
        when its peer does not answer).
        """
        k = self.k
        self.tau = self.tau_command if self.watchdog.update(k) and not zero_torque else self.ZERO
        t0 = time.perf_counter()
        info = self.plant.hold() if self.braked else self.plant.step(self.tau)
        t1 = time.perf_counter()
        self.step_time_s = t1 - t0
        self.last_step = info
        for frame in self._pending:
            if self.render and not frame.rendered and frame.render_tick <= k:
                self.renderer.render(frame.Xi_px, out=frame.slot.pixels)
                frame.rendered = True
                self.render_time_s = time.perf_counter() - t1
        self.k = k + 1
        return info

    def skip_tick(self) -> StepInfo:
        """Run tick :attr:`k` without sensors: watchdog, torque hold and plant step only.

        Used to fast-forward after a stall longer than ``max_catchup_s``: the plant keeps
        moving with wall time as the real rig would; its exposures are not taken.
        """
        k = self.k
        self.tau = self.tau_command if self.watchdog.update(k) else self.ZERO
        if self.schedule.events(k) & EXPOSURE:
            self.frames_skipped += 1
        t0 = time.perf_counter()
        info = self.plant.hold() if self.braked else self.plant.step(self.tau)
        self.step_time_s = time.perf_counter() - t0
        self.last_step = info
        self.skipped_ticks += 1
        self.k = k + 1
        return info

    def pop_released(self) -> Frame | None:
        """The oldest frame due for release by the end of the last tick, or None.

        Give its slot back with :meth:`recycle` once it has been published.  A frame not yet
        rendered (it was due during skipped ticks) is rendered now.
        """
        if not self._pending or self._pending[0].release_tick >= self.k:
            return None
        frame = self._pending.popleft()
        if self.render and not frame.rendered:
            self.renderer.render(frame.Xi_px, out=frame.slot.pixels)
            frame.rendered = True
        return frame

    def recycle(self, frame: Frame) -> None:
        """Return a released frame's buffer for a later exposure."""
        self._free.append(frame.slot)

    @property
    def frames_pending(self) -> int:
        """Frames exposed and not yet released."""
        return len(self._pending)
