"""The ROS-free marker tracker: accuracy, ROI tracking, loss and re-acquisition, configuration."""

import dataclasses
import functools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_model.camera import MarkerRenderer
from pprobot_model.params import ParameterError, load_params_file
from pprobot_model.rig import Rig
from pprobot_vision.tracker import (
    AT_BORDER, IMPLAUSIBLE_AREA, LOST_REASONS, NO_MARKER, SATURATED, SEVERAL_BLOBS,
    TRACKER_PARAMS, MarkerTracker, TrackerConfig, TrackResult,
)

ROOT = Path(__file__).resolve().parents[2]
ACCURACY_FRAMES = 1200


@functools.lru_cache(maxsize=None)
def _rig(**overrides):
    return Rig.default(**overrides)


def renderer(seed=0, **overrides):
    """The plant's marker renderer with camera overrides (``noise_std=2.0`` ...)."""
    return MarkerRenderer(_rig(**{f'camera__{k}': v for k, v in overrides.items()}), seed=seed)


def background(level=20, shape=(128, 128)):
    return np.full(shape, level, dtype=np.uint8)


def two_markers(a, b, **overrides):
    """One frame with markers at ``a`` and ``b`` (px): the brighter of two single renders."""
    r = renderer(**overrides)
    return np.maximum(r.render(a), r.render(b))


def accuracy(noise_std, n=ACCURACY_FRAMES, seed=7, **overrides):
    """Errors (n, 2) [px] over ``n`` frames at uniform random sub-pixel positions."""
    r = renderer(seed=seed, noise_std=noise_std, **overrides)
    rng = np.random.default_rng(seed)
    tracker = MarkerTracker()
    errors = np.empty((n, 2))
    for k in range(n):
        Xi = rng.uniform(10.0, 118.0, size=2)
        result = tracker.update(r.render(Xi))
        assert result.found, (Xi, result)
        errors[k] = result.Xi_px - Xi
    return errors


def rms(errors):
    return float(np.sqrt(np.mean(np.sum(errors ** 2, axis=1))))


# --- accuracy -----------------------------------------------------------------------------------

def test_given_noiseless_frames_at_random_subpixel_positions_then_rms_error_below_0_05_px():
    errors = accuracy(noise_std=0.0)
    assert rms(errors) <= 0.05
    # no systematic offset: the pixel-centre convention is the renderer's
    np.testing.assert_allclose(errors.mean(axis=0), 0.0, atol=0.005)


def test_given_noise_sigma_2_then_rms_error_below_0_1_px():
    errors = accuracy(noise_std=2.0)
    assert rms(errors) <= 0.1
    np.testing.assert_allclose(errors.mean(axis=0), 0.0, atol=0.01)


@pytest.mark.parametrize('blur_sigma_px', [0.0, 1.0])
def test_given_no_blur_or_strong_blur_then_accuracy_holds(blur_sigma_px):
    assert rms(accuracy(noise_std=0.0, n=300, blur_sigma_px=blur_sigma_px)) <= 0.05


@settings(max_examples=40, deadline=None)
@given(x=st.floats(12.0, 116.0), y=st.floats(12.0, 116.0), radius=st.floats(1.5, 6.0),
       blur=st.one_of(st.just(0.0), st.floats(0.1, 1.0)))
def test_given_any_marker_size_and_blur_then_the_error_stays_small(x, y, radius, blur):
    r = renderer(noise_std=0.0, marker_radius_px=radius, blur_sigma_px=blur)
    result = MarkerTracker().update(r.render((x, y)))
    assert result.found, result
    assert math.hypot(result.x_px - x, result.y_px - y) <= 0.1


def test_given_symmetric_blocks_then_centre_follows_opencv_pixel_centres():
    # a 3x3 block is centred on its middle pixel; pixel (row 30, col 40) is at (40, 30)
    img = background()
    img[29:32, 39:42] = 200
    result = MarkerTracker().update(img)
    assert result.found and result.area_px == 9 and result.peak == 200
    assert (result.x_px, result.y_px) == pytest.approx((40.0, 30.0), abs=1e-9)
    # a 2x2 block over columns 40-41 and rows 30-31 is centred between them
    img = background()
    img[30:32, 40:42] = 200
    result = MarkerTracker().update(img)
    assert (result.x_px, result.y_px) == pytest.approx((40.5, 30.5), abs=1e-9)
    assert result.background == 20.0


def test_given_a_read_only_or_non_square_image_then_it_is_tracked():
    img = background(shape=(64, 96))
    img[40:43, 70:73] = 180
    img.flags.writeable = False
    result = MarkerTracker().update(img)
    assert result.found
    assert (result.x_px, result.y_px) == pytest.approx((71.0, 41.0))


# --- ROI tracking -------------------------------------------------------------------------------

def test_given_a_moving_marker_then_it_is_tracked_in_the_roi_every_frame():
    r = renderer(seed=3)  # the rig's default noise and blur
    tracker = MarkerTracker()
    k = np.arange(400)
    path = np.stack([64 + 30 * np.sin(0.03 * k), 64 + 25 * np.cos(0.045 * k)], axis=1)
    results = [tracker.update(r.render(Xi)) for Xi in path]
    assert all(res.found for res in results)
    assert not results[0].roi_used
    assert all(res.roi_used for res in results[1:])
    errors = np.array([res.Xi_px for res in results]) - path
    assert rms(errors) <= 0.05
    assert not any(res.reacquired for res in results)


def test_given_a_jump_beyond_the_roi_then_the_full_frame_search_finds_it_in_that_frame():
    r = renderer(noise_std=0.0)
    tracker = MarkerTracker()
    assert tracker.update(r.render((30.2, 30.7))).found
    assert tracker.update(r.render((30.4, 30.9))).roi_used
    result = tracker.update(r.render((90.3, 80.6)))
    assert result.found and not result.roi_used and not result.reacquired
    assert (result.x_px, result.y_px) == pytest.approx((90.3, 80.6), abs=0.05)
    # the next prediction extrapolates the jump, so the frame after may need the whole frame;
    # from the one after, the ROI holds the marker again
    following = [tracker.update(r.render((90.5 + 0.2 * k, 80.6))) for k in range(3)]
    assert all(res.found for res in following)
    assert following[1].roi_used and following[2].roi_used


def test_given_constant_velocity_then_the_roi_follows_the_prediction():
    # 12 px per frame is beyond the ROI half side (10 px) around the last fix, but within it
    # around the constant-velocity prediction
    r = renderer(noise_std=0.0)
    tracker = MarkerTracker()
    results = [tracker.update(r.render((10.0 + 12.0 * k + 0.3, 64.4))) for k in range(9)]
    assert all(res.found for res in results)
    assert [res.roi_used for res in results] == [False, False] + [True] * 7


def test_given_a_second_blob_outside_the_roi_while_tracking_then_it_is_ignored():
    r = renderer(noise_std=0.0)
    tracker = MarkerTracker()
    assert tracker.update(r.render((40.3, 40.6))).found
    result = tracker.update(two_markers((40.4, 40.6), (100.0, 100.0), noise_std=0.0))
    assert result.found and result.roi_used
    assert (result.x_px, result.y_px) == pytest.approx((40.4, 40.6), abs=0.05)


def test_given_roi_disabled_then_a_second_blob_anywhere_loses_the_frame():
    r = renderer(noise_std=0.0)
    tracker = MarkerTracker(TrackerConfig(roi_half_size_px=0))
    assert tracker.update(r.render((40.3, 40.6))).found
    result = tracker.update(two_markers((40.4, 40.6), (100.0, 100.0), noise_std=0.0))
    assert not result.found and result.reason == SEVERAL_BLOBS and not result.roi_used


# --- loss ---------------------------------------------------------------------------------------

def lost(result, reason):
    assert isinstance(result, TrackResult)
    assert not result.found
    assert result.reason == reason
    assert math.isnan(result.x_px) and math.isnan(result.y_px)
    return True


def noise_only(sigma=2.0, seed=1):
    rng = np.random.default_rng(seed)
    return np.clip(np.rint(20 + sigma * rng.standard_normal((128, 128))), 0, 255).astype(np.uint8)


@pytest.mark.parametrize('frame, reason', [
    (background(20), NO_MARKER),
    (background(0), NO_MARKER),
    (background(128), NO_MARKER),
    (noise_only(), NO_MARKER),
    (background(255), SATURATED),
    (np.vstack([background(20, (64, 128)), background(255, (64, 128))]), SATURATED),
], ids=['uniform', 'black', 'grey', 'noise', 'white', 'half_white'])
def test_given_a_blank_or_saturated_frame_then_lost_with_reason(frame, reason):
    assert lost(MarkerTracker().update(frame), reason)


def test_given_two_markers_then_the_frame_is_lost():
    frame = two_markers((30.0, 40.0), (90.0, 70.0))
    assert lost(MarkerTracker().update(frame), SEVERAL_BLOBS)


def test_given_a_second_marker_inside_the_roi_while_tracking_then_the_frame_is_lost():
    r = renderer()
    tracker = MarkerTracker()
    assert tracker.update(r.render((60.0, 60.0))).found
    assert lost(tracker.update(two_markers((60.0, 60.0), (66.0, 62.0))), SEVERAL_BLOBS)


def test_given_blobs_of_implausible_area_then_lost():
    tracker = MarkerTracker()
    big = background()
    big[40:70, 40:70] = 200  # 900 px
    result = tracker.update(big)
    assert lost(result, IMPLAUSIBLE_AREA) and result.area_px == 900
    speck = background()
    speck[50, 50] = 200
    result = tracker.update(speck)
    assert lost(result, IMPLAUSIBLE_AREA) and result.area_px == 1
    # the renderer with a marker far larger than the default plausible size
    assert lost(tracker.update(renderer(marker_radius_px=13.0).render((64.0, 64.0))),
                IMPLAUSIBLE_AREA)


def test_given_a_speck_beside_the_marker_then_the_speck_is_ignored():
    img = renderer(noise_std=0.0).render((64.3, 64.6))
    img[20, 100] = 230
    result = MarkerTracker().update(img)
    assert result.found
    assert (result.x_px, result.y_px) == pytest.approx((64.3, 64.6), abs=0.05)


@pytest.mark.parametrize('Xi', [(1.2, 64.0), (64.0, 126.5), (3.0, 3.0), (-1.0, 50.0)])
def test_given_a_marker_cut_by_the_image_edge_then_lost_at_border(Xi):
    assert lost(MarkerTracker().update(renderer(noise_std=0.0).render(Xi)), AT_BORDER)


def test_given_the_marker_disappears_then_no_output_that_frame_and_output_when_it_reappears():
    r = renderer(seed=5)
    tracker = MarkerTracker()
    first = tracker.update(r.render((50.2, 60.7)))
    assert first.found and not first.reacquired  # the first fix is an acquisition
    assert tracker.update(r.render((50.6, 60.9))).found
    gone = tracker.update(r.render((np.nan, np.nan)))  # nothing in view
    assert lost(gone, NO_MARKER) and not tracker.tracking
    assert lost(tracker.update(r.render((np.nan, np.nan))), NO_MARKER)
    back = tracker.update(r.render((80.4, 30.1)))
    assert back.found and back.reacquired and not back.roi_used
    assert (back.x_px, back.y_px) == pytest.approx((80.4, 30.1), abs=0.05)
    after = tracker.update(r.render((80.6, 30.1)))
    assert after.found and not after.reacquired and after.roi_used


def test_given_reset_then_the_track_is_forgotten():
    r = renderer(noise_std=0.0)
    tracker = MarkerTracker()
    tracker.update(r.render((50.0, 50.0)))
    assert tracker.tracking and tracker.last_px == pytest.approx((50.0, 50.0), abs=0.05)
    tracker.update(background())
    tracker.reset()
    assert not tracker.tracking and tracker.last_px is None
    result = tracker.update(r.render((52.0, 50.0)))
    assert result.found and not result.reacquired and not result.roi_used


def test_lost_reasons_are_the_documented_constants():
    assert set(LOST_REASONS) == {'no_marker', 'saturated', 'several_blobs', 'implausible_area',
                                 'at_border'}


# --- input and configuration --------------------------------------------------------------------

@pytest.mark.parametrize('image', [
    np.zeros((128, 128), dtype=np.uint16),
    np.zeros((128, 128, 3), dtype=np.uint8),
    np.zeros((2, 128), dtype=np.uint8),
    [[0] * 8] * 8,
], ids=['uint16', 'rgb', 'too_small', 'list'])
def test_given_a_non_mono8_array_then_update_raises_value_error(image):
    with pytest.raises(ValueError):
        MarkerTracker().update(image)


def test_default_config_is_valid_and_matches_the_specs():
    config = TrackerConfig()
    assert config.validate() is config
    assert [s.name for s in TRACKER_PARAMS] == [f.name for f in dataclasses.fields(config)]
    for spec in TRACKER_PARAMS:
        assert spec.description.rstrip().endswith(']'), spec.name  # the unit


@pytest.mark.parametrize('name, value', [
    ('threshold_fraction', 0.0), ('threshold_fraction', 1.0), ('threshold_fraction', math.nan),
    ('weight_floor_fraction', -0.1), ('weight_floor_fraction', 0.5),
    ('min_contrast', 0.0), ('min_contrast', 300.0),
    ('saturation_level', 0), ('saturation_level', 256), ('saturation_level', 250.5),
    ('min_area_px', 0), ('max_area_px', 3), ('max_area_px', True),
    ('roi_half_size_px', -1), ('margin_px', 0), ('margin_px', 2.0),
])
def test_given_a_bad_value_then_validate_names_the_parameter(name, value):
    config = dataclasses.replace(TrackerConfig(), **{name: value})
    with pytest.raises(ParameterError, match=f'^{name}: '):
        config.validate()
    with pytest.raises(ParameterError, match=f'^{name}: '):
        MarkerTracker(config)


def test_from_params_converts_ignores_other_names_and_validates():
    config = TrackerConfig.from_params({'min_area_px': 6.0, 'margin_px': 3, 'other': 'x'})
    assert config.min_area_px == 6 and isinstance(config.min_area_px, int)
    assert config.margin_px == 3 and config.threshold_fraction == 0.5
    assert TrackerConfig.from_params(config.as_params()) == config
    with pytest.raises(ParameterError, match='^min_contrast: '):
        TrackerConfig.from_params({'min_contrast': 'bright'})


def test_a_new_config_changes_the_thresholds_and_keeps_the_track():
    r = renderer(noise_std=0.0)
    tracker = MarkerTracker()
    assert tracker.update(r.render((50.0, 50.0))).found
    tracker.config = TrackerConfig(min_contrast=250.0)
    assert tracker.tracking
    assert lost(tracker.update(r.render((50.0, 50.0))), NO_MARKER)
    with pytest.raises(ParameterError):
        tracker.config = TrackerConfig(min_area_px=10, max_area_px=5)


def test_vision_yaml_gives_the_tracker_its_defaults():
    values = load_params_file(ROOT / 'config' / 'vision.yaml', 'tracker')
    assert TrackerConfig.from_params(values) == TrackerConfig()
    assert set(TrackerConfig().as_params()) <= set(values)


def test_the_tracker_imports_without_ros():
    code = ('import sys; sys.modules["rclpy"] = None; '
            'import pprobot_vision.tracker as t; print(t.MarkerTracker().config.margin_px)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '2'
