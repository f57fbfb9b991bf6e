"""Replaying recorded camera images into a fresh tracker_node reproduces the measurements: the
pixels it publishes for ``pprobot play``ed frames are, bit for bit, what the ROS-free
``MarkerTracker`` computes from the same frames (the node adds transport, never arithmetic), and
each is stamped with its frame's exposure stamp."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from pprobot_interfaces.contract import CAMERA_IMAGE, END_EFFECTOR_PX, TOPICS, sensor_qos
from pprobot_interfaces import array_to_image
from pprobot_model.camera import MarkerRenderer
from pprobot_model.params import merge_params_files
from pprobot_model.rig import Rig
from pprobot_tools.bagfile import CheckpointWriter, msgdef_of, msgtype_of, qos_to_bag
from pprobot_vision.tracker import MarkerTracker, TrackerConfig

pytestmark = pytest.mark.node

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
T0_NS = 1_760_000_000 * 10**9
FRAMES = 300                      # 1.5 s of camera at 200 Hz
PERIOD_NS = 5_000_000


def _frames():
    """(stamp ns, image) of a noisy marker on a circle of 12 px radius, as the plant renders it."""
    render = MarkerRenderer(Rig.default(), seed=7).render
    out = []
    for k in range(FRAMES):
        phase = 2 * math.pi * k / 200.0
        xi = (64.0 + 12.0 * math.cos(phase), 60.0 + 12.0 * math.sin(phase))
        out.append((T0_NS + k * PERIOD_NS, render(xi).copy()))
    return out


def _expected(frames):
    """stamp -> (x, y) [px] of the ROS-free tracker with config/vision.yaml, frame after frame."""
    config = TrackerConfig.from_params(merge_params_files([CONFIG / 'vision.yaml'], 'tracker'))
    tracker = MarkerTracker(config)
    out = {}
    for stamp, image in frames:
        result = tracker.update(image)
        if result.found:
            out[stamp] = (result.x_px, result.y_px)
    return out


def _write_bag(path, frames):
    writer = CheckpointWriter(path, 'mcap')
    writer.open()
    spec = TOPICS[CAMERA_IMAGE]
    msgtype = msgtype_of(spec.msg_type)
    msgdef, digest = msgdef_of(msgtype)
    conn = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef, rihs01=digest,
                                 offered_qos_profiles=[qos_to_bag(spec.qos)])
    for stamp, image in frames:
        # recorded 4 ms after the exposure, as the plant releases a frame
        writer.write(conn, stamp + 4_000_000, serialize_message(array_to_image(image, stamp)))
    writer.close()


def test_given_recorded_images_when_replayed_into_a_tracker_then_its_pixels_are_the_offline_ones(
        tmp_path, node_procs, ros_probe):
    frames = _frames()
    expected = _expected(frames)
    assert len(expected) == FRAMES                   # the marker is always in view
    _write_bag(tmp_path / 'bag', frames)
    probe = ros_probe()
    qos = sensor_qos()
    qos.depth = 1000
    spec = TOPICS[END_EFFECTOR_PX]
    got = probe.collect(spec.msg_type, spec.full_name, qos)
    tracker = node_procs(['tracker_node', '--ros-args', '--params-file', CONFIG / 'vision.yaml'],
                         name='tracker')
    assert probe.wait_for_match(probe.subscription_of(got), 1, 15.0), node_procs.log(tracker)
    # the player waits for a subscriber to camera/image_raw: the tracker's
    player = node_procs(['pprobot', 'play', str(tmp_path / 'bag'), '--rate', '0.5'],
                        name='player')
    assert player.wait(timeout=60) == 0, node_procs.log(player)
    probe.spin_until(lambda: len(got) >= FRAMES, 3.0)
    assert node_procs.stop(tracker) == 0
    # best effort: a frame may be lost in transport; every pixel that came is the offline one,
    # stamped with its frame's exposure
    received = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: (m.point.x, m.point.y)
                for m in got}
    assert len(received) >= 0.95 * FRAMES, (len(received), node_procs.log(player))
    assert set(received) <= set(expected)
    differing = {s: (received[s], expected[s]) for s in received if received[s] != expected[s]}
    assert not differing, list(differing.items())[:5]
    assert np.isfinite(np.array(list(received.values()))).all()
