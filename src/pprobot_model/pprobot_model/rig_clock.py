"""The plant side of the closed loop: the rig's schedule and stepping logic, without ROS.

One piece of code for the three drivers of the plant: the offline experiment
(:func:`pprobot_model.experiment.run_experiment` steps it in a loop), the lockstep plant node
(it steps when the controller's torque for the tick has arrived) and the real-time plant node
(it steps on wall-clock deadlines, :class:`pprobot_interfaces.realtime.pacers.Pacer`).

The rig runs on one master clock of period ``T = timing.control_period_s`` (0.5 ms).  Tick ``k``
covers ``[k T, (k + 1) T)``; at its start

1. the exposure due at the tick is captured (:meth:`RigClock.begin_tick`);
2. the sensors are sampled on the state at ``t_k = k T``: the incremental encoders every tick,
   the absolute encoders every ``timing.absolute_period_s``, the camera exposes
   every ``timing.vision_period_s`` (ticks ``k`` multiple of the period in ticks, ``k = 0``
   included, as in :func:`pprobot_model.experiment.run_experiment`);
3. the commands received for the tick are fed (:meth:`RigClock.feed`: in real time those that
   arrived since the previous tick, in lockstep the one computed from this tick's samples), the
   torque watchdog decides the torque held during the tick, the plant is stepped to
   ``t_{k+1}`` with it (zero-order hold) and a frame exposed earlier is rendered
   (:meth:`RigClock.end_tick`);
4. frames whose camera latency has elapsed are released (:meth:`RigClock.pop_released`), and at
   the ticks the schedule flags ``TRUTH`` (every ``ground_truth_period_s``) the state at
   ``t_{k+1}`` is the ground truth, stamped ``(k + 1) T``.

A :class:`RigClock` driven tick by tick with a torque sequence therefore follows exactly the
trajectory of a bare :class:`~pprobot_model.plant.Plant` stepped with the same torques (the
nodes add only the transport and the pacing).

The image of an exposure is the marker at the exposure's true image position, rendered one tick
after the exposure (or at the exposure tick for a latency under one tick) so that the
render never shares a tick with the absolute encoders, whose ticks are exposure ticks.
"""
from __future__ import annotations


import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .camera import MarkerRenderer
from .plant import Plant, StepInfo
from .plant_config import PlantConfig
from .rig import Rig
from .schedule import EXPOSURE, Schedule

__all__ = ['Watchdog', 'WAITING', 'ACTIVE', 'TRIPPED', 'Frame', 'FrameSlot', 'RigClock']

WAITING = 'waiting'   #: no valid command received yet: zero torque
ACTIVE = 'active'     #: the last valid command is held
TRIPPED = 'tripped'   #: the watchdog fired: zero torque until the next valid command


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
        if self.render:
            for frame in self._pending:
                if not frame.rendered and frame.render_tick <= k:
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
