"""``pprobot view`` on a running graph, seen by a client speaking the Foxglove WebSocket protocol.

The graph (plant, tracker, controller, reference and robot_markers_node, each in its own
process on the module's ROS domain) runs the paper's experiment; ``pprobot view --port 0``
serves it.  The client (``websockets``, subprotocol ``foxglove.sdk.v1``) checks the channel
advertisements and their ros2msg schemas, subscribes, decodes the CDR payloads with rclpy's
deserializer and compares them with what a probe on the same domain received from the graph;
then it tries to publish on ``motor_torques`` and to set parameters, and is refused.
"""
import asyncio
import json
import math
import re
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image, JointState
from visualization_msgs.msg import MarkerArray

from pprobot_interfaces import (ACTIVE_JOINTS, END_EFFECTOR_PX, JOINT_STATES_ABSOLUTE,
                                REFERENCE_PX, latched_qos)
from pprobot_model import Rig, fk, project
from pprobot_tools.bagfile import msgdef_of
from pprobot_tools.robot_markers import marker_points

websockets = pytest.importorskip('websockets')

pytestmark = pytest.mark.node

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
EXPERIMENT = CONFIG / 'experiments' / 'paper.yaml'
SUBPROTOCOL = 'foxglove.sdk.v1'
EXPECTED = {
    '/pprobot/camera/image_raw': 'sensor_msgs/msg/Image',
    '/pprobot/end_effector_px': 'geometry_msgs/msg/PointStamped',
    '/pprobot/reference_px': 'geometry_msgs/msg/PointStamped',
    '/pprobot/motor_torques': 'sensor_msgs/msg/JointState',
    '/pprobot/robot_markers': 'visualization_msgs/msg/MarkerArray',
    '/pprobot/joint_states_absolute': 'sensor_msgs/msg/JointState',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
CLASSES = {'/pprobot/end_effector_px': PointStamped, '/pprobot/robot_markers': MarkerArray,
           '/pprobot/camera/image_raw': Image, '/pprobot/motor_torques': JointState,
           '/pprobot/reference_px': PointStamped}


def _args(exe, *files, params=()):
    out = [exe, '--ros-args']
    for f in files:
        out += ['--params-file', str(f)]
    for p in params:
        out += ['-p', p]
    return out


@pytest.fixture(scope='module')
def graph(module_node_procs, module_ros_probe):
    """The running graph, the viewer's port and a probe collecting what the graph publishes."""
    probe = module_ros_probe()
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.BEST_EFFORT)
    seen = {
        'pixels': probe.collect(PointStamped, END_EFFECTOR_PX, deep),
        'absolute': probe.collect(JointState, JOINT_STATES_ABSOLUTE, deep),
        'reference': probe.collect(PointStamped, REFERENCE_PX, latched_qos()),
    }
    base = [CONFIG / f for f in ('rig.yaml', 'plant.yaml', 'controller.yaml', 'reference.yaml',
                                 'vision.yaml')] + [EXPERIMENT]
    for exe, params in (('controller_node', ['check_gains_at_start:=false']), ('plant_node', []),
                        ('tracker_node', []), ('reference_node', []), ('robot_markers_node', [])):
        module_node_procs(_args(exe, *base, params=params), name=exe)
    viewer = module_node_procs(['pprobot', 'view', '--port', '0'], name='viewer')
    port = []

    def serving():
        m = re.search(r'ws://127\.0\.0\.1:(\d+)', module_node_procs.log(viewer, 'stdout'))
        if m:
            port.append(int(m.group(1)))
        return bool(port) or viewer.poll() is not None

    assert probe.spin_until(serving, 60.0) and port, module_node_procs.log(viewer)
    assert probe.wait_for_messages(seen['pixels'], 200, timeout_s=20.0), 'the graph does not run'
    return {'probe': probe, 'port': port[0], 'seen': seen, 'procs': module_node_procs,
            'viewer': viewer}


async def _session(port, listen_s, topics, actions=None, enough=None):
    """Connect, collect the advertisements, subscribe ``topics``, receive for ``listen_s``
    (or until ``enough(out)``); ``actions(ws, channels)`` (a coroutine) runs after the
    subscriptions.  ``out['listened_s']`` is the time from the subscriptions to the end."""
    out = {'server_info': None, 'channels': {}, 'messages': {}, 'status': []}
    async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL],
                                  max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        subs = {}
        t_end = t_sub = None
        while t_end is None or time.monotonic() < t_end:
            if t_end is not None and enough is not None and enough(out):
                break
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                raw = None
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg['op'] == 'serverInfo':
                    out['server_info'] = msg
                elif msg['op'] == 'advertise':
                    for ch in msg['channels']:
                        out['channels'][ch['topic']] = ch
                elif msg['op'] == 'status':
                    out['status'].append(msg)
            elif raw is not None and raw[0] == 0x01:          # MessageData
                sub_id, stamp = struct.unpack_from('<IQ', raw, 1)
                out['messages'].setdefault(subs[sub_id], []).append((stamp, raw[13:]))
            if t_end is None and set(EXPECTED) <= set(out['channels']):
                for k, topic in enumerate(topics):
                    subs[k + 1] = topic
                    await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                        {'id': k + 1, 'channelId': out['channels'][topic]['id']}]}))
                if actions is not None:
                    await actions(ws, out['channels'])
                t_sub = time.monotonic()
                t_end = t_sub + listen_s
        out['listened_s'] = time.monotonic() - t_sub
    return out


def _client(graph, listen_s, topics, actions=None, enough=None):
    """Run a session in a thread while the probe spins; returns its result."""
    result = {}

    def target():
        try:
            result['out'] = asyncio.run(asyncio.wait_for(
                _session(graph['port'], listen_s, topics, actions, enough), listen_s + 20.0))
        except BaseException as exc:  # reported by the test, not lost in the thread
            result['error'] = exc

    thread = threading.Thread(target=target)
    thread.start()
    graph['probe'].spin_until(lambda: not thread.is_alive(), listen_s + 30.0)
    thread.join()
    if 'error' in result:
        raise result['error']
    return result['out']


def test_given_a_client_then_channels_are_advertised_with_full_ros2msg_schemas(graph):
    out = _client(graph, 0.2, [])
    info = out['server_info']
    assert info is not None and info['capabilities'] == []
    for topic, msgtype in EXPECTED.items():
        ch = out['channels'][topic]
        assert (ch['encoding'], ch['schemaEncoding'], ch['schemaName']) == ('cdr', 'ros2msg', msgtype)
        assert ch['schema'] == msgdef_of(msgtype)[0]
    # dependency-complete: the Marker definition and what it uses are in MarkerArray's schema
    schema = out['channels']['/pprobot/robot_markers']['schema']
    for dep in ('MSG: visualization_msgs/Marker', 'MSG: geometry_msgs/Pose', 'MSG: std_msgs/ColorRGBA',
                'MSG: builtin_interfaces/Duration'):
        assert dep in schema


def test_given_a_subscription_then_pixels_and_markers_decode_and_match_the_graph(graph):
    def span_s(items):
        return (items[-1][0] - items[0][0]) / 1e9 if len(items) > 1 else 0.0

    def enough(out):      # >= 1.2 s of pixels and markers (log times), however loaded the host
        m = out['messages']
        return all(span_s(m.get(t, [])) >= 1.2 and len(m[t]) >= n for t, n in (
            ('/pprobot/end_effector_px', 50), ('/pprobot/robot_markers', 20)))

    out = _client(graph, 10.0, ['/pprobot/end_effector_px', '/pprobot/robot_markers',
                                '/pprobot/camera/image_raw', '/pprobot/motor_torques'],
                  enough=enough)
    msgs = out['messages']
    listen_s = out['listened_s']
    # pixels: >= 1 s of them, each equal to one the graph published (same stamp, same value)
    pixels = [deserialize_message(data, PointStamped) for _, data in msgs['/pprobot/end_effector_px']]
    stamps = [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in pixels]
    assert (max(stamps) - min(stamps)) / 1e9 >= 1.0, len(pixels)

    def stamp_of(m):
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec

    # the probe takes what is queued for it up to the viewer's last pixel (a loaded host lags)
    seen = graph['seen']
    graph['probe'].spin_until(lambda: seen['pixels'] and stamp_of(seen['pixels'][-1]) >= max(stamps)
                              and len(seen['absolute']) and stamp_of(seen['absolute'][-1]) >=
                              max(stamps) - 20_000_000, 10.0)
    graph_px = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: (m.point.x, m.point.y)
                for m in graph['seen']['pixels']}
    matched = [s for s, p in zip(stamps, pixels) if graph_px.get(s) == (p.point.x, p.point.y)]
    assert len(matched) >= 0.9 * len(pixels), (
        len(matched), len(pixels), min(stamps), max(stamps), len(seen['pixels']),
        sorted(graph_px)[:1] + sorted(graph_px)[-1:], [(p.point.x, p.point.y) for p in pixels[:2]],
        [graph_px.get(s) for s in stamps[:2]])
    # the rate bound holds: <= 100 Hz plus one sample of slack
    assert len(pixels) <= 100 * (max(stamps) - min(stamps)) / 1e9 + 2
    # images <= 30 Hz, torques <= 100 Hz over the listening time
    span = listen_s + 0.5
    assert 0 < len(msgs['/pprobot/camera/image_raw']) <= 30 * span
    assert 0 < len(msgs['/pprobot/motor_torques']) <= 100 * span
    torques = deserialize_message(msgs['/pprobot/motor_torques'][-1][1], JointState)
    assert list(torques.name) == list(ACTIVE_JOINTS) and all(map(math.isfinite, torques.effort))
    # markers: >= 1 s of them at ~30 Hz; the end effector is the core's FK of the drawn legs, and
    # those legs are the graph's absolute joint states
    rig = Rig.default()
    arrays = [deserialize_message(data, MarkerArray) for _, data in msgs['/pprobot/robot_markers']]
    marker_stamps = [a.markers[0].header.stamp.sec + a.markers[0].header.stamp.nanosec / 1e9
                     for a in arrays]
    assert max(marker_stamps) - min(marker_stamps) >= 1.0 and len(arrays) >= 20
    thetas = np.array([m.position[:3] for m in graph['seen']['absolute']])
    refs = np.array([(m.point.x, m.point.y) for m in graph['seen']['reference']])
    from_graph = 0
    for a in arrays:
        assert all(m.header.frame_id == 'pprobot_base' for m in a.markers)
        legs = marker_points(a, 'proximal_links')[:, :2].reshape(3, 2, 2)
        theta = np.arctan2(legs[:, 1, 1] - legs[:, 0, 1], legs[:, 1, 0] - legs[:, 0, 0])
        np.testing.assert_allclose(marker_points(a, 'end_effector')[0, :2], fk(rig, theta), atol=1e-9)
        from_graph += np.min(np.max(np.abs(thetas - theta), axis=1)) < 1e-9
        set_point_px = project(rig, marker_points(a, 'set_point')[0, :2])
        assert np.min(np.max(np.abs(refs - set_point_px), axis=1)) < 1e-6
    # the probe may miss a best-effort sample the markers node drew from (a few per cent on an
    # idle host; a third of them with a load average of 20 on 2 cores)
    assert from_graph >= 0.5 * len(arrays), (from_graph, len(arrays))


def test_given_a_client_that_publishes_or_sets_parameters_then_it_is_refused(graph):
    torque = JointState(name=list(ACTIVE_JOINTS), effort=[2.0, 2.0, 2.0])

    async def attack(ws, channels):
        await ws.send(json.dumps({'op': 'advertise', 'channels': [{
            'id': 1, 'topic': '/pprobot/motor_torques', 'encoding': 'cdr',
            'schemaName': 'sensor_msgs/msg/JointState', 'schemaEncoding': 'ros2msg',
            'schema': msgdef_of('sensor_msgs/msg/JointState')[0]}]}))
        for _ in range(20):
            await ws.send(b'\x01' + struct.pack('<I', 1) + serialize_message(torque))
        await ws.send(json.dumps({'op': 'setParameters', 'id': 'p1',
                                  'parameters': [{'name': '/pprobot/controller:kp', 'value': [9, 9]}]}))
        await ws.send(json.dumps({'op': 'getParameters', 'id': 'p2', 'parameterNames': []}))
        await ws.send(json.dumps({'op': 'callService', 'serviceId': 1, 'callId': 1,
                                  'encoding': 'cdr', 'payload': ''}))

    out = _client(graph, 1.0, [], attack)
    errors = [s['message'] for s in out['status'] if s['level'] == 2]
    assert any('clientPublish' in m for m in errors), out['status']
    assert sum('parameters' in m for m in errors) >= 2, out['status']
    node = graph['probe'].node
    publishers = node.get_publishers_info_by_topic('/pprobot/motor_torques')
    assert [p.node_name for p in publishers] == ['controller']
    own = [name for name, _ in node.get_publisher_names_and_types_by_node('viewer', '/pprobot')
           if name not in ('/rosout', '/parameter_events')]
    assert own == []
    assert node.get_service_names_and_types_by_node('viewer', '/pprobot') == []
    assert graph['viewer'].poll() is None, graph['procs'].log(graph['viewer'])
