"""pprobot record: every topic read back with its type and count, by rosbags and by the
independent mcap + mcap_ros2 reader; no overwrite; a SIGKILLed recording stays readable."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from pprobot_interfaces.contract import TOPICS
from pprobot_tools.bagfile import STATE_CLOSED, STATE_RECORDING, CheckpointWriter, bag_state, \
    msgdef_of, msgtype_of, open_reader, qos_to_bag, storage_files

pytestmark = pytest.mark.node

SYNTHETIC = [sys.executable, '-m', 'pprobot_tools.synthetic']


def _wait_for_count(path, topic, count, timeout_s=30.0):
    """Wait until a progress line of the recorder shows ``count`` messages of ``topic``."""
    pattern = re.compile(re.escape(topic) + r'\s+(\d+)\s')
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        counts = [int(m) for m in pattern.findall(path.read_text(errors='replace'))]
        if counts and counts[-1] >= count:
            return True
        time.sleep(0.05)
    return False


def _record(node_procs, bag, storage='mcap'):
    proc = node_procs(['pprobot', 'record', str(bag), '--storage', storage, '--progress', '1'],
                      name='recorder')
    assert node_procs.wait_for_output(proc, 'topics subscribed'), node_procs.log(proc)
    return proc


def _stamp_ns(data, cls):
    from rclpy.serialization import deserialize_message
    msg = deserialize_message(data, cls)
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


# 6 s: the 200 Hz streams (images, pixels, ground truth) then have 1200 samples, so 99.5 % allows
# 6 lost, not 3 (a clean-clone CI run lost 5 of 600 ground-truth samples in 3 s, 2 images and
# 3 pixels, while the 2 kHz streams stayed within theirs)
@pytest.mark.parametrize('storage, duration_s', [('mcap', 6.0), ('sqlite3', 1.5)])
def test_given_the_graph_at_full_rate_when_recorded_then_every_topic_reads_back(
        tmp_path, node_procs, storage, duration_s):
    bag = tmp_path / 'bag'
    recorder = _record(node_procs, bag, storage)
    graph = node_procs(SYNTHETIC + ['--duration', str(duration_s)], name='synthetic')
    assert graph.wait(timeout=duration_s + 30) == 0, node_procs.log(graph)
    sent = json.loads(graph.stdout_log.read_text())['sent']
    assert node_procs.stop(recorder) == 0, node_procs.log(recorder)
    assert 'closed' in node_procs.log(recorder, 'stdout')
    assert bag_state(bag) == STATE_CLOSED

    expected_types = {spec.full_name: msgtype_of(spec.msg_type) for spec in TOPICS.values()}
    reader = open_reader(bag)
    try:
        topics = reader.topics
        assert set(topics) == set(sent)
        counts = {t: 0 for t in topics}
        stamps = {t: [] for t in topics}
        classes = {spec.full_name: spec.msg_type for spec in TOPICS.values()}
        for conn, _, data in reader.messages():
            counts[conn.topic] += 1
            stamps[conn.topic].append(_stamp_ns(data, classes[conn.topic]))
        for topic, info in topics.items():
            assert info.msgtype == expected_types[topic]
            assert info.msgcount == counts[topic]
            offered = info.connections[0].ext.offered_qos_profiles
            assert offered and offered[0].reliability.value == int(
                TOPICS[_relative(topic)].qos.reliability)
            # at least the acceptance's 99.5 % (best-effort streams may lose a sample)
            assert sent[topic] * 0.995 <= counts[topic] <= sent[topic], (topic, counts, sent)
            assert stamps[topic] == sorted(stamps[topic]), topic
    finally:
        reader.close()

    if storage == 'mcap':
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        decoded = {t: 0 for t in counts}
        with storage_files(bag)[0].open('rb') as f:
            mcap = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, _, msg in mcap.iter_decoded_messages():
                assert schema.name == expected_types[channel.topic]
                assert msg.header.stamp.sec > 0
                decoded[channel.topic] += 1
        assert decoded == counts


def _relative(full_name):
    return next(name for name, spec in TOPICS.items() if spec.full_name == full_name)


def test_given_an_existing_bag_when_recording_to_it_then_refused_and_untouched(tmp_path,
                                                                               ros_env):
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'keep.txt').write_text('precious')
    proc = subprocess.run(['pprobot', 'record', str(bag), '--duration', '1'], env=ros_env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'not overwriting' in proc.stderr
    assert sorted(p.name for p in bag.iterdir()) == ['keep.txt']
    assert (bag / 'keep.txt').read_text() == 'precious'


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_given_a_recording_when_sigkilled_then_the_bag_reads_up_to_a_second_before(
        tmp_path, node_procs, storage):
    from sensor_msgs.msg import JointState

    bag = tmp_path / 'bag'
    recorder = _record(node_procs, bag, storage)
    graph = node_procs(SYNTHETIC + ['--duration', '8', '--topics', 'joint_states',
                                    'camera/image_raw'], name='synthetic')
    assert _wait_for_count(recorder.stdout_log, '/pprobot/joint_states', 1000), \
        node_procs.log(recorder, 'stdout')
    time.sleep(1.2)   # then kill it at some point between two checkpoints
    kill_ns = time.time_ns()
    os.killpg(recorder.pid, signal.SIGKILL)
    assert recorder.wait(timeout=10) == -signal.SIGKILL
    node_procs.stop(graph)

    assert bag_state(bag) == STATE_RECORDING          # never closed
    # rosbags (after repair(), a no-op unless the kill hit the checkpoint's own write)
    reader = open_reader(bag)
    try:
        stamps = [_stamp_ns(data, JointState) for conn, _, data in reader.messages()
                  if conn.topic == '/pprobot/joint_states']
    finally:
        reader.close()
    assert len(stamps) > 1000
    assert stamps == sorted(stamps)
    assert kill_ns - stamps[-1] <= 1_000_000_000, (kill_ns - stamps[-1]) / 1e9
    if storage == 'mcap':
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with storage_files(bag)[0].open('rb') as f:
            n = sum(1 for _, channel, _, _ in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
                if channel.topic == '/pprobot/joint_states')
        assert n == len(stamps)


def _write_checkpointed_bag(path, storage, n_before, n_after):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from pprobot_interfaces.contract import sensor_qos

    writer = CheckpointWriter(path, storage)
    writer.open()
    msgtype = msgtype_of(JointState)
    msgdef, digest = msgdef_of(msgtype)
    conn = writer.add_connection('/pprobot/joint_states', msgtype, msgdef=msgdef, rihs01=digest,
                                 offered_qos_profiles=[qos_to_bag(sensor_qos())])
    for i in range(n_before + n_after):
        msg = JointState(name=['theta1'], position=[float(i)])
        writer.write(conn, 10**18 + i * 500_000, serialize_message(msg))
        if i == n_before - 1:
            writer.checkpoint()
    return writer


def test_given_a_checkpointed_mcap_torn_mid_chunk_when_opened_then_repaired_to_the_checkpoint(
        tmp_path):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    bag = tmp_path / 'bag'
    writer = _write_checkpointed_bag(bag, 'mcap', 3000, 0)
    mcap = storage_files(bag)[0]
    size_at_checkpoint = mcap.stat().st_size
    # a kill in the middle of the next checkpoint's write: new chunk bytes over the old summary,
    # no footer at the end
    summary_at = writer.storage._data_end            # where the summary of the checkpoint starts
    writer.storage._file.close()
    with mcap.open('r+b') as f:
        f.seek(summary_at)
        f.write(b'\x06' + (5000).to_bytes(8, 'little') + b'\x00' * 300)
        f.truncate()
    assert mcap.stat().st_size < size_at_checkpoint
    reader = open_reader(bag)
    try:
        values = [deserialize_message(d, JointState).position[0] for _, _, d in reader.messages()]
    finally:
        reader.close()
    assert values == [float(i) for i in range(3000)]


def test_given_a_sqlite_bag_killed_after_a_checkpoint_then_rosbags_reads_the_checkpoint(
        tmp_path):
    bag = tmp_path / 'bag'
    code = ('import sys, os; sys.path.insert(0, %r); '
            'from test_recorder import _write_checkpointed_bag; '
            '_write_checkpointed_bag(%r, "sqlite3", 2000, 500); os._exit(0)'
            % (os.path.dirname(__file__), str(bag)))
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        assert sum(1 for _ in reader.messages()) == 2000


# --- one drain's bookkeeping of a topic (no ROS) ---------------------------------------------------

def _topic_record(**kwargs):
    from pprobot_tools.recorder import TopicRecord
    return TopicRecord('/pprobot/joint_states', 'sensor_msgs/msg/JointState', None, **kwargs)


def test_given_drains_with_gaps_then_drops_are_the_missing_sequence_numbers_across_drains():
    rec = _topic_record()
    rec.account([10, 20, 30], [1, 2, 5], [b'ab', b'c', b'def'])
    assert (rec.count, rec.bytes, rec.drops, rec.last_seq) == (3, 6, 2, 5)
    rec.account([40, 50], [9, 10], [b'x', b'y'])           # 6, 7, 8 lost between the drains
    assert (rec.count, rec.drops, rec.first_ns, rec.last_ns) == (5, 5, 10, 50)


def test_given_receive_times_out_of_order_then_drops_follow_the_order_written():
    rec = _topic_record()
    # written by receive time: seq 2 (t 10), 3 (t 20), 4 (t 30): no gap although taken 3, 2, 4
    rec.account([20, 10, 30], [3, 2, 4], [b'', b'', b''])
    assert (rec.drops, rec.last_seq, rec.first_ns, rec.last_ns) == (0, 4, 10, 30)
    rec = _topic_record()
    rec.account([10, 20, 30], [3, 2, 4], [b'', b'', b''])   # as written: 3, 2, then 4 after 2
    assert (rec.drops, rec.last_seq) == (1, 4)
    rec.account([40], [7], [b''])
    assert rec.drops == 3


def test_given_no_sequence_numbers_or_several_publishers_then_no_drops_are_counted():
    rec = _topic_record()
    rec.account([10, 20], [None, None], [b'', b''])
    assert (rec.count, rec.drops, rec.last_seq) == (2, 0, None)
    rec = _topic_record(single_publisher=False)
    rec.account([10, 20, 30], [1, 7, 3], [b'', b'', b''])
    assert (rec.drops, rec.last_seq) == (0, 3)


class _Queue:
    """A subscription's queue for :meth:`Recorder._drain`: ``take_message`` pops ``(data, info)``;
    ``on_take`` runs at each take (a message arriving elsewhere meanwhile)."""

    def __init__(self, *stamps, on_take=None):
        self.items = [(b'', {'received_timestamp': st}) for st in stamps]
        self.on_take = on_take
        self.handle = self

    def take_message(self, _msg_type, _raw):
        if self.on_take is not None:
            self.on_take()
        return self.items.pop(0) if self.items else None


def test_given_a_message_arriving_during_a_drain_then_the_bag_stays_in_receive_time_order(
        monkeypatch):
    import io
    from types import SimpleNamespace

    from pprobot_tools import recorder as recorder_module
    from pprobot_tools.recorder import HOLD_BACK_NS, Recorder, TopicRecord
    t0 = 1_000_000_000_000
    a = _Queue(t0 - 10**9)
    # a second message of a arrives while b is taken, stamped before b's: b is newer than the cut
    b = _Queue(t0 + 2000, on_take=lambda: a.items.append((b'', {'received_timestamp': t0 + 1000}))
               if not a.items and b.items else None)
    rec = Recorder.__new__(Recorder)
    rec.stream, rec._held, rec.records = io.StringIO(), [], {}
    written = []
    rec.writer = SimpleNamespace(write_many=written.extend)
    for name, queue in (('/a', a), ('/b', b)):
        rec.records[name] = TopicRecord(name, 'std_msgs/msg/String', None, subscription=queue,
                                        connection=name, canonical=lambda data: data)
    clock = [t0]                                             # the wall clock of the drains
    monkeypatch.setattr(recorder_module, 'time', SimpleNamespace(time_ns=lambda: clock[0]))
    assert rec._drain() == 1                                 # a's first; b's waits for the next
    clock[0] += HOLD_BACK_NS + 10**6
    assert rec._drain() == 2
    assert [(conn, st) for conn, st, _ in written] == [
        ('/a', t0 - 10**9), ('/a', t0 + 1000), ('/b', t0 + 2000)]
    assert rec._drain(final=True) == 0 and rec._held == []


def test_given_the_last_drain_then_the_messages_held_back_are_written():
    import io
    from types import SimpleNamespace

    from pprobot_tools.recorder import Recorder, TopicRecord
    rec = Recorder.__new__(Recorder)
    rec.stream, rec._held, written = io.StringIO(), [], []
    rec.writer = SimpleNamespace(write_many=written.extend)
    now = __import__('time').time_ns()
    rec.records = {'/a': TopicRecord('/a', 'std_msgs/msg/String', None,
                                     subscription=_Queue(now + 2, now + 1), connection='/a',
                                     canonical=lambda data: data)}
    assert rec._drain() == 0 and len(rec._held) == 2          # both newer than the cut
    assert rec._drain(final=True) == 2
    assert [st for _, st, _ in written] == [now + 1, now + 2]
