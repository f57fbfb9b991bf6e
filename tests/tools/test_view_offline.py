"""pprobot view without a graph: the rate gate, the loopback check, bad arguments, and a bag
served with its timing (markers drawn from its joint states), seen by a Foxglove client."""
import asyncio
import json
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray

from pprobot_interfaces.contract import ALL_JOINTS, END_EFFECTOR_PX, JOINT_STATES_ABSOLUTE, TOPICS
from pprobot_interfaces import make_joint_state, pixel_to_point
from pprobot_model import Rig, fk, ik, passive_angles
from pprobot_tools.bagfile import CheckpointWriter, msgdef_of, msgtype_of, qos_to_bag
from pprobot_tools.robot_markers import marker_points
from pprobot_tools.view import RateGate, is_loopback

websockets = pytest.importorskip('websockets')

PPROBOT = str(Path(sys.executable).parent / 'pprobot')


def test_rate_gate_passes_at_most_one_sample_per_period():
    gate = RateGate(100.0)
    t = np.arange(0, 1_000_000_000, 500_000)            # 2 kHz for 1 s
    passed = [int(x) for x in t if gate.due(int(x))]
    assert len(passed) == 100
    assert np.all(np.diff(passed) >= 10_000_000)
    late = RateGate(100.0)
    assert late.due(0) and late.due(50_000_000) and not late.due(55_000_000)  # no burst after a gap
    with pytest.raises(ValueError, match='> 0'):
        RateGate(0.0)


@pytest.mark.parametrize('host, loop', [('127.0.0.1', True), ('localhost', True), ('::1', True),
                                        ('0.0.0.0', False), ('192.168.1.5', False), ('rig', False)])
def test_is_loopback(host, loop):
    assert is_loopback(host) is loop


@pytest.mark.parametrize('args, name', [(['--port', '70000'], '--port'),
                                        (['--stream-rate-hz', '-1'], '--stream-rate-hz'),
                                        (['--bag', '/nonexistent/bag'], '--bag')])
def test_bad_arguments_exit_2_naming_them(args, name):
    r = subprocess.run([PPROBOT, 'view', *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and name in r.stderr, r.stderr


def _write_bag(bag: Path, rig, duration_s: float = 2.0):
    writer = CheckpointWriter(bag, 'mcap')
    writer.open()
    conns = {}
    for name in (JOINT_STATES_ABSOLUTE, END_EFFECTOR_PX):
        spec = TOPICS[name]
        msgtype = msgtype_of(spec.msg_type)
        msgdef, digest = msgdef_of(msgtype)
        conns[name] = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef, rihs01=digest,
                                            offered_qos_profiles=[qos_to_bag(spec.qos)])
    t0 = 1_800_000_000 * 10**9
    rows, thetas = [], []
    for k in range(int(duration_s / 0.015)):
        t = t0 + k * 15_000_000
        X = np.array([0.01 * np.sin(k * 0.05), 0.02])
        theta = ik(rig, X)
        thetas.append(theta)
        rows.append((t, JOINT_STATES_ABSOLUTE, make_joint_state(
            t, ALL_JOINTS, position=np.concatenate([theta, passive_angles(rig, theta, X)]))))
    for k in range(int(duration_s / 0.005)):
        t = t0 + k * 5_000_000
        rows.append((t, END_EFFECTOR_PX, pixel_to_point((64.0 + k * 0.01, 64.0), t)))
    rows.sort(key=lambda r: r[0])
    for t, name, msg in rows:
        writer.write(conns[name], t, serialize_message(msg))
    writer.close()
    return np.array(thetas)


async def _receive(port: int, seconds: float) -> dict:
    got: dict = {}
    subs = {}
    async with websockets.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                                  max_size=None) as ws:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg['op'] == 'advertise':
                    for ch in msg['channels']:
                        subs[len(subs) + 1] = ch['topic']
                        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                            {'id': len(subs), 'channelId': ch['id']}]}))
            elif raw[0] == 1:
                sid, stamp = struct.unpack_from('<IQ', raw, 1)
                got.setdefault(subs[sid], []).append((stamp, raw[13:]))
    return got


def test_given_a_bag_when_served_on_any_host_then_a_warning_and_its_messages_with_markers(tmp_path):
    rig = Rig.default()
    bag = tmp_path / 'bag'
    thetas = _write_bag(bag, rig)
    proc = subprocess.Popen([PPROBOT, 'view', '--bag', str(bag), '--host', '0.0.0.0', '--port', '0',
                             '--loop'], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        line = proc.stdout.readline()
        port = int(re.search(r':(\d+) \(read-only', line).group(1))
        got = asyncio.run(_receive(port, 2.5))
    finally:
        proc.send_signal(2)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert 'WARNING' in err and '0.0.0.0' in err
    pixels = got['/pprobot/end_effector_px']
    # 200 Hz in the bag, bounded to 100 Hz; log times are the bag's, spaced as recorded
    stamps = np.array([s for s, _ in pixels])
    assert len(pixels) >= 100 and np.all(np.diff(stamps)[np.diff(stamps) > 0] >= 10_000_000)
    arrays = [deserialize_message(d, MarkerArray) for _, d in got['/pprobot/robot_markers']]
    assert len(arrays) >= 30
    for a in arrays:
        legs = marker_points(a, 'proximal_links')[:, :2].reshape(3, 2, 2)
        theta = np.arctan2(legs[:, 1, 1] - legs[:, 0, 1], legs[:, 1, 0] - legs[:, 0, 0])
        assert np.min(np.max(np.abs(thetas - theta), axis=1)) < 1e-9
        np.testing.assert_allclose(marker_points(a, 'end_effector')[0, :2], fk(rig, theta), atol=1e-9)


def test_a_port_in_use_exits_2_naming_it():
    import socket

    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([PPROBOT, 'view', '--port', str(port)], capture_output=True, text=True,
                           timeout=60)
    assert r.returncode == 2 and f'--port {port}' in r.stderr, r.stderr
