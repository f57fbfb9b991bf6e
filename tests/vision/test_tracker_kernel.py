"""The compiled search (pprobot_vision.tracker_kernel) gives OpenCV's results, bit for bit.

The reference is the tracker's search as it was written with OpenCV and numpy (threshold,
external contours, bounding boxes, countNonZero, moments of the float32 weights); every field of
the outcome must be equal, the centre to the last bit.
"""
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pprobot_model.camera import MarkerRenderer
from pprobot_model.rig import Rig
from pprobot_vision import tracker_kernel as kernel
from pprobot_vision.tracker import TrackerConfig

CODES = {'': kernel.FOUND, 'saturated': kernel.SATURATED, 'no_marker': kernel.NO_MARKER,
         'several_blobs': kernel.SEVERAL_BLOBS, 'implausible_area': kernel.IMPLAUSIBLE_AREA,
         'at_border': kernel.AT_BORDER}


def _border_median(win):
    ring = np.concatenate((win[0], win[-1], win[1:-1, 0], win[1:-1, -1]))
    k = ring.size // 2
    if ring.size % 2:
        ring.partition(k)
        return float(ring[k])
    ring.partition((k - 1, k))
    return 0.5 * (float(ring[k - 1]) + float(ring[k]))


def opencv_search(image, x0, y0, x1, y1, roi, cfg):
    """The search with OpenCV: ``(reason, x_px, y_px, area_px, peak, background)``."""
    nan = math.nan
    win = image[y0:y1, x0:x1]
    peak = int(cv2.minMaxLoc(win)[1])
    b = _border_median(win)
    if peak >= cfg.saturation_level:
        n_saturated = int(np.count_nonzero(win >= cfg.saturation_level))
        if n_saturated > cfg.max_area_px:
            return 'saturated', nan, nan, n_saturated, peak, b
    contrast = peak - b
    if contrast < cfg.min_contrast:
        return 'no_marker', nan, nan, 0, peak, b
    _, binary = cv2.threshold(win, b + cfg.threshold_fraction * contrast, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    blob, largest_speck = None, 0
    for contour in contours:
        bx, by, bw, bh = cv2.boundingRect(contour)
        area = cv2.countNonZero(binary[by:by + bh, bx:bx + bw])
        if area < cfg.min_area_px:
            largest_speck = max(largest_speck, area)
            continue
        if blob is not None:
            return 'several_blobs', nan, nan, area, peak, b
        blob = (bx, by, bw, bh, area)
    if blob is None:
        return 'implausible_area', nan, nan, largest_speck, peak, b
    bx, by, bw, bh, area = blob
    if area > cfg.max_area_px:
        return 'implausible_area', nan, nan, area, peak, b
    if roi and ((bx == 0 and x0 > 0) or (by == 0 and y0 > 0)
                or (bx + bw == x1 - x0 and x1 < image.shape[1])
                or (by + bh == y1 - y0 and y1 < image.shape[0])):
        return 'at_border', nan, nan, area, peak, b
    m = cfg.margin_px
    gx0, gy0, gx1, gy1 = x0 + bx - m, y0 + by - m, x0 + bx + bw + m, y0 + by + bh + m
    if gx0 < 0 or gy0 < 0 or gx1 > image.shape[1] or gy1 > image.shape[0]:
        return 'at_border', nan, nan, area, peak, b
    patch = image[gy0:gy1, gx0:gx1]
    patch_peak = int(cv2.minMaxLoc(patch)[1])
    local_b = _border_median(patch)
    weights = patch.astype(np.float32)
    weights -= local_b + cfg.weight_floor_fraction * (patch_peak - local_b)
    np.maximum(weights, 0.0, out=weights)
    moments = cv2.moments(weights)
    if not moments['m00'] > 0.0:
        return 'no_marker', nan, nan, area, patch_peak, b
    return ('', gx0 + moments['m10'] / moments['m00'], gy0 + moments['m01'] / moments['m00'],
            area, patch_peak, b)


def compiled_search(image, x0, y0, x1, y1, roi, cfg):
    return kernel.search(image, x0, y0, x1, y1, roi, cfg.saturation_level, cfg.max_area_px,
                         cfg.min_contrast, cfg.threshold_fraction, cfg.min_area_px, cfg.margin_px,
                         cfg.weight_floor_fraction)


def assert_same(image, x0, y0, x1, y1, roi, cfg=TrackerConfig()):
    want = opencv_search(image, x0, y0, x1, y1, roi, cfg)
    got = compiled_search(image, x0, y0, x1, y1, roi, cfg)
    assert got[0] == CODES[want[0]], (want, got)
    for w, g in zip(want[1:], got[1:]):
        assert (math.isnan(w) and math.isnan(g)) if math.isnan(w) else w == g, (want, got)
    return want[0]


@pytest.mark.parametrize('noise_std, blur_sigma_px', [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0)])
def test_given_rendered_frames_then_whole_frame_and_roi_searches_equal_opencvs(noise_std,
                                                                               blur_sigma_px):
    render = MarkerRenderer(Rig.default(camera__noise_std=noise_std,
                                        camera__blur_sigma_px=blur_sigma_px), seed=3).render
    rng = np.random.default_rng(3)
    reasons = set()
    for _ in range(300):
        Xi = rng.uniform(-2.0, 130.0, size=2)          # some at or beyond the image's edge
        image = render(Xi)
        reasons.add(assert_same(image, 0, 0, 128, 128, False))
        cx, cy = np.round(Xi + rng.normal(0.0, 4.0, size=2)).astype(int)
        x0, y0 = max(cx - 10, 0), max(cy - 10, 0)
        x1, y1 = min(cx + 11, 128), min(cy + 11, 128)
        if x1 - x0 >= 3 and y1 - y0 >= 3:
            reasons.add(assert_same(image, x0, y0, x1, y1, True))
    assert {'', 'at_border'} <= reasons


def test_given_a_blob_in_the_hole_of_a_ring_then_only_the_ring_is_a_blob():
    image = np.zeros((16, 16), np.uint8)
    image[2:12, 2:12] = 200
    image[4:10, 4:10] = 0
    image[6:8, 6:8] = 200                         # inside the ring's hole: no external contour
    assert assert_same(image, 0, 0, 16, 16, False, TrackerConfig(max_area_px=1000)) == ''
    assert compiled_search(image, 0, 0, 16, 16, False, TrackerConfig(max_area_px=1000))[3] == 100 - 36 + 4


def test_given_blobs_on_the_windows_edge_then_they_count_as_opencv_pads_the_window():
    image = np.zeros((12, 12), np.uint8)
    image[0:3, 0:3] = 200
    image[8:12, 9:12] = 200
    assert assert_same(image, 0, 0, 12, 12, False) == 'several_blobs'
    image[8:12, 9:12] = 0
    assert assert_same(image, 0, 0, 12, 12, False) == 'at_border'


def test_given_several_blobs_then_the_area_reported_is_that_of_opencvs_second():
    image = np.zeros((20, 20), np.uint8)
    for (y, x, n) in ((2, 12, 2), (7, 3, 3), (7, 15, 4), (14, 8, 5)):
        image[y:y + n, x:x + n] = 180
    assert assert_same(image, 0, 0, 20, 20, False) == 'several_blobs'


_shapes = st.lists(st.tuples(st.integers(0, 23), st.integers(0, 23), st.integers(1, 7),
                             st.integers(1, 7), st.integers(0, 255), st.booleans()),
                   min_size=0, max_size=8)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(shape=st.tuples(st.integers(3, 24), st.integers(3, 24)), background=st.integers(0, 80),
       shapes=_shapes, specks=st.integers(0, 12), seed=st.integers(0, 2**16),
       window=st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 3), st.integers(0, 3)),
       roi=st.booleans(), min_area_px=st.integers(1, 6), max_area_px=st.integers(6, 80),
       margin_px=st.integers(1, 3))
def test_given_random_images_of_rectangles_rings_and_specks_then_every_outcome_is_opencvs(
        shape, background, shapes, specks, seed, window, roi, min_area_px, max_area_px, margin_px):
    h, w = shape
    image = np.full(shape, background, np.uint8)
    for y, x, bh, bw, level, ring in shapes:
        image[y:y + bh, x:x + bw] = level
        if ring and bh > 2 and bw > 2:
            image[y + 1:y + bh - 1, x + 1:x + bw - 1] = background
    rng = np.random.default_rng(seed)
    for _ in range(specks):
        image[rng.integers(0, h), rng.integers(0, w)] = rng.integers(0, 256)
    x0, y0 = min(window[0], w - 3), min(window[1], h - 3)
    x1, y1 = max(w - window[2], x0 + 3), max(h - window[3], y0 + 3)
    cfg = TrackerConfig(min_area_px=min_area_px, max_area_px=max_area_px, margin_px=margin_px,
                        min_contrast=20.0)
    assert_same(image, x0, y0, x1, y1, roi, cfg)
    image.setflags(write=False)                      # as the node's frames: a read-only buffer
    assert_same(image, x0, y0, x1, y1, roi, cfg)


def test_given_random_grey_and_binary_images_then_every_outcome_is_opencvs():
    rng = np.random.default_rng(5)
    reasons = set()
    for i in range(3000):
        h, w = rng.integers(3, 30, size=2)
        if i % 3 == 0:
            image = (rng.random((h, w)) < rng.uniform(0.05, 0.6)) * rng.integers(60, 256)
        elif i % 3 == 1:
            image = rng.integers(0, 256, (h, w))
        else:
            image = (rng.random((h, w)) < 0.5) * 200 + rng.integers(0, 30, (h, w))
        image = image.astype(np.uint8)
        reasons.add(assert_same(image, 0, 0, w, h, False))
        if h > 5 and w > 5:
            reasons.add(assert_same(image, 1, 1, w - 1, h - 2, True))
    assert {'', 'no_marker', 'several_blobs', 'implausible_area'} <= reasons


def test_given_an_overexposed_window_then_both_count_the_same_saturated_pixels():
    image = np.full((40, 40), 30, np.uint8)
    image[5:30, 5:30] = 252
    assert assert_same(image, 0, 0, 40, 40, False) == 'saturated'
    assert compiled_search(image, 0, 0, 40, 40, False, TrackerConfig())[3] == 625


def test_a_new_tracker_loads_the_search_for_writable_and_read_only_frames():
    """The node builds its tracker before it subscribes (in a fresh process: nothing is loaded
    before)."""
    import subprocess
    import sys

    code = ('from pprobot_vision import tracker_kernel as k\n'
            'from pprobot_vision.tracker import MarkerTracker\n'
            'assert not k.search.signatures\n'
            'MarkerTracker()\n'
            'print(sorted(sig[0].mutable for sig in k.search.signatures))\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == '[False, True]'
