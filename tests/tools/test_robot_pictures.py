"""robot.png and robot.gif: the GIF has one frame per 1 / frames_per_s of the run's time, at that
rate; the report draws them with the recorded camera images."""
import numpy as np
import pytest
from PIL import Image

from pprobot_model import Rig, project
from pprobot_model.experiment import load_experiment, run_experiment
from pprobot_tools.robot_pictures import (animate_run, bag_images_at, frame_times,
                                          experiment_pictures, plot_robot)

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def rig():
    return Rig.default()


def test_frame_times_cover_the_run_at_the_frame_rate():
    np.testing.assert_allclose(frame_times(0.0, 2.0, 5.0), np.arange(11) / 5.0)
    assert len(frame_times(-0.3, 1.69, 5.0)) == 10
    assert len(frame_times(1.0, 1.0, 5.0)) == 1
    with pytest.raises(ValueError, match='frames_per_s'):
        frame_times(0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match='before it starts'):
        frame_times(1.0, 0.0, 5.0)


def test_given_a_run_when_animated_then_the_gif_has_the_expected_frames(rig, tmp_path):
    t = np.arange(0.0, 3.0 + 1e-9, 0.005)
    X = np.stack([0.01 * np.sin(t), 0.02 + 0.01 * np.cos(t)], axis=1)
    meas = project(rig, X)
    shown = []

    def image_at(t_s, true_px):
        shown.append((t_s, true_px))
        return np.full((128, 128), 40, dtype=np.uint8)

    info = animate_run(tmp_path / 'robot.gif', rig, t, X, t, meas, [0.0, 1.5], [[64, 64], [70, 60]],
                       image_at=image_at, frames_per_s=4.0, mp4=False)
    expected = len(frame_times(0.0, 3.0, 4.0))
    assert expected == 13 and info['frames'] == expected and info['mp4'] is None
    with Image.open(tmp_path / 'robot.gif') as gif:
        assert gif.n_frames == expected
        assert gif.info['duration'] == 250
    # each frame shows the image of its own instant, at the true pixel
    np.testing.assert_allclose([s[0] for s in shown], frame_times(0.0, 3.0, 4.0))
    np.testing.assert_allclose(shown[4][1], project(rig, X[200]), atol=1e-9)


def test_given_an_offline_run_then_robot_png_and_gif_are_written(tmp_path):
    setup = load_experiment(ROOT / 'config' / 'experiments' / 'paper.yaml')
    result = run_experiment(setup, 1.0)
    files, info = experiment_pictures(tmp_path, setup, result, 'paper')
    assert [f.name for f in files[:2]] == ['robot.png', 'robot.gif']
    with Image.open(files[0]) as png:
        assert png.format == 'PNG' and png.size[0] > 500
    assert info['frames'] == len(frame_times(0.0, float(result.t_s[::10][-1]), 5.0))


def test_plot_robot_refuses_a_point_outside_the_workspace(rig, tmp_path):
    with pytest.raises(ValueError, match='outside the workspace'):
        plot_robot(tmp_path / 'robot.png', rig, (0.5, 0.5))


def test_bag_images_at_picks_the_latest_image_before_each_instant(tmp_path):
    from rclpy.serialization import serialize_message

    from pprobot_interfaces.contract import CAMERA_IMAGE, TOPICS
    from pprobot_interfaces import array_to_image
    from pprobot_tools.bagfile import CheckpointWriter, msgdef_of, msgtype_of, qos_to_bag

    bag = tmp_path / 'bag'
    writer = CheckpointWriter(bag, 'mcap')
    writer.open()
    spec = TOPICS[CAMERA_IMAGE]
    msgtype = msgtype_of(spec.msg_type)
    msgdef, digest = msgdef_of(msgtype)
    conn = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef, rihs01=digest,
                                 offered_qos_profiles=[qos_to_bag(spec.qos)])
    t0 = 10**18
    for k in range(10):                               # images at 0, 5, ..., 45 ms, level k
        stamp = t0 + k * 5_000_000
        writer.write(conn, stamp + 5_000_000,
                     serialize_message(array_to_image(np.full((128, 128), k, np.uint8), stamp)))
    writer.close()
    got = bag_images_at(bag, [t0 - 1, t0 + 12_000_000, t0 + 15_000_000, t0 + 10**9])
    assert got[0] is None
    assert [int(g[0, 0]) for g in got[1:]] == [2, 3, 9]
