"""The drawing of the mechanism equals the core's kinematics and camera model."""
import math

import numpy as np
import pytest

from pprobot_model import Rig, fk, ik, project
from pprobot_model.mechanism import camera_frame, field_of_view, image_axes, mechanism_drawing


@pytest.fixture(scope='module')
def rig():
    return Rig.default()


@pytest.mark.parametrize('X', [(0.0, 0.02), (0.03, -0.01), (-0.02, 0.05)])
def test_given_ik_angles_when_drawn_then_legs_close_at_fk(rig, X):
    theta = ik(rig, X)
    d = mechanism_drawing(rig, theta)
    np.testing.assert_allclose(d.end_effector, fk(rig, theta), atol=1e-12)
    np.testing.assert_allclose(d.end_effector, X, atol=1e-12)
    np.testing.assert_allclose(d.distal_ends, np.tile(X, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(d.elbows - d.base, axis=1), rig.L, atol=1e-12)
    np.testing.assert_allclose(d.base, rig.base)
    assert d.closure_error_m < 1e-12


def test_given_wrong_passive_angles_then_the_drawing_does_not_close(rig):
    theta = ik(rig, (0.0, 0.02))
    d = mechanism_drawing(rig, theta, alpha=np.array([-1.0, -1.0, -1.0]))
    assert d.closure_error_m > 0.01


def test_set_point_and_tracked_are_unprojected_pixels(rig):
    d = mechanism_drawing(rig, ik(rig, (0.0, 0.02)), set_point_px=(80.0, 48.0),
                          tracked_px=(64.0, 64.0))
    np.testing.assert_allclose(project(rig, d.set_point), (80.0, 48.0), atol=1e-9)
    np.testing.assert_allclose(project(rig, d.tracked), (64.0, 64.0), atol=1e-9)
    blank = mechanism_drawing(rig, ik(rig, (0.0, 0.02)), set_point_px=(math.nan, 1.0))
    assert blank.set_point is None and blank.tracked is None


@pytest.mark.parametrize('beta', [0.0, 0.3])
def test_field_of_view_and_axes_project_to_the_image_edges(rig, beta):
    r = rig.replace(camera__rotation_rad=beta)
    corners = project(r, field_of_view(r))
    np.testing.assert_allclose(corners, [[-0.5, -0.5], [127.5, -0.5], [127.5, 127.5], [-0.5, 127.5]],
                               atol=1e-9)
    o, ex, ey = project(r, image_axes(r, 32.0))
    np.testing.assert_allclose(ex - o, (32.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(ey - o, (0.0, 32.0), atol=1e-9)
    origin, axes = camera_frame(r, 0.3)
    # the optical axis z_c goes from the camera through O on the plane
    np.testing.assert_allclose(origin + 0.3 * axes[2], (*r['camera.optical_axis_m'], 0.0), atol=1e-12)
    # eta*h > 0 and the row growing along +y make z_c = +z: the camera is drawn under the plane
    assert origin[2] == pytest.approx(-0.3)
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-12)
    # x_c is the direction in which the column grows
    step = project(r, origin[:2] + 1e-3 * axes[0, :2]) - project(r, origin[:2])
    assert step[0] > 0 and abs(step[1]) < 1e-9


def test_bad_angles_are_refused(rig):
    with pytest.raises(ValueError, match='theta'):
        mechanism_drawing(rig, [0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match='alpha'):
        mechanism_drawing(rig, ik(rig, (0.0, 0.02)), alpha=[0.0, 0.0])
    with pytest.raises(ValueError, match='camera_height_m'):
        camera_frame(rig, 0.0)
