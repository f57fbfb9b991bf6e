"""pprobot_tools.bagfile: the MCAP repair against torn files cut at every record boundary (and
inside every record) of a checkpointed bag, read back by rosbags and by the mcap library; QoS and
type helpers as round trips."""
import os
import shutil
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image, JointState

from pprobot_interfaces.contract import TOPICS, sensor_qos
from pprobot_tools.bagfile import (STATE_CLOSED, STATE_RECORDING, CheckpointWriter, bag_state, msg_class_of,
                                   msgdef_of, msgtype_of, open_reader, qos_from_bag, qos_to_bag, repair,
                                   storage_files, storage_plugin)

MAGIC = b'\x89MCAP0\r\n'
HEADER, FOOTER, CHUNK, DATA_END, MESSAGE = 0x01, 0x02, 0x06, 0x0F, 0x05
PER_CHECKPOINT, CHECKPOINTS = 40, 4


def records(data):
    """(offset, opcode, end) of every top-level record after the leading magic (MCAP spec:
    opcode u8, length u64 little-endian, body)."""
    out, at = [], 8
    while at + 9 <= len(data) - 8:
        op, length = data[at], struct.unpack_from('<Q', data, at + 1)[0]
        out.append((at, op, at + 9 + length))
        at += 9 + length
    return out


def messages_in_chunk(data, at):
    """Message records inside an uncompressed chunk (its body per the spec: start, end, size,
    crc, compression string, records length, records)."""
    body = at + 9
    n = struct.unpack_from('<I', data, body + 28)[0]
    assert n == 0, 'uncompressed chunks expected'
    rec_len = struct.unpack_from('<Q', data, body + 32)[0]
    p, end, count = body + 40, body + 40 + rec_len, 0
    while p < end:
        count += data[p] == MESSAGE
        p += 9 + struct.unpack_from('<Q', data, p + 1)[0]
    return count


def write_killed_bag(path, per_checkpoint, checkpoints):
    """A bag checkpointed ``checkpoints`` times (``per_checkpoint`` messages each), then killed
    (state still recording): the file is the last checkpoint's complete MCAP file.  Returns the
    storage file's bytes after open() and after each checkpoint."""
    writer = CheckpointWriter(path, 'mcap')
    writer.open()
    msgtype = msgtype_of(JointState)
    msgdef, digest = msgdef_of(msgtype)
    conn = writer.add_connection('/pprobot/joint_states', msgtype, msgdef=msgdef, rihs01=digest,
                                 offered_qos_profiles=[qos_to_bag(sensor_qos())])
    mcap = storage_files(path)[0]
    snapshots = [mcap.read_bytes()]
    for i in range(per_checkpoint * checkpoints):
        writer.write(conn, 10**18 + i * 500_000, serialize_message(JointState(name=['theta1'], position=[float(i)])))
        if (i + 1) % per_checkpoint == 0:
            writer.checkpoint()
            snapshots.append(mcap.read_bytes())
    writer.storage.abort()
    return snapshots


@pytest.fixture(scope='module')
def torn_source(tmp_path_factory):
    """4 checkpoints of 40 messages: each new chunk is longer than the summary it overwrites."""
    path = tmp_path_factory.mktemp('bag') / 'bag'
    SNAPSHOTS[:] = write_killed_bag(path, PER_CHECKPOINT, CHECKPOINTS)
    return path


SNAPSHOTS: list = []
"""The storage file of ``torn_source`` after open() and after each checkpoint."""


@pytest.fixture(scope='module')
def small_chunks(tmp_path_factory):
    """12 checkpoints of 2 messages: the summary (a chunk index per chunk) grows longer than a new
    chunk, so a torn write leaves the old summary's tail, often the old footer too."""
    path = tmp_path_factory.mktemp('small') / 'bag'
    return path, write_killed_bag(path, 2, 12)


def read_values(bag):
    reader = open_reader(bag)
    try:
        return [deserialize_message(d, JointState).position[0] for _, _, d in reader.messages()]
    finally:
        reader.close()


def test_given_the_killed_bag_then_it_is_a_complete_mcap_file_of_four_chunks(torn_source):
    assert bag_state(torn_source) == STATE_RECORDING
    mcap = storage_files(torn_source)[0]
    data = mcap.read_bytes()
    assert data[:8] == MAGIC and data[-8:] == MAGIC
    recs = records(data)
    chunks = [r for r in recs if r[1] == CHUNK]
    assert [messages_in_chunk(data, at) for at, _, _ in chunks] == [PER_CHECKPOINT] * CHECKPOINTS
    assert recs[0][1] == HEADER and recs[-1][1] == FOOTER and DATA_END in {r[1] for r in recs}
    assert repair(torn_source) == []             # intact: nothing to do
    assert read_values(torn_source) == [float(i) for i in range(PER_CHECKPOINT * CHECKPOINTS)]


def cut_copy(src, dst, size):
    shutil.copytree(src, dst)
    mcap = storage_files(dst)[0]
    with mcap.open('r+b') as f:
        f.truncate(size)
    return mcap


def expected_after_cut(data, size):
    """Messages a reader must get from the file cut at ``size``: those of the chunks that end at
    or before the cut (the chunks are in time order, 40 messages each)."""
    count = 0
    for at, op, end in records(data):
        if op == CHUNK and end <= size:
            count += messages_in_chunk(data, at)
    return [float(i) for i in range(count)]


def test_given_the_file_cut_at_every_record_boundary_and_inside_every_record_then_repair_reads_the_chunks_before(
        torn_source, tmp_path):
    data = storage_files(torn_source)[0].read_bytes()
    recs = records(data)
    header_end = recs[0][2]
    cuts = sorted({at for at, _, _ in recs} | {end for _, _, end in recs} | {at + 1 for at, _, _ in recs}
                  | {(at + end) // 2 for at, _, end in recs} | {end - 1 for _, _, end in recs})
    cuts = [c for c in cuts if c < len(data)]
    assert len(cuts) >= 4 * len(recs)            # every boundary, plus three cuts inside each record
    tried = 0
    for j, size in enumerate(cuts):
        bag = tmp_path / f'cut{j}'
        mcap = cut_copy(torn_source, bag, size)
        if size < header_end:
            with pytest.raises(ValueError):
                repair(bag)
            continue
        assert repair(bag) == [mcap.name], size
        assert repair(bag) == [], size                    # idempotent: the repaired file is intact
        expected = expected_after_cut(data, size)
        assert read_values(bag) == expected, size
        # the mcap library reads the repaired file too (it scans: the footer has no summary)
        with mcap.open('rb') as f:
            got = [deserialize_message(m.data, JointState).position[0]
                   for _, _, m in make_reader(f).iter_messages()]
        assert got == expected, size
        tried += 1
    assert tried > 20


@pytest.mark.parametrize('source', ['large_chunks', 'small_chunks'])
def test_given_a_kill_during_a_checkpoints_write_then_the_new_bytes_over_the_old_file_repair_to_the_chunks_written(
        torn_source, small_chunks, tmp_path, source):
    """A checkpoint pwrites its new chunk and summary over the previous summary: killed after c
    bytes of the new file, the file is new[:c] + old[c:] (the stale tail of the old summary and
    footer may follow).  Cut at every record boundary of the new part and inside every record."""
    bag_dir, snapshots, per = (torn_source, SNAPSHOTS, PER_CHECKPOINT) if source == 'large_chunks' \
        else (small_chunks[0], small_chunks[1], 2)
    tried, stale_tail = 0, 0
    for k in range(1, len(snapshots) - 1):
        old, new = snapshots[k], snapshots[k + 1]
        start = len(os.path.commonprefix([old, new]))
        recs = [r for r in records(new) if r[2] > start]
        cuts = sorted({max(at, start) for at, _, _ in recs} | {end for _, _, end in recs}
                      | {(max(at, start) + end) // 2 for at, _, end in recs} | {end - 1 for _, _, end in recs})
        for size in (c for c in cuts if start <= c < len(new)):
            bag = tmp_path / f'k{k}-{size}'
            shutil.copytree(bag_dir, bag)
            mcap = storage_files(bag)[0]
            torn = new[:size] + old[size:]
            mcap.write_bytes(torn)
            # the documented guarantee: the messages in order from the first, at least up to the
            # last completed checkpoint, at most the chunks written (while the old summary and
            # footer are intact, readers follow them to the old checkpoint's chunks, no repair)
            most = len(expected_after_cut(new, size))
            values = read_values(bag)
            assert k * per <= len(values) <= most, (k, size, len(values))
            assert values == [float(i) for i in range(len(values))], (k, size)
            assert repair(bag) == [], (k, size)
            with mcap.open('rb') as f:
                got = [deserialize_message(m.data, JointState).position[0]
                       for _, _, m in make_reader(f).iter_messages()]
            assert got == values, (k, size)
            tried += 1
            stale_tail += len(torn) > size
    assert tried > 30 and stale_tail > 0


def test_given_a_torn_file_past_every_chunk_then_every_message_survives(torn_source, tmp_path):
    data = storage_files(torn_source)[0].read_bytes()
    data_end = next(at for at, op, _ in records(data) if op == DATA_END)
    cut_copy(torn_source, tmp_path / 'bag', data_end + 3)
    assert read_values(tmp_path / 'bag') == [float(i) for i in range(PER_CHECKPOINT * CHECKPOINTS)]


def test_given_garbage_instead_of_an_mcap_file_then_repair_refuses(torn_source, tmp_path):
    bag = tmp_path / 'bag'
    shutil.copytree(torn_source, bag)
    storage_files(bag)[0].write_bytes(b'not an mcap file at all' * 10)
    with pytest.raises(ValueError, match='not an MCAP file'):
        repair(bag)


def _bag_written(path, storage, batches, many, checkpoint_every=50):
    """Storage file bytes and metadata.yaml of a bag of two topics written in ``batches`` (lists
    of (topic index, timestamp, data)) by write_many or by write, checkpointed every
    ``checkpoint_every`` batches."""
    writer = CheckpointWriter(path, storage)
    writer.open()
    conns = []
    for name, cls in (('/pprobot/joint_states', JointState), ('/pprobot/camera/image_raw', Image)):
        msgtype = msgtype_of(cls)
        msgdef, digest = msgdef_of(msgtype)
        conns.append(writer.add_connection(name, msgtype, msgdef=msgdef, rihs01=digest,
                                           offered_qos_profiles=[qos_to_bag(sensor_qos())]))
    for b, batch in enumerate(batches):
        items = [(conns[i], t, data) for i, t, data in batch]
        if many:
            writer.write_many(items)
        else:
            for item in items:
                writer.write(*item)
        if b % checkpoint_every == checkpoint_every - 1:
            writer.checkpoint()
    writer.close()
    return storage_files(path)[0].read_bytes(), (path / 'metadata.yaml').read_text()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_given_batches_then_write_many_writes_the_bag_write_would_byte_for_byte(tmp_path, storage):
    rng = np.random.default_rng(3)
    image = serialize_message(Image(height=128, width=128, encoding='mono8', step=128,
                                    data=bytes(rng.integers(0, 256, 128 * 128, dtype=np.uint8))))
    batches, t = [], 10**18
    for b in range(100):                # ~2.5 MB, a checkpoint every ~1.25 MB: chunks close when full
        batch = []
        for j in range(int(rng.integers(0, 12))):
            t += int(rng.integers(-300_000, 600_000))       # receive times out of order too
            if j % 3 == 2:
                batch.append((1, t, image))
            else:
                batch.append((0, t, serialize_message(JointState(name=['theta1'], position=[t * 1e-9]))))
        batches.append(batch)
    many = _bag_written(tmp_path / 'many' / 'bag', storage, batches, True)
    one = _bag_written(tmp_path / 'one' / 'bag', storage, batches, False)
    assert many == one
    if storage == 'mcap':
        chunks = [at for at, op, end in records(many[0]) if op == CHUNK]
        assert len(chunks) > 2                               # 2 checkpoints and 1 MiB chunks
    read = []
    for path in (tmp_path / 'many' / 'bag', tmp_path / 'one' / 'bag'):
        reader = open_reader(path)
        read.append([(c.topic, t, bytes(d)) for c, t, d in reader.messages()])
        reader.close()
    assert read[0] == read[1] and len(read[0]) == sum(map(len, batches))


def test_given_megabytes_between_checkpoints_then_each_system_call_writes_at_most_64_kib(tmp_path, monkeypatch):
    """On a kernel without preemption (the project's VM: ``preempt=none``) one write of
    megabytes holds its CPU for milliseconds, and a real-time loop woken meanwhile waits for it:
    the checkpoint writes in slices (bench/README.md, "Where the controller's overruns come
    from")."""
    image = serialize_message(Image(height=128, width=128, encoding='mono8', step=128,
                                    data=bytes(128 * 128)))
    sizes, real = [], os.pwrite

    def pwrite(fd, data, offset):
        sizes.append(len(data))
        return real(fd, data, offset)
    monkeypatch.setattr(os, 'pwrite', pwrite)
    batches = [[(1, 10**18 + 10**6 * (10 * b + j), image) for j in range(10)] for b in range(30)]
    data, _ = _bag_written(tmp_path / 'bag', 'mcap', batches, True, checkpoint_every=15)
    assert sum(sizes) >= len(data) > 4_900_000 and max(sizes) == 1 << 16
    reader = open_reader(tmp_path / 'bag')
    assert sum(1 for _ in reader.messages()) == 300
    reader.close()


def _snapshots(path, storage, data):
    """Storage bytes and metadata.yaml after open, after each checkpoint and after close, of a
    bag of messages ``data`` whose connections (three QoS kinds) and custom data change between
    checkpoints."""
    from pprobot_interfaces.contract import command_qos, latched_qos
    writer = CheckpointWriter(path, storage)
    writer.open()
    out = []

    def snap():
        out.append((storage_files(path)[0].read_bytes(), (path / 'metadata.yaml').read_text()))
    snap()
    conns = []
    t = 1_797_000_000_000_000_000
    for k, (name, qos) in enumerate((('/pprobot/joint_states', sensor_qos()),
                                     ('/pprobot/motor_torques', command_qos()),
                                     ('/pprobot/reference_px', latched_qos()))):
        msgtype = msgtype_of(JointState)
        msgdef, digest = msgdef_of(msgtype)
        conns.append(writer.add_connection(name, msgtype, msgdef=msgdef, rihs01=digest,
                                           offered_qos_profiles=[qos_to_bag(qos)]))
        if k == 1:
            writer.set_custom_data('pprobot.note', 'a second key')
        for _ in range(2):
            writer.write_many([(c, t + 500_000 * j, data) for j, c in enumerate(conns * 7)])
            t += 10**9
            writer.checkpoint()
            snap()
    writer.close()
    snap()
    return out


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_given_checkpoints_then_the_metadata_texts_are_rosbags_own_byte_for_byte(
        tmp_path, storage, monkeypatch):
    """The checkpoint fills a template instead of dumping YAML (bagfile._MetadataTexts): every
    checkpoint's storage file and metadata.yaml are those of rosbags' Writer.close."""
    from pprobot_tools import bagfile
    # serialized once: rclpy leaves its padding bytes as they were in memory
    data = serialize_message(JointState(name=['theta1'], position=[0.5]))
    fast = _snapshots(tmp_path / 'fast' / 'bag', storage, data)
    dumps = []
    original = bagfile._MetadataTexts.texts

    def counted(self, writer):
        texts = original(self, writer)
        dumps.append((self._key, texts is not None))
        return texts
    monkeypatch.setattr(bagfile._MetadataTexts, 'texts', counted)
    _snapshots(tmp_path / 'counted' / 'bag', storage, data)
    # 8 closes from 5 templates (open, a connection, a second one and a key, a third, closed)
    assert len(dumps) == 8 and all(ok for _, ok in dumps) and len({k for k, _ in dumps}) == 5
    monkeypatch.setattr(bagfile._MetadataTexts, 'texts', lambda self, writer: None)
    slow = _snapshots(tmp_path / 'slow' / 'bag', storage, data)
    assert len(fast) == len(slow) == 8
    for (fb, fm), (sb, sm) in zip(fast, slow):
        assert fm == sm
        if storage == 'mcap':       # sqlite3 keeps the metadata in the file only when closed
            assert fb == sb
    assert 'message_count: 42' in fast[-1][1] and 'pprobot.note: a second key' in fast[-1][1]


def test_given_a_connection_of_another_bag_then_write_many_refuses_and_writes_nothing(tmp_path):
    from rosbags.rosbag2 import WriterError

    writer, other = CheckpointWriter(tmp_path / 'a'), CheckpointWriter(tmp_path / 'b')
    writer.open()
    other.open()
    msgtype = msgtype_of(JointState)
    msgdef, digest = msgdef_of(msgtype)
    mine = writer.add_connection('/a', msgtype, msgdef=msgdef, rihs01=digest)
    theirs = other.add_connection('/b', msgtype, msgdef=msgdef, rihs01=digest)
    data = serialize_message(JointState())
    with pytest.raises(WriterError, match='unknown connection'):
        writer.write_many([(mine, 1, data), (theirs, 2, data)])
    assert writer.counts[mine.id] == 0
    writer.close()
    other.close()


def test_given_a_closed_bag_then_closed_state_and_no_repair(tmp_path):
    writer = CheckpointWriter(tmp_path / 'bag', 'mcap')
    writer.open()
    writer.close()
    assert bag_state(tmp_path / 'bag') == STATE_CLOSED and repair(tmp_path / 'bag') == []
    assert bag_state(tmp_path) is None
    with pytest.raises(FileNotFoundError):
        open_reader(tmp_path)


# --- QoS and types ----------------------------------------------------------------------------

@pytest.mark.parametrize('name', list(TOPICS))
def test_given_a_contract_qos_then_to_bag_and_back_keeps_history_depth_reliability_durability(name):
    profile = TOPICS[name].qos
    back = qos_from_bag(qos_to_bag(profile))
    assert (back.history, back.depth, back.reliability, back.durability) == \
           (profile.history, profile.depth, profile.reliability, profile.durability)


@pytest.mark.parametrize('name', list(TOPICS))
def test_given_a_contract_type_then_name_class_and_definition_round_trip(name):
    cls = TOPICS[name].msg_type
    msgtype = msgtype_of(cls)
    assert msgtype.count('/msg/') == 1 and msg_class_of(msgtype) is cls
    msgdef, digest = msgdef_of(msgtype)
    assert digest.startswith('RIHS01_') and len(digest) == 7 + 64 and msgdef


def test_given_bad_names_then_value_errors():
    assert msgtype_of(Image) == 'sensor_msgs/msg/Image'
    for bad in ('sensor_msgs/Image', 'sensor_msgs//Image', 'no_such_pkg/msg/X', 'sensor_msgs/msg/Nope'):
        with pytest.raises(ValueError):
            msg_class_of(bad)
    with pytest.raises(ValueError, match='unknown'):
        msgdef_of('no_such_pkg/msg/X')
    with pytest.raises(ValueError, match='storage'):
        storage_plugin('rosbag1')
    assert storage_plugin('mcap') != storage_plugin('sqlite3')


def test_given_a_min_depth_then_a_recorded_depth_below_it_is_raised():
    assert qos_from_bag(qos_to_bag(sensor_qos()), min_depth=100).depth == max(100, sensor_qos().depth)
