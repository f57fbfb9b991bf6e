"""The drawing of the 3-RRR mechanism and its camera: every point a picture of the rig needs.

ROS-free (numpy only).  :func:`mechanism_drawing` turns joint angles into the points of the
mechanism with the core's kinematics (eq. 4-10) and the camera model (eq. 30), in the robot
frame (metres, the plane of the robot at ``z = 0``, the camera above it):

- the base triangle ``A_1 A_2 A_3`` (the active joints);
- the proximal links ``A_i P_i`` (``P_i = A_i + L (cos theta_i, sin theta_i)``, the passive
  joints) and the distal links ``P_i E_i`` with ``E_i = P_i + L (cos psi_i, sin psi_i)``,
  ``psi_i = theta_i + alpha_i``: with the measured passive angles the three ``E_i`` meet at
  the end effector (eq. 10), so a drawing whose legs do not close shows an inconsistency;
- the end effector ``X = fk(theta)`` (eq. 4-6);
- the set-point and the tracked position, image positions [px] unprojected onto the plane
  (inverse of eq. 30);
- the camera's field of view (the image rectangle, pixel edges, unprojected), the image axes
  (column and row directions from the image's origin pixel) and the camera frame:
  ``x_c``/``y_c`` along the image's column/row directions, ``z_c`` the optical axis through
  ``O``, the origin ``camera_height_m`` before the plane along it (:func:`camera_frame`).  The rig knows only ``eta*h`` (eq. 30), not
  the height ``h``: ``camera_height_m`` places the camera in a drawing, nothing else.

:class:`MechanismDrawing` is used by ``robot_markers_node`` (MarkerArray) and by the reports'
``robot.png`` / ``robot.gif``, so both show the same geometry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import rotation, unproject
from .kinematics import fk, passive_angles
from .rig import Rig

__all__ = ['MechanismDrawing', 'mechanism_drawing', 'field_of_view', 'image_axes',
           'camera_frame', 'DEFAULT_CAMERA_HEIGHT_M']

DEFAULT_CAMERA_HEIGHT_M = 0.30
"""Height of the drawn camera above the robot plane [m] (drawing only: the rig has eta*h)."""


@dataclass(frozen=True)
class MechanismDrawing:
    """Points of the mechanism at one instant, robot frame [m].

    Attributes
    ----------
    theta, alpha : ndarray (3,)
        Active and passive joint angles [rad].
    base : ndarray (3, 2)
        Active joints ``A_i``.
    elbows : ndarray (3, 2)
        Passive joints ``P_i``.
    distal_ends : ndarray (3, 2)
        Ends ``E_i`` of the distal links (equal to ``end_effector`` when ``alpha`` is
        consistent with ``theta``).
    end_effector : ndarray (2,)
        ``X = fk(theta)``.
    set_point, tracked : ndarray (2,) or None
        Unprojected set-point and tracked image positions, when given.
    fov : ndarray (4, 2)
        Corners of the camera's field of view on the plane, in image order (0, 0), (W, 0),
        (W, H), (0, H) pixel edges.
    image_axes : ndarray (3, 2)
        Image origin, end of its column (x_i) axis, end of its row (y_i) axis on the plane.
    camera_origin : ndarray (3,)
        Camera frame origin (x, y, z) [m]; ``camera_origin + h z_c`` is ``(O, 0)``.
    camera_axes : ndarray (3, 3)
        Unit vectors x_c, y_c, z_c of the camera frame (rows), robot frame.
    """

    theta: np.ndarray
    alpha: np.ndarray
    base: np.ndarray
    elbows: np.ndarray
    distal_ends: np.ndarray
    end_effector: np.ndarray
    set_point: np.ndarray | None
    tracked: np.ndarray | None
    fov: np.ndarray
    image_axes: np.ndarray
    camera_origin: np.ndarray
    camera_axes: np.ndarray

    @property
    def closure_error_m(self) -> float:
        """Largest distance between a distal end ``E_i`` and the end effector [m]."""
        return float(np.max(np.linalg.norm(self.distal_ends - self.end_effector, axis=1)))


def field_of_view(rig: Rig) -> np.ndarray:
    """Corners (4, 2) [m] of the image rectangle on the robot plane (pixel edges, eq. 30)."""
    w, h = rig['camera.width_px'], rig['camera.height_px']
    corners_px = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    return unproject(rig, corners_px)


def image_axes(rig: Rig, length_px: float = 32.0) -> np.ndarray:
    """Image origin (pixel edge of (0, 0)) and the ends of its column and row axes of
    ``length_px`` [px], on the robot plane: (3, 2) [m]."""
    if not length_px > 0:
        raise ValueError(f'length_px must be > 0, got {length_px}')
    o = np.array([-0.5, -0.5])
    return unproject(rig, np.array([o, o + [length_px, 0.0], o + [0.0, length_px]]))


def camera_frame(rig: Rig, camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) [m] and unit axes (3, 3) (rows x_c, y_c, z_c) of the drawn camera frame.

    ``x_c``, ``y_c`` are the directions in which the column and the row grow (eq. 30:
    ``R(beta)^T`` e_x, e_y, times the sign of ``eta*h``), ``z_c = x_c x y_c`` is the optical
    axis, and the camera sits on the side it looks from: origin ``(O, 0) - camera_height_m z_c``.
    ``eta*h > 0`` (the rig's range) makes the row grow along ``R(beta)^T e_y``, so ``z_c`` is
    ``+z`` and the drawn camera is under the plane looking up: a camera above the plane, looking
    down, with these image axes would see the image mirrored.
    """
    if not camera_height_m > 0:
        raise ValueError(f'camera_height_m must be > 0, got {camera_height_m}')
    R = rotation(rig['camera.rotation_rad'])
    sign = math.copysign(1.0, rig['camera.scale_px_per_m'])
    x_c = np.append(sign * R.T[:, 0], 0.0)
    y_c = np.append(sign * R.T[:, 1], 0.0)
    z_c = np.cross(x_c, y_c)
    O = np.asarray(rig['camera.optical_axis_m'], dtype=float)
    return np.array([O[0], O[1], 0.0]) - camera_height_m * z_c, np.array([x_c, y_c, z_c])


def mechanism_drawing(rig: Rig, theta, alpha=None, set_point_px=None, tracked_px=None,
                      camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M) -> MechanismDrawing:
    """The mechanism's points for active angles ``theta`` (3,) [rad].

    Parameters
    ----------
    rig : Rig
    theta : array_like (3,)
        Active joint angles [rad].
    alpha : array_like (3,), optional
        Measured passive angles [rad]; default: eq. 10 at ``fk(theta)``.
    set_point_px, tracked_px : array_like (2,), optional
        Desired and tracked image positions (column, row) [px]; non-finite values are left out.
    camera_height_m : float
        Height of the drawn camera frame [m].

    Returns
    -------
    MechanismDrawing

    Raises
    ------
    ValueError
        When ``theta`` or ``alpha`` is not three finite angles; SingularityError (a ValueError)
        when the elbows are collinear (no forward kinematics).
    """
    theta = np.asarray(theta, dtype=float).reshape(-1)
    if theta.shape != (3,) or not np.all(np.isfinite(theta)):
        raise ValueError(f'theta must be 3 finite angles [rad], got {theta.tolist()}')
    X = fk(rig, theta)
    if alpha is None:
        alpha = passive_angles(rig, theta, X)
    alpha = np.asarray(alpha, dtype=float).reshape(-1)
    if alpha.shape != (3,) or not np.all(np.isfinite(alpha)):
        raise ValueError(f'alpha must be 3 finite angles [rad], got {alpha.tolist()}')
    base = np.array(rig.base, dtype=float)
    elbows = base + rig.L * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    psi = theta + alpha
    ends = elbows + rig.L * np.stack([np.cos(psi), np.sin(psi)], axis=1)
    origin, axes = camera_frame(rig, camera_height_m)
    return MechanismDrawing(theta=theta, alpha=alpha, base=base, elbows=elbows, distal_ends=ends,
                            end_effector=X, set_point=_unproject_or_none(rig, set_point_px),
                            tracked=_unproject_or_none(rig, tracked_px), fov=field_of_view(rig),
                            image_axes=image_axes(rig), camera_origin=origin, camera_axes=axes)


def _unproject_or_none(rig: Rig, px):
    if px is None:
        return None
    px = np.asarray(px, dtype=float).reshape(-1)
    if px.shape != (2,) or not np.all(np.isfinite(px)):
        return None
    return unproject(rig, px)
