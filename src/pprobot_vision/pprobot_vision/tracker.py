"""ROS-free sub-pixel tracker of the bright end-effector marker (numpy, compiled by numba).

The paper's vision computer measures the end-effector position ``Xi`` in pixels in every 5 ms
camera frame.  :class:`MarkerTracker` does the same on a mono8 image: it finds the one bright
blob, measures its centre by intensity-weighted moments of the background-subtracted pixels,
and returns it, or says the frame is lost and why.  Image convention (OpenCV's, as the camera
model and the ``end_effector_px`` topic): ``x`` = column, ``y`` = row, pixel ``(r, c)`` has its
centre at ``(c, r)`` and spans ``c ± 0.5``, ``r ± 0.5``.

One frame, step by step:

1. Search window: a square of half side ``roi_half_size_px`` around the position predicted
   from the last two fixes (constant velocity) while tracking, else the whole frame.  If the
   window search fails for any reason, the whole frame is searched in the same frame, so a
   marker that jumped or reappeared is found at once.  While tracking, bright objects outside
   the window are not looked at (``roi_half_size_px = 0`` searches the whole frame every time,
   so a second blob anywhere makes the frame lost).
2. Background ``b`` = median of the window's border pixels, peak ``p`` = brightest pixel.
   More than ``max_area_px`` pixels at or above ``saturation_level`` → ``'saturated'``;
   ``p - b < min_contrast`` → ``'no_marker'`` (blank frame).
3. Blobs: 8-connected regions above ``b + threshold_fraction (p - b)`` that lie in no hole of
   another region (OpenCV's external contours); a blob's area is the count of pixels above the
   threshold in its bounding box.  Blobs smaller than ``min_area_px`` are specks and ignored;
   two or more others → ``'several_blobs'``; none, or one larger than ``max_area_px`` →
   ``'implausible_area'``.
4. Centre: moments of ``max(I - f, 0)`` over the blob's bounding box grown by ``margin_px``,
   with the floor ``f = b' + weight_floor_fraction (p' - b')`` from that patch's own border
   median ``b'`` and peak ``p'``.  Any monotonic weighting of a symmetric spot keeps its centre,
   and the floor keeps the background noise out of the sums.  A patch cut by the image edge
   would bias the centre: ``'at_border'``.

Nothing is extrapolated: a lost frame yields no position, and the first frame in which the
marker is visible again yields one.  On the plant's renderer (disc of radius 2.5 px, contrast
210 grey levels) the error is about 0.014 px RMS without noise and 0.016 px RMS with Gaussian
noise of 2 grey levels; a frame costs a few tens of microseconds (``bench/tracker.py``).

Steps 2-4 are one compiled call (:mod:`pprobot_vision.tracker_kernel`), tested bit for bit
against the OpenCV calls that did them before (``cv2.threshold``, ``findContours``,
``boundingRect``, ``countNonZero``, ``moments``); the tracker no longer needs OpenCV.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

import numpy as np

from pprobot_model.params import ParameterError

from . import tracker_kernel as _kernel
from .tracker_kernel import FOUND, search
from .tracker_params import TRACKER_PARAMS

__all__ = [
    'TrackerConfig', 'TRACKER_PARAMS', 'TrackResult', 'MarkerTracker',
    'NO_MARKER', 'SATURATED', 'SEVERAL_BLOBS', 'IMPLAUSIBLE_AREA', 'AT_BORDER', 'LOST_REASONS',
]

NO_MARKER = 'no_marker'
"""Lost: no pixel rises ``min_contrast`` above the background (blank or dark frame)."""
SATURATED = 'saturated'
"""Lost: more than ``max_area_px`` saturated pixels (over-exposed frame)."""
SEVERAL_BLOBS = 'several_blobs'
"""Lost: two or more candidate blobs; the marker is ambiguous."""
IMPLAUSIBLE_AREA = 'implausible_area'
"""Lost: the only bright region is smaller than ``min_area_px`` or larger than ``max_area_px``."""
AT_BORDER = 'at_border'
"""Lost: the marker's measurement patch is cut by the image edge (its centre would be biased)."""
LOST_REASONS = (NO_MARKER, SATURATED, SEVERAL_BLOBS, IMPLAUSIBLE_AREA, AT_BORDER)
"""Every ``TrackResult.reason`` of a lost frame."""

_REASONS = {FOUND: '', _kernel.NO_MARKER: NO_MARKER, _kernel.SATURATED: SATURATED,
            _kernel.SEVERAL_BLOBS: SEVERAL_BLOBS, _kernel.IMPLAUSIBLE_AREA: IMPLAUSIBLE_AREA,
            _kernel.AT_BORDER: AT_BORDER}

_SPECS = {spec.name: spec for spec in TRACKER_PARAMS}


@dataclass(frozen=True)
class TrackerConfig:
    """Thresholds and sizes of the tracker (see :data:`TRACKER_PARAMS` for units and ranges).

    The defaults suit the plant's renderer (disc of radius 2.5 px, 210 grey levels of contrast,
    noise up to a few grey levels, blur up to 1 px) and a real camera imaging a bright marker of
    radius up to about 10 px.  ``config/vision.yaml`` repeats them with their units.
    """

    threshold_fraction: float = 0.5
    weight_floor_fraction: float = 0.05
    min_contrast: float = 40.0
    saturation_level: int = 250
    min_area_px: int = 4
    max_area_px: int = 400
    roi_half_size_px: int = 10
    margin_px: int = 2

    def validate(self) -> 'TrackerConfig':
        """Check every field against its spec and the rules between fields.

        Returns
        -------
        TrackerConfig
            ``self``, so ``TrackerConfig(...).validate()`` can be chained.

        Raises
        ------
        ParameterError
            Naming the first bad field (``min_area_px: ...``).
        """
        for f in fields(self):
            value = getattr(self, f.name)
            _SPECS[f.name].validate(value)
            if _SPECS[f.name].kind == 'int' and not isinstance(value, int):
                raise ParameterError(f.name, f'expected an integer, got {value!r}')
        if self.weight_floor_fraction >= self.threshold_fraction:
            raise ParameterError(
                'weight_floor_fraction',
                f'{self.weight_floor_fraction!r} must be below threshold_fraction '
                f'{self.threshold_fraction!r}')
        if self.max_area_px < self.min_area_px:
            raise ParameterError(
                'max_area_px',
                f'{self.max_area_px!r} is below min_area_px {self.min_area_px!r}')
        return self

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> 'TrackerConfig':
        """Build and validate a config from ``{parameter name: value}``.

        Names missing from ``values`` keep their defaults; names that are not tracker
        parameters are ignored (a node passes all of its parameters).

        Raises
        ------
        ParameterError
            Naming the first bad parameter.
        """
        kwargs = {name: spec.validate(values[name]) for name, spec in _SPECS.items()
                  if name in values}
        return cls(**kwargs).validate()

    def as_params(self) -> dict[str, Any]:
        """``{parameter name: value}`` of this config (the defaults a node declares)."""
        return asdict(self)


@dataclass(frozen=True, slots=True)
class TrackResult:
    """Outcome of one frame.

    Attributes
    ----------
    found : bool
        True when the marker was measured with confidence; only then are ``x_px``/``y_px`` set.
    x_px, y_px : float
        Marker centre, column and row [px], sub-pixel, integers at pixel centres; NaN if lost.
    area_px : int
        Pixels above the blob threshold of the measured (or rejected) blob; 0 if none.
    peak : int
        Brightest grey level of the blob's patch (of the search window if no blob) [0-255].
    background : float
        Background grey level used for the threshold (border median) [grey levels].
    reason : str
        ``''`` when found, else one of :data:`LOST_REASONS`.
    roi_used : bool
        True when the answer came from the region of interest around the prediction, False
        when the whole frame was searched.
    reacquired : bool
        True on the first fix after one or more lost frames (not on the very first fix after
        :meth:`MarkerTracker.reset`).
    """

    found: bool
    x_px: float
    y_px: float
    area_px: int
    peak: int
    background: float
    reason: str
    roi_used: bool
    reacquired: bool = False

    @property
    def Xi_px(self) -> np.ndarray:
        """Centre as an array ``(x, y)`` = (column, row), shape (2,) [px]; NaN if lost."""
        return np.array((self.x_px, self.y_px))


class MarkerTracker:
    """Sub-pixel tracker of one bright marker in mono8 images (the steps are in the module doc).

    Parameters
    ----------
    config : TrackerConfig, optional
        Thresholds and sizes; validated here.  Default ``TrackerConfig()``.

    Examples
    --------
    >>> tracker = MarkerTracker()
    >>> result = tracker.update(image)          # image: (height, width) uint8
    >>> if result.found:
    ...     Xi = (result.x_px, result.y_px)     # (column, row) px
    """

    def __init__(self, config: TrackerConfig | None = None):
        self._config = (config or TrackerConfig()).validate()
        self.reset()
        # numba loads the compiled search's machine code on its first call with each kind of
        # frame (0.2-0.6 s from the cache): here, for writable and read-only frames (the
        # offline experiment's and the node's), not on the first image, while the node's
        # five-image queue would overflow; as the renderer loads its passes
        blank = np.zeros((3, 3), np.uint8)
        for writable in (True, False):
            blank.setflags(write=writable)
            self._search(blank, 0, 0, 3, 3, False)

    @property
    def config(self) -> TrackerConfig:
        """The current configuration."""
        return self._config

    @config.setter
    def config(self, config: TrackerConfig) -> None:
        """Replace the configuration (validated); the tracking state is kept."""
        self._config = config.validate()

    @property
    def tracking(self) -> bool:
        """True when the last frame gave a fix (the next search starts in the ROI)."""
        return self._tracking

    @property
    def last_px(self) -> tuple[float, float] | None:
        """Last fix ``(x, y)`` [px], or None if none since :meth:`reset`."""
        return self._last

    def reset(self) -> None:
        """Forget the track: the next frame is searched whole and is not a re-acquisition."""
        self._tracking = False
        self._ever_found = False
        self._last: tuple[float, float] | None = None
        self._velocity = (0.0, 0.0)

    def update(self, image: np.ndarray) -> TrackResult:
        """Measure the marker in one frame.

        Parameters
        ----------
        image : np.ndarray, shape (height, width), uint8
            Mono8 frame (row = y, column = x); may be read-only; at least 3 x 3.

        Returns
        -------
        TrackResult
            The fix, or ``found=False`` with the reason.

        Raises
        ------
        ValueError
            If ``image`` is not a 2-D uint8 array of at least 3 x 3 pixels (a programming
            error: the node validates messages before).
        """
        if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError('image must be a 2-D uint8 ndarray (height, width), got '
                             f'{getattr(image, "dtype", type(image).__name__)} '
                             f'{getattr(image, "shape", "")}')
        h, w = image.shape
        if h < 3 or w < 3:
            raise ValueError(f'image must be at least 3 x 3 pixels, got {w} x {h}')
        result = None
        n = self._config.roi_half_size_px
        if self._tracking and n > 0:
            px = self._last[0] + self._velocity[0]
            py = self._last[1] + self._velocity[1]
            if math.isfinite(px) and math.isfinite(py):
                cx, cy = int(round(px)), int(round(py))
                x0, x1 = max(cx - n, 0), min(cx + n + 1, w)
                y0, y1 = max(cy - n, 0), min(cy + n + 1, h)
                if x1 - x0 >= 3 and y1 - y0 >= 3:
                    result = self._search(image, x0, y0, x1, y1, True)
                    if not result.found:
                        result = None
        if result is None:
            result = self._search(image, 0, 0, w, h, False)
        if result.found:
            if self._tracking:
                self._velocity = (result.x_px - self._last[0], result.y_px - self._last[1])
            else:
                self._velocity = (0.0, 0.0)
                if self._ever_found:
                    result = TrackResult(True, result.x_px, result.y_px, result.area_px,
                                         result.peak, result.background, '', result.roi_used,
                                         True)
            self._last = (result.x_px, result.y_px)
            self._tracking = True
            self._ever_found = True
        else:
            self._tracking = False
            self._velocity = (0.0, 0.0)
        return result

    def _search(self, image: np.ndarray, x0: int, y0: int, x1: int, y1: int,
                roi: bool) -> TrackResult:
        """Find and measure the marker in ``image[y0:y1, x0:x1]`` (steps 2-4 of the module doc,
        compiled: :func:`pprobot_vision.tracker_kernel.search`).

        A blob touching a side of the ROI that is not the image edge may be cut by the window:
        the ROI search then reports the frame lost so that :meth:`update` searches it whole.
        """
        cfg = self._config
        code, x_px, y_px, area, peak, b = search(
            image, x0, y0, x1, y1, roi, cfg.saturation_level, cfg.max_area_px, cfg.min_contrast,
            cfg.threshold_fraction, cfg.min_area_px, cfg.margin_px, cfg.weight_floor_fraction)
        return TrackResult(code == FOUND, x_px, y_px, area, peak, b, _REASONS[code], roi)
