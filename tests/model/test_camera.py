"""Camera model (eq. 30-33) and the synthetic marker image."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_model import MarkerRenderer, Rig, project, rotation, unproject
from pprobot_model.camera import camera_terms, image_velocity, project_xy
from pprobot_model.ensemble_dynamics import PlantArrays
from pprobot_model.plant import Plant

RIG = Rig.default()
NOISELESS = Rig.default(camera__noise_std=0.0)
SETTINGS = settings(max_examples=50, deadline=None)

positions_m = st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)).map(np.array)
betas = st.floats(-math.pi, math.pi)


@SETTINGS
@given(positions_m, betas)
def test_given_a_position_when_projected_and_unprojected_then_it_returns(X, beta):
    rig = RIG.replace(camera__rotation_rad=beta)
    np.testing.assert_allclose(unproject(rig, project(rig, X)), X, atol=1e-14)
    Xi = project(rig, X)
    np.testing.assert_allclose(project(rig, unproject(rig, Xi)), Xi, atol=1e-10)


def test_given_the_optical_axis_then_it_projects_to_the_image_centre_for_any_rotation():
    for beta in (0.0, 0.3, -2.0):
        rig = RIG.replace(camera__rotation_rad=beta)
        np.testing.assert_allclose(project(rig, rig['camera.optical_axis_m']), rig['camera.image_centre_px'],
                                   atol=1e-12)


def test_given_beta_zero_then_a_robot_x_step_is_a_column_step_of_scale_pixels():
    X0 = np.array([0.0, 0.02])
    k = RIG['camera.scale_px_per_m']
    np.testing.assert_allclose(project(RIG, X0 + [0.01, 0.0]) - project(RIG, X0), [0.01 * k, 0.0], atol=1e-12)
    np.testing.assert_allclose(project(RIG, X0 + [0.0, 0.01]) - project(RIG, X0), [0.0, 0.01 * k], atol=1e-12)


def test_given_a_quarter_turn_then_robot_x_maps_to_image_rows():
    rig = RIG.replace(camera__rotation_rad=math.pi / 2)
    d = project(rig, [0.01, 0.02]) - project(rig, [0.0, 0.02])
    np.testing.assert_allclose(d, [0.0, 0.01 * rig['camera.scale_px_per_m']], atol=1e-9)
    np.testing.assert_allclose(rotation(math.pi / 2), [[0.0, -1.0], [1.0, 0.0]], atol=1e-15)


def test_given_many_positions_then_project_is_vectorised_row_by_row():
    rig = RIG.replace(camera__rotation_rad=0.4)
    X = np.array([[0.0, 0.0], [0.01, -0.03], [-0.05, 0.04]])
    np.testing.assert_allclose(project(rig, X), np.array([project(rig, x) for x in X]), rtol=1e-14)
    np.testing.assert_allclose(unproject(rig, project(rig, X)), X, atol=1e-14)


def test_given_any_rotation_then_every_form_of_eq30_gives_the_same_floats():
    # one form of eq. 30: the arrays of project, the floats of project_xy (the plant's exposures)
    # and the ensemble's per-run arrays are the same operations, so the same bits for any beta
    X = np.array([[0.0, 0.0], [0.0123, -0.0311], [-0.05, 0.0407], [0.1, 0.0999]])
    for beta in (0.0, 0.4, -2.0, math.pi / 2):
        rig = RIG.replace(camera__rotation_rad=beta, camera__optical_axis_m=[0.003, -0.011])
        Xi = project(rig, X)
        floats = np.array([project_xy(camera_terms(rig), float(x), float(y)) for x, y in X])
        assert np.array_equal(Xi, floats)
        u, v = PlantArrays.from_rigs([rig] * len(X)).project(X[:, 0], X[:, 1])
        assert np.array_equal(Xi, np.stack([u, v], axis=1))
        plant = Plant(rig)
        plant.state = (X[1, 0], X[1, 1], 0.0, 0.0)
        assert plant.image_px() == tuple(Xi[1])
        # and it is eq. 30 with R(beta) as a matrix (to rounding)
        R = rotation(beta)
        by_matrix = rig['camera.scale_px_per_m'] * (X - rig['camera.optical_axis_m']) @ R.T + rig['camera.image_centre_px']
        np.testing.assert_allclose(Xi, by_matrix, rtol=0, atol=1e-12)


@SETTINGS
@given(positions_m, st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)).map(np.array), betas)
def test_given_a_velocity_then_image_velocity_is_the_time_derivative_of_project(X, Xdot, beta):
    rig = RIG.replace(camera__rotation_rad=beta)
    h = 1e-4
    fd = (project(rig, X + h * Xdot) - project(rig, X - h * Xdot)) / (2 * h)
    np.testing.assert_allclose(image_velocity(rig, Xdot), fd, atol=1e-7)


# --- the marker image ----------------------------------------------------------------------------------
def centroid(img, background):
    w = img.astype(float) - background
    rows, cols = np.indices(w.shape)
    return np.array([(w * cols).sum(), (w * rows).sum()]) / w.sum()


def test_given_the_rig_then_frames_are_uint8_of_the_configured_size():
    img = MarkerRenderer(RIG).render((64.0, 64.0))
    assert img.dtype == np.uint8
    assert img.shape == (RIG['camera.height_px'], RIG['camera.width_px'])
    small = MarkerRenderer(RIG.replace(camera__width_px=40, camera__height_px=30)).render((20.0, 10.0))
    assert small.shape == (30, 40) and small.dtype == np.uint8


def test_given_an_out_array_then_render_writes_into_it():
    out = np.zeros((128, 128), dtype=np.uint8)
    img = MarkerRenderer(NOISELESS).render((30.0, 40.0), out=out)
    assert img is out
    assert out[40, 30] > 200


@SETTINGS
@given(st.floats(12.0, 116.0), st.floats(12.0, 116.0))
def test_given_a_subpixel_position_then_the_noiseless_centroid_is_within_005_px(col, row):
    img = MarkerRenderer(NOISELESS).render((col, row))
    np.testing.assert_allclose(centroid(img, NOISELESS['camera.background_level']), [col, row], atol=0.05)


def test_given_a_marker_then_its_centre_pixel_is_bright_and_the_background_is_the_background_level():
    img = MarkerRenderer(NOISELESS).render((50.0, 70.0))
    assert img[70, 50] == pytest.approx(NOISELESS['camera.marker_level'], abs=30)
    assert img[0, 0] == NOISELESS['camera.background_level']
    assert np.count_nonzero(img != NOISELESS['camera.background_level']) < 150


def test_given_the_same_seed_then_frames_are_identical_and_different_seeds_differ():
    a, b, c = MarkerRenderer(RIG, seed=3), MarkerRenderer(RIG, seed=3), MarkerRenderer(RIG, seed=4)
    assert RIG['camera.noise_std'] > 0.0
    for Xi in ((64.2, 63.7), (10.0, 100.5), (64.2, 63.7)):
        fa, fb, fc = a.render(Xi), b.render(Xi), c.render(Xi)
        np.testing.assert_array_equal(fa, fb)
        assert np.any(fa != fc)


def test_given_reset_then_the_noise_sequence_restarts():
    r = MarkerRenderer(RIG, seed=5)
    first = r.render((64.0, 64.0)).copy()
    second = r.render((64.0, 64.0)).copy()
    assert np.any(first != second), 'consecutive frames must carry fresh noise'
    r.reset()
    np.testing.assert_array_equal(r.render((64.0, 64.0)), first)


def test_given_no_noise_then_every_frame_is_the_same_whatever_the_seed():
    a, b = MarkerRenderer(NOISELESS, seed=1), MarkerRenderer(NOISELESS, seed=2)
    np.testing.assert_array_equal(a.render((33.3, 77.7)), b.render((33.3, 77.7)))


@pytest.mark.parametrize('Xi', [(0.0, 64.0), (-2.0, 64.0), (127.6, 3.0), (64.0, 129.0), (-1.5, -1.5),
                                (200.0, 64.0), (math.nan, 64.0), (64.0, math.inf)])
def test_given_a_marker_partly_or_wholly_outside_then_it_is_clipped_without_error(Xi):
    img = MarkerRenderer(NOISELESS).render(Xi)
    assert img.shape == (128, 128)
    full = MarkerRenderer(NOISELESS.replace(camera__width_px=400, camera__height_px=400))
    if all(math.isfinite(v) for v in Xi):
        # what is visible equals the same marker rendered on a larger sensor, shifted into view
        big = full.render((Xi[0] + 100.0, Xi[1] + 100.0))[100:228, 100:228]
        np.testing.assert_array_equal(img, big)
    else:
        assert np.all(img == NOISELESS['camera.background_level'])


def _numpy_render(renderer: MarkerRenderer, Xi_px, rng) -> np.ndarray:
    """The renderer's image as numpy passes over a float64 frame (its form before the compiled
    ``kernel.marker_cover`` and ``kernel.compose_image``), drawing its noise window from ``rng``
    as the renderer does."""
    r = renderer
    h, w = r.height, r.width
    img = np.full((h, w), float(r.background_level))
    cx, cy = float(Xi_px[0]), float(Xi_px[1])
    if math.isfinite(cx) and math.isfinite(cy) and -r._half < cx < w + r._half \
            and -r._half < cy < h + r._half:
        ci, ri, n = int(round(cx)), int(round(cy)), r._half
        offs = np.arange(-n, n + 1, dtype=np.float64)
        dist = np.sqrt((offs + (ri - cy))[:, None] ** 2 + (offs + (ci - cx))[None, :] ** 2)
        cover = np.clip(r.radius_px + 0.5 - dist, 0.0, 1.0)
        if r._blur_matrix is not None:
            cover = r._blur_matrix @ cover @ r._blur_matrix.T
        r0, r1, c0, c1 = max(ri - n, 0), min(ri + n + 1, h), max(ci - n, 0), min(ci + n + 1, w)
        if r0 < r1 and c0 < c1:
            img[r0:r1, c0:c1] += (r.marker_level - r.background_level) * \
                cover[r0 - (ri - n):r1 - (ri - n), c0 - (ci - n):c1 - (ci - n)]
    if r.noise_std > 0.0:
        off = int(rng.integers(0, len(r._bank) - h * w + 1))
        img += r.noise_std * r._bank[off:off + h * w].reshape(h, w)
    np.clip(img, 0.0, 255.0, out=img)
    np.rint(img, out=img)
    return img.astype(np.uint8)


@pytest.mark.parametrize('overrides', [{}, {'camera__blur_sigma_px': 0.0}, {'camera__noise_std': 0.0},
                                       {'camera__noise_std': 40.0, 'camera__marker_level': 250.0}])
def test_given_any_position_then_the_compiled_composition_is_the_numpy_passes_bit_for_bit(overrides):
    import copy

    rig = RIG.replace(**overrides)
    renderer = MarkerRenderer(rig, seed=5)
    twin = copy.deepcopy(renderer._rng)       # the same noise windows, drawn beside it
    rng = np.random.default_rng(9)
    positions = [(64.5, 64.5), (0.0, 0.0), (-3.7, 60.0), (130.2, 127.9), (math.nan, 3.0), (-50.0, 10.0)]
    positions += [tuple(p) for p in rng.uniform(-8.0, 136.0, (300, 2))]
    for Xi in positions:
        assert np.array_equal(renderer.render(Xi), _numpy_render(renderer, Xi, twin)), Xi


@pytest.mark.parametrize('blur_sigma_px', [0.0, 0.5, 1.7])
def test_given_any_offset_then_the_compiled_marker_patch_is_numpys(blur_sigma_px):
    from pprobot_model.kernel import marker_cover

    r = MarkerRenderer(RIG.replace(camera__blur_sigma_px=blur_sigma_px))
    n = r._half
    offs = np.arange(-n, n + 1, dtype=np.float64)
    for dc, dr in np.random.default_rng(2).uniform(-0.5, 0.5, (200, 2)):
        want = np.clip(r.radius_px + 0.5 - np.sqrt((offs + dr)[:, None] ** 2 + (offs + dc)[None, :] ** 2),
                       0.0, 1.0)
        got = np.empty_like(want)
        marker_cover(got, dc, dr, r.radius_px + 0.5, r._blur, np.empty_like(want))
        if r._blur_matrix is None:
            assert np.array_equal(got, want)           # the same operations: the same floats
        else:                                          # summed in index order, not the BLAS's
            np.testing.assert_allclose(got, r._blur_matrix @ want @ r._blur_matrix.T,
                                       rtol=0.0, atol=1e-15)


def test_given_an_out_array_of_another_shape_then_render_refuses():
    renderer = MarkerRenderer(Rig.default())
    with pytest.raises(ValueError, match='uint8'):
        renderer.render((10.0, 10.0), np.empty((4, 4), dtype=np.uint8))
