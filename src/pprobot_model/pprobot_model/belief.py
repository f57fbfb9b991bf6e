"""The controller's model of the rig (its belief), as against the rig itself (the truth).

The rig section (``/**`` of ``config/rig.yaml``) is the truth the plant simulates.  The controller
reads the same names through its own merged parameters, so by default it believes the rig; a
value in its own section (``/**/controller``) overrides ``/**`` for it alone (rcl ranks a node's
own section above ``/**``): that difference is a calibration error.  What the controller uses:

- for the visual PID (eq. 44): the proximal link lengths (S, eq. 11, from the absolute angles)
  and the camera rotation beta (Y = R(beta)^T (Xi* - Xi), and the saturation axes);
- for the joint PID (:mod:`pprobot_model.joint_law`) also the camera scale ``eta*h``, the
  offset ``O`` and the image centre (pixel -> metres, inverse of eq. 30) and the inverse
  kinematics (base joint positions, proximal and distal link lengths, working mode).

The rig describes every link by one length L and the base by the side d of an equilateral
triangle; a belief can be wrong about one link or one joint, so it adds per-leg corrections in
the controller's section, zero by default (:data:`BELIEF_OWN_PARAMS`):
``belief.proximal_length_offset_m``, ``belief.distal_length_offset_m`` (added to L, [m]) and
``belief.base_offset_m`` (displacements of A_1, A_2, A_3 from the triangle, [m]).

:func:`belief_rig` builds a whole :class:`~pprobot_model.rig.Rig` from a node's flat
parameters (for Proposition 2, which needs masses the law never uses).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from .kinematics import WorkspaceError
from .params import ParameterError, ParamSpec
from .rig import RIG_PARAMS, Rig

__all__ = ['BELIEF_RIG_NAMES', 'BELIEF_RIG_PARAMS', 'BELIEF_OWN_PARAMS', 'BELIEF_DEFAULTS',
           'Belief', 'belief_rig', 'base_triangle']

BELIEF_RIG_NAMES = ('geometry.base_side_m', 'geometry.link_length_m', 'geometry.working_mode',
                    'camera.scale_px_per_m', 'camera.optical_axis_m', 'camera.image_centre_px',
                    'camera.rotation_rad')
"""The rig names the controller believes (read from its merged parameters, ``/**`` by default)."""

_RIG_SPECS = {s.name: s for s in RIG_PARAMS}
BELIEF_RIG_PARAMS: tuple[ParamSpec, ...] = tuple(_RIG_SPECS[n] for n in BELIEF_RIG_NAMES)
"""Their specs: those of :data:`~pprobot_model.rig.RIG_PARAMS`, so a bad value is refused alike."""

_P = ParamSpec
BELIEF_OWN_PARAMS: tuple[ParamSpec, ...] = (
    _P('belief.proximal_length_offset_m', 'float[]',
       'believed length of link a_i minus geometry.link_length_m, per leg [m]', -0.05, 0.05, length=3),
    _P('belief.distal_length_offset_m', 'float[]',
       'believed length of link b_i minus geometry.link_length_m, per leg [m]', -0.05, 0.05, length=3),
    _P('belief.base_offset_m', 'float[]',
       'believed displacement (dx1, dy1, dx2, dy2, dx3, dy3) of A_1..A_3 from the base triangle [m]',
       -0.05, 0.05, length=6),
)
"""Per-leg corrections only the controller's section has (its belief of one link or one joint)."""

BELIEF_DEFAULTS: dict[str, Any] = {'belief.proximal_length_offset_m': (0.0, 0.0, 0.0),
                                   'belief.distal_length_offset_m': (0.0, 0.0, 0.0),
                                   'belief.base_offset_m': (0.0,) * 6}
"""Defaults of :data:`BELIEF_OWN_PARAMS`: the belief is the rig section."""


def base_triangle(side_m: float) -> tuple[tuple[float, float], ...]:
    """A_1, A_2, A_3 [m] on the equilateral triangle of side ``side_m`` (as :class:`Rig` forms them)."""
    circumradius = side_m / math.sqrt(3.0)
    angles = np.radians([90.0, 210.0, 330.0])
    base = np.stack([circumradius * np.cos(angles), circumradius * np.sin(angles)], axis=1)
    return tuple((float(bx), float(by)) for bx, by in base)


@dataclass(frozen=True)
class Belief:
    """What the controller believes of the rig's geometry and camera (SI units, radians, pixels).

    Attributes
    ----------
    proximal_m, distal_m : tuple of 3 float
        Believed lengths of links a_i and b_i [m].
    base_m : tuple of 3 (x, y)
        Believed active joint positions A_i [m].
    mode : tuple of 3 int
        Working mode (branch signs of eq. 8) [-].
    scale_px_per_m : float
        Believed ``eta*h`` [px/m].
    optical_axis_m, image_centre_px : tuple of 2 float
        Believed ``O`` [m] and image centre ``C_i`` [px].
    rotation_rad : float
        Believed camera rotation beta [rad].
    """

    proximal_m: tuple
    distal_m: tuple
    base_m: tuple
    mode: tuple
    scale_px_per_m: float
    optical_axis_m: tuple
    image_centre_px: tuple
    rotation_rad: float

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> 'Belief':
        """From validated flat values of :data:`BELIEF_RIG_NAMES` and :data:`BELIEF_OWN_PARAMS`.

        Raises
        ------
        ParameterError
            When a believed link length is not positive (naming the offset parameter).
        """
        L = values['geometry.link_length_m']
        prox = tuple(L + o for o in values['belief.proximal_length_offset_m'])
        dist = tuple(L + o for o in values['belief.distal_length_offset_m'])
        for name, lengths in (('belief.proximal_length_offset_m', prox), ('belief.distal_length_offset_m', dist)):
            if min(lengths) <= 0.0:
                raise ParameterError(name, f'believed link lengths {lengths} m must be > 0')
        off = values['belief.base_offset_m']
        base = tuple((a[0] + off[2 * i], a[1] + off[2 * i + 1])
                     for i, a in enumerate(base_triangle(values['geometry.base_side_m'])))
        return cls(prox, dist, base, tuple(values['geometry.working_mode']),
                   float(values['camera.scale_px_per_m']), tuple(values['camera.optical_axis_m']),
                   tuple(values['camera.image_centre_px']), float(values['camera.rotation_rad']))

    def pixel_to_metres(self, Xi_px: Sequence[float]) -> tuple[float, float]:
        """Believed robot-frame position [m] of an image position [px]: the inverse of eq. 30."""
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        ex = Xi_px[0] - self.image_centre_px[0]
        ey = Xi_px[1] - self.image_centre_px[1]
        k = self.scale_px_per_m
        # R(beta)^T (Xi - C) / k + O
        return (c * ex + s * ey) / k + self.optical_axis_m[0], (-s * ex + c * ey) / k + self.optical_axis_m[1]

    def ik(self, X_m: Sequence[float]) -> tuple[float, float, float]:
        """Believed active joint angles (3,) [rad] that put the end effector at ``X_m`` [m].

        Per leg the elbow P_i is where the circles |P - A_i| = a_i and |X - P| = b_i meet, on
        the side of the working mode (eq. 8; with a_i = b_i = L it is :func:`~pprobot_model.kinematics.ik`).

        Raises
        ------
        WorkspaceError
            When a believed leg cannot reach ``X_m``.
        """
        x, y = float(X_m[0]), float(X_m[1])
        out = []
        for i in range(3):
            ax, ay = self.base_m[i]
            a, b = self.proximal_m[i], self.distal_m[i]
            dx, dy = x - ax, y - ay
            d2 = dx * dx + dy * dy
            dist = math.sqrt(d2)
            along = (a * a - b * b + d2) / (2.0 * dist) if dist > 0.0 else math.nan
            h2 = a * a - along * along
            if not (dist > 0.0 and h2 > 0.0):
                raise WorkspaceError(f'X = ({x:.6g}, {y:.6g}) m is outside the believed workspace: leg {i + 1} '
                                     f'(a = {a:g} m, b = {b:g} m) cannot reach it')
            s = self.mode[i] * math.sqrt(h2) / dist
            r = along / dist
            px, py = r * dx - s * dy, r * dy + s * dx        # P - A = r D + s perp(D)
            out.append(math.atan2(py, px))
        return tuple(out)

    def joint_setpoint(self, Xi_ref_px: Sequence[float]) -> tuple[float, float, float]:
        """The joint PID's set-point: desired pixel -> believed metres -> believed IK (3,) [rad].

        Raises WorkspaceError when a believed leg cannot reach the believed point.
        """
        return self.ik(self.pixel_to_metres(Xi_ref_px))


def belief_rig(params: Mapping[str, Any]) -> Rig:
    """The whole rig a node believes, from its flat parameters (every :data:`~pprobot_model.rig.RIG_PARAMS` name).

    Used where a :class:`Rig` is needed on the controller's side (Proposition 2 needs masses and
    inertias the law never uses).  The per-leg corrections of :data:`BELIEF_OWN_PARAMS` have no
    place in a Rig (one L, one d) and are left out.

    Raises
    ------
    ParameterError
        Naming a missing or bad rig parameter.
    """
    return Rig.from_params({s.name: params[s.name] for s in RIG_PARAMS if s.name in params})
