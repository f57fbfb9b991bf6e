"""Fixed camera model (eq. 30-33) and the synthetic 128x128 marker image.

Image convention (OpenCV's): ``Xi = (x_i, y_i)`` = (column, row) in pixels; the pixel at row ``r``,
column ``c`` has its centre at ``(c, r)`` and spans ``c ± 0.5``, ``r ± 0.5``.
"""
from __future__ import annotations

import math

import numpy as np

from .rig import Rig

__all__ = ['rotation', 'camera_terms', 'project_xy', 'project', 'unproject', 'image_velocity',
           'MarkerRenderer', 'NOISE_BANK_SIZE']

NOISE_BANK_SIZE = 1 << 20
"""Standard normal samples a renderer draws once and takes each frame's noise from."""
_OFFSET_BLOCK = 256
"""Noise-window offsets a renderer draws at once (one call to the generator every 256 frames)."""


def rotation(beta_rad: float) -> np.ndarray:
    """R(beta) of eq. 32, shape (2, 2)."""
    c, s = math.cos(beta_rad), math.sin(beta_rad)
    return np.array([[c, -s], [s, c]])


def camera_terms(rig: Rig) -> tuple[float, float, float, float, float, float, float]:
    """The constants of eq. 30 as :func:`project_xy` takes them: ``(eta*h [px/m], cos beta,
    sin beta, O_x [m], O_y [m], C_x [px], C_y [px])``."""
    beta = rig['camera.rotation_rad']
    ox, oy = rig['camera.optical_axis_m']
    cx, cy = rig['camera.image_centre_px']
    return (float(rig['camera.scale_px_per_m']), math.cos(beta), math.sin(beta), float(ox), float(oy),
            float(cx), float(cy))


def project_xy(terms, x, y):
    """Eq. 30 written out, ``Xi = eta*h R(beta) (X - O) + C_i``, for floats or arrays alike.

    The one form of eq. 30 in the project (the plant's exposures, the metrics' true image
    positions all go through it), so its operations, in this order, are what every image
    position is: ``k (c dx - s dy) + C_x``, ``k (s dx + c dy) + C_y``.  The ensemble's compiled
    exposures (``pprobot_model.kernel._exposure``, which cannot call Python) write the same
    operations; tests/model/test_kernel.py checks they give these floats.

    Parameters
    ----------
    terms : sequence of 7
        :func:`camera_terms` (or per-run arrays of them, broadcasting with ``x``, ``y``).
    x, y : float or ndarray
        End-effector position in the robot frame [m].

    Returns
    -------
    (column, row) [px], floats or arrays as ``x``, ``y``.
    """
    k, c, s, ox, oy, cx, cy = terms
    dx, dy = x - ox, y - oy
    return k * (c * dx - s * dy) + cx, k * (s * dx + c * dy) + cy


def project(rig: Rig, X) -> np.ndarray:
    """Image position of the end effector, eq. 30 (:func:`project_xy`).

    Parameters
    ----------
    X : array_like, shape (2,) or (n, 2)
        End-effector position in the robot frame [m].

    Returns
    -------
    ndarray, same shape as ``X``: (column, row) [px].
    """
    X = np.asarray(X, dtype=float)
    u, v = project_xy(camera_terms(rig), X[..., 0], X[..., 1])
    return np.stack([u, v], axis=-1)


def unproject(rig: Rig, Xi) -> np.ndarray:
    """Inverse of :func:`project`: robot-frame position [m] of image position(s) ``Xi`` [px]."""
    Xi = np.asarray(Xi, dtype=float)
    R = rotation(rig['camera.rotation_rad'])
    O = np.asarray(rig['camera.optical_axis_m'])
    Ci = np.asarray(rig['camera.image_centre_px'])
    return (Xi - Ci) @ R / rig['camera.scale_px_per_m'] + O


def image_velocity(rig: Rig, Xdot) -> np.ndarray:
    """Eq. 33: image velocity [px/s] of an end-effector velocity ``Xdot`` [m/s]."""
    return rig['camera.scale_px_per_m'] * np.asarray(Xdot, dtype=float) @ rotation(rig['camera.rotation_rad']).T


class MarkerRenderer:
    """Renders the mono8 camera image of the bright end-effector marker.

    The marker is a disc of radius ``camera.marker_radius_px`` whose edge is anti-aliased over one
    pixel (grey level proportional to the covered fraction along the radius), optionally blurred
    by a Gaussian of ``camera.blur_sigma_px`` and corrupted by Gaussian noise of
    ``camera.noise_std`` grey levels from a generator seeded with ``camera.seed`` (or ``seed``).
    Only a patch around the marker is drawn.  The noise of a frame is a window, at a random
    offset, of a bank of ``NOISE_BANK_SIZE`` standard normal samples drawn once from the seeded
    generator (drawing 128 x 128 fresh samples per frame would cost more than the rest of the
    render; bench/README.md).  Within a frame the noise is white Gaussian;
    two frames share samples only when their windows overlap (probability ~2 w h / bank size,
    about 3 %).  The linear edge ramp sampled at pixel centres leaves an intensity-weighted
    centroid within 0.03 px of the true centre (0.014 px RMS).
    """

    def __init__(self, rig: Rig, seed: int | None = None):
        self.width = rig['camera.width_px']
        self.height = rig['camera.height_px']
        self.radius_px = rig['camera.marker_radius_px']
        self.marker_level = rig['camera.marker_level']
        self.background_level = rig['camera.background_level']
        self.noise_std = rig['camera.noise_std']
        self.blur_sigma_px = rig['camera.blur_sigma_px']
        self._seed = rig['camera.seed'] if seed is None else seed
        self._half = int(math.ceil(self.radius_px + 1.0 + 3.0 * self.blur_sigma_px)) + 1
        from .kernel import compose_image, marker_cover   # numba: only what renders imports it
        self._compose, self._marker_cover = compose_image, marker_cover
        self._no_patch = (np.zeros((1, 1)), 0, 0, 0, 0, 0, 0)
        m = 2 * self._half + 1
        self._cover, self._cover_tmp = np.empty((m, m)), np.empty((m, m))
        self._blur_matrix = None
        if self.blur_sigma_px >= 1e-3:          # below a thousandth of a pixel a blur is a no-op
            # separable Gaussian as a (2n+1)^2 matrix: blurred = B @ patch @ B.T (zero outside)
            i = np.arange(m, dtype=np.float64)
            B = np.exp(-0.5 * ((i[:, None] - i[None, :]) / self.blur_sigma_px) ** 2)
            self._blur_matrix = B / B.sum(axis=1, keepdims=True).max()
        self._blur = self._blur_matrix if self._blur_matrix is not None else np.empty((0, 0))
        # numba loads a compiled function's machine code on its first call (0.2 s from the
        # cache, more on a busy machine): here, not in the first frame, where it would stall the
        # plant node's loop; no noise is drawn
        marker_cover(self._cover, 0.0, 0.0, 1.0, self._blur, self._cover_tmp)
        compose_image(np.empty((1, 1), dtype=np.uint8), 0.0, 0.0, self._no_patch[0], 0, 0, 0, 0,
                      0, 0, np.empty(0, dtype=np.float32), 0, 0.0)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Restart the noise sequence (from ``seed`` if given)."""
        self._rng = np.random.default_rng(self._seed if seed is None else seed)
        n = self.width * self.height
        self._bank = (self._rng.standard_normal(max(NOISE_BANK_SIZE, 2 * n), dtype=np.float32)
                      if self.noise_std > 0.0 else np.empty(0, dtype=np.float32))
        self._offsets: list[int] = []           # the next frames' noise windows, last first

    def render(self, Xi_px, out: np.ndarray | None = None) -> np.ndarray:
        """Image of the marker centred at ``Xi_px`` = (column, row) [px].

        Returns an array of shape (height, width), dtype uint8 (``out`` if given).  A marker
        partly or wholly outside the field of view is clipped: the image shows what is visible.
        """
        h, w = self.height, self.width
        cover, r0, r1, c0, c1, pr, pc = self._no_patch
        cx, cy = float(Xi_px[0]), float(Xi_px[1])
        if math.isfinite(cx) and math.isfinite(cy) and -self._half < cx < w + self._half \
                and -self._half < cy < h + self._half:
            ci, ri = int(round(cx)), int(round(cy))
            n = self._half
            cover = self._cover
            self._marker_cover(cover, ci - cx, ri - cy, self.radius_px + 0.5, self._blur,
                               self._cover_tmp)
            # the visible part of the (2n+1)^2 patch centred on pixel (ri, ci)
            r0, r1 = max(ri - n, 0), min(ri + n + 1, h)
            c0, c1 = max(ci - n, 0), min(ci + n + 1, w)
            pr, pc = ri - n, ci - n
        off = 0
        if self._bank.size:
            if not self._offsets:
                # drawn _OFFSET_BLOCK at a time: the same numbers, in the same order, as one
                # draw a frame (numpy's bounded integers), for a fraction of the calls
                self._offsets = self._rng.integers(
                    0, len(self._bank) - h * w + 1, size=_OFFSET_BLOCK).tolist()[::-1]
            off = self._offsets.pop()
        if out is None:
            out = np.empty((h, w), dtype=np.uint8)
        elif out.shape != (h, w) or out.dtype != np.uint8:
            raise ValueError(f'out must be ({h}, {w}) uint8, got {out.shape} {out.dtype}')
        self._compose(out, float(self.background_level),
                      float(self.marker_level - self.background_level), cover, r0, r1, c0, c1,
                      pr, pc, self._bank, off, float(self.noise_std))
        return out
