"""The simulated rig, stepped tick by tick (ROS-free): dynamics, drives, encoders, camera.

:class:`Plant` is what both the offline experiment and the real-time ``plant_node`` step, so
the node's trajectory equals the experiment's for the same torque sequence.  Each
:meth:`Plant.step` holds the torque for one control period (zero-order hold), saturates it at the
actuator limits and integrates the dynamics with ``timing.substeps_per_tick`` RK4 steps.

Mechanical stops: when a step would take a leg past ``limits.min_abs_sin_alpha`` (towards a
singularity or the workspace boundary), or the integration fails, the end effector is held where
it was with zero velocity (an inelastic stop) and the step reports it; the state never becomes
NaN.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .camera import camera_terms, project_xy
from .dynamics import Dynamics
from .kinematics import WorkspaceError
from .rig import Rig

__all__ = ['Plant', 'StepInfo', 'quantise']


def quantise(value: float, counts_per_rev: int) -> float:
    """Angle [rad] as an encoder with ``counts_per_rev`` counts reports it (nearest count)."""
    q = 2.0 * math.pi / counts_per_rev
    return q * round(value / q)


def _wrap(a: float) -> float:
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


@dataclass(slots=True)
class StepInfo:
    """What happened during one tick."""

    tau_applied: tuple      # torques after saturation [N m]
    saturated: bool         # some torque was clipped
    at_stop: bool           # the end effector hit a mechanical stop this tick


class Plant:
    """State ``(x, y, vx, vy)`` [m, m/s] of the rig and its sensors.

    Parameters
    ----------
    rig : Rig
    X0 : (2,) m, optional
        Initial end-effector position (default ``initial.end_effector_m``), at rest.
    """

    def __init__(self, rig: Rig, X0: Sequence[float] | None = None):
        self.rig = rig
        self.dynamics = Dynamics(rig)
        self.dt_s = rig['timing.control_period_s']
        self.substeps = rig['timing.substeps_per_tick']
        self.min_sin = rig['limits.min_abs_sin_alpha']
        self.inc_counts = rig['encoders.incremental_counts_per_rev']
        self.abs_counts = rig['encoders.absolute_counts_per_rev']
        self._inc_quantum = 2.0 * math.pi / self.inc_counts
        self._kernel = self.dynamics._kernel
        self._C = self.dynamics.constants
        self._tick = self._kernel.plant_tick
        self._camera = camera_terms(rig)
        self._X0 = tuple(rig['initial.end_effector_m'] if X0 is None else (float(X0[0]), float(X0[1])))
        self.reset()

    def reset(self, X0: Sequence[float] | None = None) -> None:
        """Back to rest at ``X0`` (or the initial position), time 0, counters zeroed."""
        if X0 is not None:
            self._X0 = (float(X0[0]), float(X0[1]))
        g = self._geometry(*self._X0)
        if g is None:
            raise WorkspaceError(f'initial position X = {self._X0} m is outside the allowed workspace')
        self.state = (self._X0[0], self._X0[1], 0.0, 0.0)
        self.ticks = 0
        self.stop_count = 0
        self.saturation_count = 0
        self._theta = (math.atan2(g[1], g[0]), math.atan2(g[3], g[2]), math.atan2(g[5], g[4]))
        self._S = np.array(self.state + self._theta + tuple(g), dtype=float)

    @property
    def _g(self) -> tuple:
        """The kernel's geometry (12 floats, :func:`pprobot_model.kernel.geometry`) at the state."""
        return tuple(self._S[7:19].tolist())

    @property
    def t_s(self) -> float:
        """Simulated time [s] (ticks x control period)."""
        return self.ticks * self.dt_s

    def _geometry(self, x: float, y: float):
        """Leg geometry at (x, y) as :func:`pprobot_model.kernel.geometry` orders it, or None past
        a mechanical stop."""
        status, g = self._kernel.geometry(self._C, float(x), float(y))
        lim = self.min_sin
        if status or abs(g[6]) < lim or abs(g[7]) < lim or abs(g[8]) < lim:
            return None
        return g

    def step(self, tau: Sequence[float]) -> StepInfo:
        """Advance one control period with ``tau`` (3,) [N m] held; returns a :class:`StepInfo`.

        The torque is saturated (:meth:`Dynamics.saturate`), then the compiled
        :func:`pprobot_model.kernel.plant_runs` integrates, applies the mechanical stop and
        unwraps the active angles (continuous, as an incremental encoder counts them).
        """
        tau_s = self.dynamics.saturate(tau)
        saturated = tau_s != tuple(tau)
        if saturated:
            self.saturation_count += 1
        at_stop, x, y, vx, vy, t0, t1, t2 = self._tick(self._C, self._S, tau_s[0], tau_s[1], tau_s[2])
        if at_stop:
            self.stop_count += 1
        self.state = (x, y, vx, vy)
        self._theta = (t0, t1, t2)
        self.ticks += 1
        return StepInfo(tau_s, saturated, at_stop)

    def hold(self) -> StepInfo:
        """Advance one control period with the end effector held at rest (brakes engaged)."""
        self.state = (self.state[0], self.state[1], 0.0, 0.0)
        self._S[2] = self._S[3] = 0.0
        self.ticks += 1
        return StepInfo((0.0, 0.0, 0.0), False, False)

    # --- sensors -------------------------------------------------------------------------------
    def theta(self) -> tuple[float, float, float]:
        """True active joint angles, continuous across turns [rad]."""
        return self._theta

    def alpha(self) -> tuple[float, float, float]:
        """True passive joint angles, wrapped to (-pi, pi] [rad]."""
        sa1, sa2, sa3, ca1, ca2, ca3 = self._S[13:19].tolist()
        return math.atan2(sa1, ca1), math.atan2(sa2, ca2), math.atan2(sa3, ca3)

    def incremental_encoders(self) -> tuple[float, float, float]:
        """Active joint angles as the incremental encoders report them (quantised) [rad]."""
        q = self._inc_quantum
        t1, t2, t3 = self._theta
        return q * round(t1 / q), q * round(t2 / q), q * round(t3 / q)

    def absolute_encoders(self) -> tuple[tuple, tuple]:
        """``(theta, alpha)`` from the absolute encoders: quantised, wrapped to (-pi, pi] [rad]."""
        n = self.abs_counts
        return (tuple(_wrap(quantise(t, n)) for t in self._theta),
                tuple(_wrap(quantise(a, n)) for a in self.alpha()))

    def ground_truth(self) -> tuple[float, float]:
        """True end-effector position [m] (evaluation only)."""
        return self.state[0], self.state[1]

    def image_px(self) -> tuple[float, float]:
        """True image position of the marker (column, row) [px], eq. 30 (:func:`project_xy`)."""
        return project_xy(self._camera, self.state[0], self.state[1])
