"""pprobot play: a live subscriber receives the bag's messages, byte for byte, in order, with the
recorded spacing (scaled by --rate); --topics / --exclude / --start-offset select what is sent.

The bag records its publishers as reliable (the player offers each topic's recorded QoS), so
"every message" does not depend on how the host schedules the two processes: a best-effort
stream played on a loaded machine may lose a sample, which is the stream's contract, not the
player's."""
from __future__ import annotations

import time

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from pprobot_interfaces.contract import ACTIVE_JOINTS, GROUND_TRUTH, JOINT_STATES, TOPICS, \
    lockstep_qos
from pprobot_interfaces import make_joint_state, position_to_point
from pprobot_tools.bagfile import CheckpointWriter, msgdef_of, msgtype_of, qos_to_bag

pytestmark = pytest.mark.node

T0_NS = 1_700_000_000 * 10**9
# irregular spacing: 2 ms and 7 ms alternating, 300 messages (about 1.35 s)
GAPS_NS = np.tile([2_000_000, 7_000_000], 150)
JOINT_TIMES_NS = T0_NS + np.concatenate([[0], np.cumsum(GAPS_NS[:-1])])
POINT_TIMES_NS = T0_NS + 1_000_000 + np.arange(0, 1_300_000_000, 100_000_000)


def _write_bag(path):
    """A bag with joint_states at irregular spacing and ground_truth at 10 Hz; returns the
    serialized messages per topic, in order."""
    writer = CheckpointWriter(path, 'mcap')
    writer.open()
    sent = {}
    for name, times, make in (
            (JOINT_STATES, JOINT_TIMES_NS,
             lambda i, t: make_joint_state(int(t), ACTIVE_JOINTS, position=[i, 0.0, 0.0])),
            (GROUND_TRUTH, POINT_TIMES_NS,
             lambda i, t: position_to_point([0.001 * i, 0.0], int(t)))):
        spec = TOPICS[name]
        msgtype = msgtype_of(spec.msg_type)
        msgdef, digest = msgdef_of(msgtype)
        conn = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef, rihs01=digest,
                                     offered_qos_profiles=[qos_to_bag(lockstep_qos())])
        sent[spec.full_name] = []
        for i, t in enumerate(times):
            data = serialize_message(make(i, t))
            writer.write(conn, int(t), data)
            sent[spec.full_name].append(data)
    writer.close()
    return sent


def _take_all(probe, subs, until_s):
    """Take raw messages from ``subs`` (name -> subscription) until ``until_s`` (monotonic) or
    the player process ended; returns name -> list of (DDS receive time ns, bytes)."""
    got = {name: [] for name in subs}
    while time.monotonic() < until_s:
        for name, sub in subs.items():
            while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                got[name].append((taken[1]['received_timestamp'], bytes(taken[0])))
        time.sleep(0.0005)
    return got


def _subscribe(probe, *names):
    qos = lockstep_qos()
    return {TOPICS[n].full_name: probe.node.create_subscription(
        TOPICS[n].msg_type, TOPICS[n].full_name, lambda _: None, qos, raw=True) for n in names}


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_given_a_bag_when_played_then_a_subscriber_gets_every_message_in_order_and_spacing(
        tmp_path, node_procs, ros_probe, rate):
    sent = _write_bag(tmp_path / 'bag')
    probe = ros_probe()
    subs = _subscribe(probe, JOINT_STATES, GROUND_TRUTH)
    player = node_procs(['pprobot', 'play', str(tmp_path / 'bag'), '--rate', str(rate)],
                        name='player')
    deadline = time.monotonic() + 30
    got = {n: [] for n in subs}
    while time.monotonic() < deadline and player.poll() is None:
        for n, items in _take_all(probe, subs, time.monotonic() + 0.2).items():
            got[n] += items
    for n, items in _take_all(probe, subs, time.monotonic() + 0.3).items():
        got[n] += items
    assert node_procs.wait(player, 10) == 0, node_procs.log(player)
    for topic, data in sent.items():
        assert [d for _, d in got[topic]] == data, topic       # all, in order, byte for byte
    recv = np.array([t for t, _ in got[TOPICS[JOINT_STATES].full_name]], dtype=float)
    spacing_err_ms = np.abs(np.diff(recv) - GAPS_NS[:-1] / rate) / 1e6
    # loose bounds (a loaded 2-core machine): the 2 ms / 7 ms pattern must be kept
    assert np.median(spacing_err_ms) < 1.0, np.percentile(spacing_err_ms, [50, 90, 99])
    total = (recv[-1] - recv[0]) / 1e9
    expected = (JOINT_TIMES_NS[-1] - JOINT_TIMES_NS[0]) / 1e9 / rate
    assert abs(total - expected) < 0.05 * expected + 0.02, (total, expected)
    assert 'play: 313 messages' in node_procs.log(player, 'stdout')


def test_given_topic_selection_and_offset_when_played_then_only_those_messages_arrive(
        tmp_path, node_procs, ros_probe):
    sent = _write_bag(tmp_path / 'bag')
    probe = ros_probe()
    subs = _subscribe(probe, JOINT_STATES, GROUND_TRUTH)
    player = node_procs(['pprobot', 'play', str(tmp_path / 'bag'), '--exclude', GROUND_TRUTH,
                         '--start-offset', '0.9', '--rate', '3'], name='player')
    got = {n: [] for n in subs}
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and player.poll() is None:
        for n, items in _take_all(probe, subs, time.monotonic() + 0.2).items():
            got[n] += items
    for n, items in _take_all(probe, subs, time.monotonic() + 0.3).items():
        got[n] += items
    assert node_procs.wait(player, 10) == 0, node_procs.log(player)
    joint = TOPICS[JOINT_STATES].full_name
    first = int(np.searchsorted(JOINT_TIMES_NS, T0_NS + 900_000_000))
    assert [d for _, d in got[joint]] == sent[joint][first:]
    assert got[TOPICS[GROUND_TRUTH].full_name] == []


def test_given_a_topic_not_in_the_bag_when_played_then_exit_2_naming_it(tmp_path, node_procs):
    _write_bag(tmp_path / 'bag')
    player = node_procs(['pprobot', 'play', str(tmp_path / 'bag'), '--topics', 'no_such'],
                        name='player')
    assert node_procs.wait(player, 30) == 2
    assert '/pprobot/no_such' in node_procs.log(player)
