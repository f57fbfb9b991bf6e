"""The tracker's search of one window, compiled (numba): steps 2-4 of :mod:`pprobot_vision.tracker`.

One call does what eight OpenCV and numpy calls did, with the same results bit for bit
(``tests/vision/test_tracker_kernel.py`` checks them against OpenCV on rendered frames and on
random images of specks, rings, nested and touching blobs):

- the peak (``cv2.minMaxLoc``) and the border median (``np.partition`` of the window's outermost
  rows and columns), here from a histogram of the border;
- ``cv2.threshold(win, t, 255, THRESH_BINARY)``: on 8-bit images OpenCV keeps the pixels above
  ``floor(t)``;
- ``cv2.findContours(RETR_EXTERNAL)`` and ``cv2.boundingRect``: the bounding boxes of the
  8-connected regions that lie in no hole of another region, i.e. whose first pixel in raster
  order has the outer background (the 4-connected background reaching the window's edge, outside
  which OpenCV 5 sees zeros) or the edge itself on its left; OpenCV lists them last found first;
- ``cv2.countNonZero`` of the binary image inside a box (the other regions' pixels in it count);
- ``cv2.moments`` of the float32 weights ``max(I - f, 0)``: a row's sums in double, then the
  rows', in OpenCV's order.

Why compiled: in the node each frame comes 5 ms after the last, with cold caches.  Paced so, in
process, those calls took about 300 µs a window search and the compiled search about 50; the
whole :meth:`~pprobot_vision.tracker.MarkerTracker.update` 107 µs against 274
(``bench/tracker.py``, ``roi_paced_us``, 2026-12-21; bench/README.md).
The machine code is cached next to this file like the plant's kernel
(:func:`pprobot_model.kernel.jit`); ``scripts/setup.sh`` compiles it once.
"""
from __future__ import annotations

import math

import numpy as np

from pprobot_model.kernel import jit

__all__ = ['FOUND', 'SATURATED', 'NO_MARKER', 'SEVERAL_BLOBS', 'IMPLAUSIBLE_AREA', 'AT_BORDER',
           'search']

FOUND, SATURATED, NO_MARKER, SEVERAL_BLOBS, IMPLAUSIBLE_AREA, AT_BORDER = range(6)
"""Codes of :func:`search`'s outcome (the reasons of :mod:`pprobot_vision.tracker`)."""

_BACKGROUND, _FOREGROUND, _OUTER, _SEEN = range(4)     # states of a window pixel


@jit
def _rank(hist, r):
    """The grey level of rank ``r`` (0-based) in the histogram ``hist``."""
    acc = 0
    for v in range(256):
        acc += hist[v]
        if acc > r:
            return v
    return 255


@jit
def _border_median(image, x0, y0, x1, y1):
    """Median grey level of the outermost rows and columns of ``image[y0:y1, x0:x1]``, counted as
    the tracker always counted them: the first and last row, then the first and last column
    without their ends (a row or column of a one-pixel-wide window twice)."""
    hist = np.zeros(256, np.int64)
    for x in range(x0, x1):
        hist[image[y0, x]] += 1
        hist[image[y1 - 1, x]] += 1
    for y in range(y0 + 1, y1 - 1):
        hist[image[y, x0]] += 1
        hist[image[y, x1 - 1]] += 1
    n = 2 * (x1 - x0) + 2 * max(y1 - y0 - 2, 0)
    k = n // 2
    if n % 2:
        return float(_rank(hist, k))
    return 0.5 * (float(_rank(hist, k - 1)) + float(_rank(hist, k)))


@jit
def _peak(image, x0, y0, x1, y1):
    peak = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if image[y, x] > peak:
                peak = image[y, x]
    return int(peak)


@jit
def _external_boxes(state, h, w):
    """Bounding boxes ``(x, y, width, height)`` of the external 8-connected regions of the
    window's ``state`` (``_FOREGROUND`` pixels), last found first, as findContours lists them.
    Marks the outer background ``_OUTER`` and the regions ``_SEEN``."""
    stack = np.empty(h * w, np.int32)        # every pixel is pushed at most once
    sp = 0
    for y in range(h):
        for x in range(w):
            if (y == 0 or x == 0 or y == h - 1 or x == w - 1) and state[y, x] == _BACKGROUND:
                state[y, x] = _OUTER
                stack[sp] = y * w + x
                sp += 1
    while sp:                                # the background reaching the edge, 4-connected
        sp -= 1
        y, x = divmod(stack[sp], w)
        for ny, nx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
            if 0 <= ny < h and 0 <= nx < w and state[ny, nx] == _BACKGROUND:
                state[ny, nx] = _OUTER
                stack[sp] = ny * w + nx
                sp += 1
    boxes = np.empty(((h + 1) // 2 * ((w + 1) // 2), 4), np.int32)
    n = 0
    for y in range(h):
        for x in range(w):
            if state[y, x] != _FOREGROUND:
                continue
            external = x == 0 or state[y, x - 1] == _OUTER
            bx0, by0, bx1, by1 = x, y, x, y
            state[y, x] = _SEEN
            stack[0] = y * w + x
            sp = 1
            while sp:                        # the region, 8-connected
                sp -= 1
                cy, cx = divmod(stack[sp], w)
                bx0, bx1 = min(bx0, cx), max(bx1, cx)
                by0, by1 = min(by0, cy), max(by1, cy)
                for ny in range(max(cy - 1, 0), min(cy + 2, h)):
                    for nx in range(max(cx - 1, 0), min(cx + 2, w)):
                        if state[ny, nx] == _FOREGROUND:
                            state[ny, nx] = _SEEN
                            stack[sp] = ny * w + nx
                            sp += 1
            if external:
                boxes[n, 0], boxes[n, 1] = bx0, by0
                boxes[n, 2], boxes[n, 3] = bx1 - bx0 + 1, by1 - by0 + 1
                n += 1
    return boxes[:n][::-1]


@jit
def search(image, x0, y0, x1, y1, roi, saturation_level, max_area_px, min_contrast,
           threshold_fraction, min_area_px, margin_px, weight_floor_fraction):
    """Find and measure the marker in ``image[y0:y1, x0:x1]`` (uint8, the window at least 3 x 3).

    The arguments after ``roi`` are :class:`~pprobot_vision.tracker.TrackerConfig`'s fields;
    ``roi``: the window is a region of interest, so a blob touching a side of it that is not the
    image's edge is reported ``AT_BORDER``.

    Returns
    -------
    tuple
        ``(code, x_px, y_px, area_px, peak, background)``: ``code`` one of :data:`FOUND` ...
        :data:`AT_BORDER`, then the fields of :class:`~pprobot_vision.tracker.TrackResult`
        (``x_px``, ``y_px`` NaN unless found).
    """
    nan = math.nan
    height, width = image.shape
    peak = _peak(image, x0, y0, x1, y1)
    b = _border_median(image, x0, y0, x1, y1)
    if peak >= saturation_level:
        saturated = 0
        for y in range(y0, y1):
            for x in range(x0, x1):
                if image[y, x] >= saturation_level:
                    saturated += 1
        if saturated > max_area_px:
            return SATURATED, nan, nan, saturated, peak, b
    contrast = peak - b
    if contrast < min_contrast:
        return NO_MARKER, nan, nan, 0, peak, b
    level = math.floor(b + threshold_fraction * contrast)
    h, w = y1 - y0, x1 - x0
    state = np.empty((h, w), np.uint8)
    for y in range(h):
        for x in range(w):
            state[y, x] = _FOREGROUND if image[y0 + y, x0 + x] > level else _BACKGROUND
    boxes = _external_boxes(state, h, w)
    blob = -1
    blob_area = largest_speck = 0
    for i in range(boxes.shape[0]):
        bx, by, bw, bh = boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3]
        area = 0
        for y in range(by, by + bh):
            for x in range(bx, bx + bw):
                if state[y, x] == _SEEN:
                    area += 1
        if area < min_area_px:
            largest_speck = max(largest_speck, area)
            continue
        if blob >= 0:
            return SEVERAL_BLOBS, nan, nan, area, peak, b
        blob, blob_area = i, area
    if blob < 0:
        return IMPLAUSIBLE_AREA, nan, nan, largest_speck, peak, b
    area = blob_area
    if area > max_area_px:
        return IMPLAUSIBLE_AREA, nan, nan, area, peak, b
    bx, by, bw, bh = boxes[blob, 0], boxes[blob, 1], boxes[blob, 2], boxes[blob, 3]
    if roi and ((bx == 0 and x0 > 0) or (by == 0 and y0 > 0)
                or (bx + bw == w and x1 < width) or (by + bh == h and y1 < height)):
        return AT_BORDER, nan, nan, area, peak, b
    gx0, gy0 = x0 + bx - margin_px, y0 + by - margin_px
    gx1, gy1 = x0 + bx + bw + margin_px, y0 + by + bh + margin_px
    if gx0 < 0 or gy0 < 0 or gx1 > width or gy1 > height:
        return AT_BORDER, nan, nan, area, peak, b
    patch_peak = _peak(image, gx0, gy0, gx1, gy1)
    local_b = _border_median(image, gx0, gy0, gx1, gy1)
    floor = np.float32(local_b + weight_floor_fraction * (patch_peak - local_b))
    m00 = m10 = m01 = 0.0
    for y in range(gy1 - gy0):
        s0 = s1 = 0.0
        for x in range(gx1 - gx0):
            weight = max(np.float32(image[gy0 + y, gx0 + x]) - floor, np.float32(0.0))
            s0 += float(weight)
            s1 += x * float(weight)
        m00 += s0
        m10 += s1
        m01 += y * s0
    if not m00 > 0.0:
        # the patch's own background reaches its peak: no spot left to measure
        return NO_MARKER, nan, nan, area, patch_peak, b
    return FOUND, gx0 + m10 / m00, gy0 + m01 / m00, area, patch_peak, b

