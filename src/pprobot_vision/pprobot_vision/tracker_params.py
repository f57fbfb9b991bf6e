"""The tracker's parameters, without the tracker: :data:`TRACKER_PARAMS`.

The specs of :class:`~pprobot_vision.tracker.TrackerConfig`, in a module of their own so the
graph-wide parameter registry (:mod:`pprobot_model.registry`) reads them without importing the
tracker and its compiled kernel (every node and the offline tools check their parameter files
against it).
:mod:`pprobot_vision.tracker` re-exports them.
"""
from __future__ import annotations

from pprobot_model.params import ParamSpec

__all__ = ['TRACKER_PARAMS']

_P = ParamSpec
TRACKER_PARAMS: tuple[ParamSpec, ...] = (
    _P('threshold_fraction', 'float',
       'blob threshold above the background, as a fraction of the peak contrast [-]',
       0.0, 1.0, True, True),
    _P('weight_floor_fraction', 'float',
       'grey level below which a pixel has no weight in the moments, as a fraction of the '
       'peak contrast above the local background; must be below threshold_fraction [-]',
       0.0, 1.0, False, True),
    _P('min_contrast', 'float',
       'smallest peak minus background of a marker; below it the frame is blank [grey levels]',
       0.0, 255.0, True, False),
    _P('saturation_level', 'int', 'grey level counted as saturated [grey levels]', 1, 255),
    _P('min_area_px', 'int',
       'smallest plausible marker area, pixels above the blob threshold; smaller regions are '
       'ignored as specks [pixels]', 1, 1_000_000),
    _P('max_area_px', 'int',
       'largest plausible marker area; more saturated pixels than this make the frame '
       'saturated [pixels]', 1, 1_000_000),
    _P('roi_half_size_px', 'int',
       'half side of the search window around the predicted position while tracking; '
       '0 searches the whole frame every time [px]', 0, 4096),
    _P('margin_px', 'int',
       'margin added around the blob bounding box for the moments; at least the blur extent '
       'beyond the half-maximum edge [px]', 1, 64),
)
"""Parameters of :class:`~pprobot_vision.tracker.TrackerConfig`, by field name (the node declares
them as they are, then its own: :data:`pprobot_model.registry.TRACKER_NODE_OWN`)."""
