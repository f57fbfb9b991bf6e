"""Bags that every common reader opens: a bag recorded from the (synthetic) graph is decoded whole
by rosbags' strict AnyReader, mcap_ros2 and rclpy, mcap and sqlite3, with the same values
message by message; a bag written as the recorder wrote it before the cut (rclpy's padded
bytes) decodes to exactly the same values as the same messages cut."""
from __future__ import annotations

import json
import re
import sys

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from pprobot_interfaces.contract import TOPICS
from pprobot_tools.bagcheck import decode_counts, iter_decoded, plain, readers_for
from pprobot_tools.bagfile import CheckpointWriter, msgdef_of, msgtype_of, open_reader, \
    qos_to_bag
from pprobot_tools.canonical import canonicalize
from pprobot_tools.synthetic import template_messages

SYNTHETIC = [sys.executable, '-m', 'pprobot_tools.synthetic']
T0_NS = 1_760_000_000 * 10**9


def _decoded(bag, skip=()) -> dict:
    """reader -> list of (topic, log time, plain message), in each reader's order sorted by
    (log time, topic) so the readers line up."""
    out = {}
    for reader in readers_for(bag):
        if reader in skip:
            continue
        rows = [(topic, t_ns, plain(msg)) for topic, t_ns, msg in iter_decoded(bag, reader)]
        rows.sort(key=lambda r: (r[1], r[0]))
        out[reader] = rows
    return out


def _bag_count(bag) -> dict:
    reader = open_reader(bag)
    try:
        counts = {}
        for conn, _, _ in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        return counts
    finally:
        reader.close()


def _write_bag(path, storage, cut: bool, n: int = 40):
    """Every contract topic's template, ``n`` times with other stamps and values, written with
    rclpy's bytes (as before the cut) or cut."""
    writer = CheckpointWriter(path, storage)
    writer.open()
    templates = template_messages()
    conns = {}
    for name in templates:
        spec = TOPICS[name]
        msgtype = msgtype_of(spec.msg_type)
        msgdef, digest = msgdef_of(msgtype)
        conns[name] = (writer.add_connection(spec.full_name, msgtype, msgdef=msgdef,
                                             rihs01=digest,
                                             offered_qos_profiles=[qos_to_bag(spec.qos)]),
                       msgtype)
    for k in range(n):
        for j, (name, msg) in enumerate(templates.items()):
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1_760_000_000 + k, 1000 * j
            if hasattr(msg, 'position') and len(msg.position):
                msg.position = [v + 0.001 for v in msg.position]
            if hasattr(msg, 'effort') and len(msg.effort):
                msg.effort = [v - 0.002 for v in msg.effort]
            if hasattr(msg, 'point'):
                msg.point.x += 0.25
            conn, msgtype = conns[name]
            data = serialize_message(msg)
            writer.write(conn, T0_NS + k * 10**7 + j, canonicalize(data, msgtype) if cut
                         else data)
    writer.close()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_given_the_same_messages_before_and_after_the_cut_then_every_reader_decodes_the_same(
        tmp_path, storage):
    before, after = tmp_path / 'before', tmp_path / 'after'
    _write_bag(before, storage, cut=False)
    _write_bag(after, storage, cut=True)
    old, new = _decoded(before, skip=('rosbags',)), _decoded(after)
    # rosbags' strict reader refuses rclpy's JointState as it was recorded before the cut
    counts_before = decode_counts(before)['rosbags']
    assert set(counts_before['failed']) == {
        '/pprobot/joint_states', '/pprobot/joint_states_absolute', '/pprobot/motor_torques'}
    assert 'size mismatch' in counts_before['error']
    reference = new['rclpy']
    assert len(reference) == 40 * len(TOPICS)
    for reader, rows in new.items():
        assert rows == reference, reader
    assert set(old) == set(new) - {'rosbags'}
    for reader, rows in old.items():
        assert rows == reference, reader


@pytest.mark.parametrize('storage, duration_s', [('mcap', 2.0), ('sqlite3', 1.0)])
def test_given_a_bag_recorded_from_the_graph_then_every_reader_decodes_every_message_alike(
        tmp_path, node_procs, storage, duration_s):
    bag = tmp_path / 'bag'
    recorder = node_procs(['pprobot', 'record', str(bag), '--storage', storage,
                           '--progress', '0'], name='recorder')
    assert node_procs.wait_for_output(recorder, 'topics subscribed'), node_procs.log(recorder)
    graph = node_procs(SYNTHETIC + ['--duration', str(duration_s)], name='synthetic')
    assert graph.wait(timeout=duration_s + 30) == 0, node_procs.log(graph)
    sent = json.loads(graph.stdout_log.read_text())['sent']
    assert node_procs.stop(recorder) == 0, node_procs.log(recorder)
    log = node_procs.log(recorder, 'stdout')
    cut = re.search(r'cut to the canonical CDR length: (\d+) messages, (\d+) bytes; '
                    r'left as they were: (\d+)', log)
    assert cut, log
    in_bag = _bag_count(bag)
    assert set(in_bag) == set(sent)
    js = sum(in_bag[t] for t in ('/pprobot/joint_states', '/pprobot/joint_states_absolute',
                                 '/pprobot/motor_torques'))
    # rclpy's JointState templates carry 8 bytes after the fields; DDS pads other payloads to
    # 4 bytes (here the DiagnosticArray, whose last string ends anywhere)
    n_cut, n_bytes, n_kept = int(cut[1]), int(cut[2]), int(cut[3])
    extra = n_cut - js
    assert n_kept == 0
    assert 0 <= extra <= in_bag['/diagnostics']
    assert 8 * js + extra <= n_bytes <= 8 * js + 3 * extra

    counts = decode_counts(bag)
    assert set(counts) == ({'rosbags', 'mcap_ros2', 'rclpy'} if storage == 'mcap'
                           else {'rosbags', 'rclpy'})
    for reader, c in counts.items():
        assert c['error'] == '' and c['failed'] == {}, (reader, c)
        assert c['decoded'] == in_bag, reader
    decoded = _decoded(bag)
    reference = decoded['rclpy']
    assert len(reference) == sum(in_bag.values())
    for reader, rows in decoded.items():
        assert rows == reference, reader


def test_given_a_bag_of_cut_messages_when_played_then_subscribers_read_them_as_before(
        tmp_path, node_procs, ros_probe):
    """The player republishes the cut bytes; rclpy and the controller's raw reader decode them
    as rclpy's own padded messages."""
    from sensor_msgs.msg import JointState

    from pprobot_interfaces.cdr import RawJointState
    from pprobot_interfaces.contract import ACTIVE_JOINTS, JOINT_STATES, lockstep_qos
    from pprobot_interfaces import make_joint_state

    spec = TOPICS[JOINT_STATES]
    msgtype = msgtype_of(spec.msg_type)
    originals = [serialize_message(make_joint_state(T0_NS + i * 5_000_000, ACTIVE_JOINTS,
                                                    position=[0.01 * i, -0.5, 1.25]))
                 for i in range(1, 101)]
    cut = [canonicalize(d, msgtype) for d in originals]
    assert {len(d) for d in originals} == {108} and {len(d) for d in cut} == {100}
    bag = tmp_path / 'bag'
    writer = CheckpointWriter(bag, 'mcap')
    writer.open()
    msgdef, digest = msgdef_of(msgtype)
    conn = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef, rihs01=digest,
                                 offered_qos_profiles=[qos_to_bag(lockstep_qos())])
    for i, data in enumerate(cut):
        writer.write(conn, T0_NS + i * 5_000_000, data)
    writer.close()

    probe = ros_probe()
    # reliable (the player offers the recorded QoS): every message arrives whatever the load
    qos = lockstep_qos()
    raw = probe.collect(JointState, spec.full_name, qos, raw=True)
    msgs = probe.collect(JointState, spec.full_name, qos)
    player = node_procs(['pprobot', 'play', str(bag), '--delay', '1.5'], name='player')
    # the subscriptions queue what arrives (depth 1000) while the probe does not spin
    assert player.wait(timeout=90) == 0, node_procs.log(player)
    assert probe.wait_for_messages(raw, len(cut), timeout_s=5), node_procs.log(player)
    assert probe.wait_for_messages(msgs, len(cut), timeout_s=5)
    assert [bytes(d) for _, d in raw] == cut
    reader = RawJointState(ACTIVE_JOINTS)
    for data, original, msg in zip(cut, originals, msgs):
        assert msg == deserialize_message(original, JointState)
        assert reader.read(data) == reader.read(original)
