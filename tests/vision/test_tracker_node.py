"""tracker_node in its own process: images in, pixels out, rejections, diagnostics, parameters."""

import time
from pathlib import Path

import pytest

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import Image

from pprobot_interfaces.contract import (
    CAMERA_FRAME, CAMERA_IMAGE, DIAGNOSTICS, END_EFFECTOR_PX, TRACKER_NODE, diagnostics_qos,
    sensor_qos,
)
from pprobot_interfaces import array_to_image, diagnostic_name, stamp_to_ns
from pprobot_model.camera import MarkerRenderer
from pprobot_model.rig import Rig

pytestmark = pytest.mark.node

ROOT = Path(__file__).resolve().parents[2]
VISION_YAML = ROOT / 'config' / 'vision.yaml'
STATUS_NAME = diagnostic_name(TRACKER_NODE, 'tracking')


@pytest.fixture(scope='module')
def render():
    """``render(Xi) -> uint8 (128, 128)``: the plant's marker image (default noise and blur)."""
    return MarkerRenderer(Rig.default(), seed=11).render


class Harness:
    """A started tracker_node and a probe wired to its topics (images out, pixels and
    diagnostics in)."""

    def __init__(self, node_procs, ros_probe, *extra_args):
        self.procs = node_procs
        self.seen = []
        self.proc = node_procs(['tracker_node', '--ros-args', '--params-file', VISION_YAML,
                                '-p', 'diagnostics_period_s:=0.2', *extra_args],
                               name='tracker')
        self.probe = ros_probe()
        self.points = self.probe.collect(PointStamped, END_EFFECTOR_PX, sensor_qos())
        self.diagnostics = self.probe.collect(DiagnosticArray, DIAGNOSTICS, diagnostics_qos())
        self.images = self.probe.publisher(Image, CAMERA_IMAGE, sensor_qos())
        matched = (self.probe.wait_for_match(self.images)
                   and self.probe.wait_for_match(self.probe.subscription_of(self.points)))
        assert matched, self.stderr()

    def stderr(self):
        return self.procs.log(self.proc, 'stderr')

    def publish(self, pixels, stamp_ns=None):
        """Publish one image; return its stamp (ns)."""
        stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
        self.images.publish(array_to_image(pixels, stamp_ns))
        return stamp_ns

    def publish_until_point(self, pixels_of, timeout_s=5.0, after_ns=0):
        """Publish ``pixels_of(k)`` every 20 ms until a point stamped later than ``after_ns``
        comes back; return ``{stamp: k}`` of what was sent and that point."""
        sent = {}
        deadline = time.monotonic() + timeout_s
        k = 0
        while time.monotonic() < deadline:
            sent[self.publish(pixels_of(k))] = k
            k += 1
            self.probe.spin_until(lambda: False, 0.02)
            fresh = [p for p in self.points if stamp_to_ns(p.header.stamp) > after_ns]
            if fresh:
                return sent, fresh[0]
        raise AssertionError(f'no {END_EFFECTOR_PX} within {timeout_s} s\n{self.stderr()}')

    def status_where(self, predicate, timeout_s=5.0):
        """The first tracker status (values as a dict) for which ``predicate`` holds."""
        found = []

        def check():
            while self.diagnostics:
                for status in self.diagnostics.pop(0).status:
                    if status.name == STATUS_NAME:
                        values = {kv.key: kv.value for kv in status.values}
                        self.seen.append(values)
                        if predicate(values):
                            found.append((status, values))
            return bool(found)

        assert self.probe.spin_until(check, timeout_s), (str(self.seen[-1:]), self.stderr())
        return found[0]


@pytest.mark.parametrize('executor', ['events', 'single_threaded'])
def test_given_an_image_then_its_pixel_comes_back_with_the_same_stamp(
        node_procs, ros_probe, render, executor):
    h = Harness(node_procs, ros_probe, '-p', f'executor:={executor}')
    positions = [(40.25 + 0.5 * k, 70.6 - 0.25 * k) for k in range(500)]
    sent, point = h.publish_until_point(lambda k: render(positions[k]))
    stamp = stamp_to_ns(point.header.stamp)
    assert stamp in sent  # copied from one of the images, not the node's clock
    x, y = positions[sent[stamp]]
    assert point.point.x == pytest.approx(x, abs=0.1)
    assert point.point.y == pytest.approx(y, abs=0.1)
    assert point.point.z == 0.0
    assert point.header.frame_id == CAMERA_FRAME
    assert f'({executor} executor)' in h.stderr()


def test_given_bad_images_then_they_are_rejected_counted_and_tracking_goes_on(
        node_procs, ros_probe, render):
    h = Harness(node_procs, ros_probe)
    # a first fix proves the node's reader knows our writer (best effort drops samples of a
    # writer it has not discovered yet, although our writer already sees the reader)
    h.publish_until_point(lambda k: render((30.0, 30.0)))
    _, before = h.status_where(lambda v: int(v['frames']) >= 1)
    frames = before['frames']
    rgb = array_to_image(render((64.0, 64.0)), time.time_ns())
    rgb.encoding = 'rgb8'
    small = array_to_image(render((20.0, 20.0))[:64, :64].copy(), time.time_ns())
    unstamped = array_to_image(render((64.0, 64.0)), 0)
    for _ in range(5):
        h.images.publish(rgb)
        h.images.publish(small)
        h.images.publish(unstamped)
        h.probe.spin_until(lambda: False, 0.01)
    _, values = h.status_where(lambda v: int(v['rejected_total']) >= 15)
    assert values['rejected_wrong_encoding'] == '5'
    assert values['rejected_wrong_size'] == '5'
    assert values['rejected_bad_stamp'] == '5'
    assert values['frames'] == frames
    assert h.proc.poll() is None
    # the warnings are throttled: one per reason
    assert h.stderr().count('wrong_encoding') == 1, h.stderr()
    sent, point = h.publish_until_point(lambda k: render((50.0 + 0.1 * k, 60.0)),
                                          after_ns=stamp_to_ns(h.points[-1].header.stamp))
    assert stamp_to_ns(point.header.stamp) in sent
    assert point.point.x == pytest.approx(50.0, abs=1.0)
    _, values = h.status_where(lambda v: int(v['fixes_published']) > int(frames))
    assert values['rejected_total'] == '15'
    assert float(values['processing_p99_us']) > 0.0


def test_given_the_marker_vanishes_then_no_pixel_until_it_returns(node_procs, ros_probe, render):
    h = Harness(node_procs, ros_probe)
    h.publish_until_point(lambda k: render((60.0, 60.0 + 0.1 * k)))
    blank = render((float('nan'), float('nan')))
    blank_stamps = []
    for _ in range(5):
        blank_stamps.append(h.publish(blank))
        h.probe.spin_until(lambda: False, 0.02)
    h.status_where(lambda v: int(v['lost_no_marker']) >= 5)
    _, point = h.publish_until_point(lambda k: render((80.0, 40.0)), after_ns=blank_stamps[-1])
    assert point.point.x == pytest.approx(80.0, abs=0.1)
    assert not {stamp_to_ns(p.header.stamp) for p in h.points} & set(blank_stamps)
    _, values = h.status_where(lambda v: int(v['reacquisitions']) >= 1)
    assert values['reacquisitions'] == '1' and values['lost_frames'] == '5'


def _set_parameter(probe, name, value):
    client = probe.node.create_client(SetParameters, f'{TRACKER_NODE}/set_parameters')
    assert client.wait_for_service(timeout_sec=5.0)
    kind = ParameterType.PARAMETER_DOUBLE if isinstance(value, float) \
        else ParameterType.PARAMETER_INTEGER
    field = 'double_value' if isinstance(value, float) else 'integer_value'
    request = SetParameters.Request(parameters=[Parameter(
        name=name, value=ParameterValue(type=kind, **{field: value}))])
    future = client.call_async(request)
    assert probe.spin_until(future.done, 5.0)
    return future.result().results[0]


def test_given_a_runtime_change_then_bad_values_are_refused_and_good_ones_applied(
        node_procs, ros_probe, render):
    h = Harness(node_procs, ros_probe)
    h.publish_until_point(lambda k: render((64.0, 64.0)))
    refused = _set_parameter(h.probe, 'threshold_fraction', 0.01)
    assert not refused.successful
    assert refused.reason.startswith('weight_floor_fraction: ')
    refused = _set_parameter(h.probe, 'min_area_px', -1)
    assert not refused.successful and refused.reason.startswith('min_area_px: ')
    # a contrast threshold above the marker's 210 grey levels: every frame is lost
    assert _set_parameter(h.probe, 'min_contrast', 250.0).successful
    dim_stamps = set()
    for _ in range(5):
        dim_stamps.add(h.publish(render((64.0, 64.0))))
        h.probe.spin_until(lambda: False, 0.02)
    h.status_where(lambda v: int(v['lost_no_marker']) >= 5)
    assert not {stamp_to_ns(p.header.stamp) for p in h.points} & dim_stamps


@pytest.mark.parametrize('name, value', [('min_area_px', -3), ('executor', 'fast'),
                                         ('threshold_fraction', 0.01)])
def test_given_a_bad_parameter_file_then_exit_code_2_and_the_name_on_stderr(
        node_procs, tmp_path, name, value):
    params = tmp_path / 'bad.yaml'
    params.write_text(f'/**/tracker:\n  ros__parameters:\n    {name}: {value}\n')
    proc = node_procs(['tracker_node', '--ros-args', '--params-file', VISION_YAML,
                       '--params-file', params], name='tracker')
    assert node_procs.wait(proc, 30.0) == 2
    stderr = node_procs.log(proc, 'stderr')
    expected = 'weight_floor_fraction' if name == 'threshold_fraction' else name
    assert any(line.startswith(f'tracker: {expected}: ') for line in stderr.splitlines()), stderr


def test_given_sigint_then_the_node_exits_cleanly(node_procs, ros_probe):
    h = Harness(node_procs, ros_probe)
    assert node_procs.stop(h.proc) == 0, h.stderr()
    assert 'Traceback' not in h.stderr()
