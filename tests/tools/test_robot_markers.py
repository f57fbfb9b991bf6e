"""robot_markers: the drawn geometry is the core's forward kinematics, and what the writer sends
is what rclpy would serialize."""

import numpy as np
import pytest
from visualization_msgs.msg import Marker, MarkerArray

from pprobot_model import Rig, fk, ik, project
from pprobot_model.mechanism import mechanism_drawing
from pprobot_tools.robot_markers import make_marker_array, marker_points


@pytest.fixture(scope='module')
def rig():
    return Rig.default()


def test_marker_geometry_is_the_forward_kinematics(rig):
    theta = ik(rig, (0.02, 0.03))
    d = mechanism_drawing(rig, theta, set_point_px=(80.0, 48.0))
    array = make_marker_array(d, 123_456_789)
    assert {m.header.frame_id for m in array.markers} == {'pprobot_base'}
    ids = [(m.ns, m.id) for m in array.markers]
    assert len(ids) == len(set(ids))
    np.testing.assert_allclose(marker_points(array, 'end_effector')[0, :2], fk(rig, theta), atol=1e-12)
    legs = marker_points(array, 'proximal_links').reshape(3, 2, 3)
    np.testing.assert_allclose(legs[:, 0, :2], rig.base, atol=1e-12)
    np.testing.assert_allclose(legs[:, 1, :2] - legs[:, 0, :2],
                               rig.L * np.stack([np.cos(theta), np.sin(theta)], axis=1), atol=1e-12)
    distal = marker_points(array, 'distal_links').reshape(3, 2, 3)
    np.testing.assert_allclose(distal[:, 1, :2], np.tile(fk(rig, theta), (3, 1)), atol=1e-12)
    np.testing.assert_allclose(project(rig, marker_points(array, 'set_point')[0, :2]), (80, 48), atol=1e-9)
    # no tracked pixel yet: that marker is deleted, not left stale
    tracked = [m for m in array.markers if m.ns == 'tracked']
    assert len(tracked) == 1 and tracked[0].action == Marker.DELETE
    fov = marker_points(array, 'camera_fov')[:, :2]
    np.testing.assert_allclose(project(rig, fov[:4]), [[-0.5, -0.5], [127.5, -0.5], [127.5, 127.5],
                                                       [-0.5, 127.5]], atol=1e-9)


def test_plot_marker_array_renders_the_markers(rig, tmp_path):
    from PIL import Image

    from pprobot_tools.robot_markers import plot_marker_array

    d = mechanism_drawing(rig, ik(rig, (0.0, 0.02)), set_point_px=(70.0, 60.0))
    path = plot_marker_array(make_marker_array(d, 0), tmp_path / 'markers.png', 'markers')
    with Image.open(path) as png:
        pixels = np.asarray(png.convert('RGB'))
    # the proximal links' blue is in the picture
    blue = np.all(np.abs(pixels.astype(int) - (31, 89, 204)) < 40, axis=2)
    assert blue.sum() > 100


def test_the_writer_serializes_what_rclpy_would(rig):
    from rclpy.serialization import deserialize_message, serialize_message

    from pprobot_tools.robot_markers import MarkerArrayWriter

    writer = MarkerArrayWriter()
    for X, sp, tr in (((0.01, 0.03), (80, 48), (70, 60)), ((0.0, 0.02), None, None),
                      ((0.02, 0.0), (60, 60), None), ((-0.01, 0.01), (81.5, 47.25), (70.1, 60.3))):
        d = mechanism_drawing(rig, ik(rig, X), None, sp, tr)
        stamp = 1_797_339_878_270_664_214
        ours = deserialize_message(writer.serialize(d, stamp), MarkerArray)
        # (float32 colours round-trip through CDR: compare both after it)
        theirs = deserialize_message(serialize_message(make_marker_array(d, stamp)), MarkerArray)
        assert ours == theirs
        np.testing.assert_allclose(marker_points(ours, 'end_effector')[0, :2], X, atol=1e-12)
