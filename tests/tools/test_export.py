"""pprobot export: the tables' values are the bag's messages (joint states, torques, points,
the tracker's measurement of each image, diagnostics), parquet and csv; --every decimates; a bag
torn in its final chunk exports up to the tear; bad arguments exit 2 naming the argument."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from pprobot_interfaces.contract import ACTIVE_JOINTS, ALL_JOINTS, CAMERA_IMAGE, DIAGNOSTICS, \
    GROUND_TRUTH, JOINT_STATES, JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, TOPICS
from pprobot_interfaces import array_to_image, diagnostic_name, \
    make_diagnostic_array, make_diagnostic_status, make_joint_state, position_to_point
from pprobot_model.camera import MarkerRenderer
from pprobot_model.params import merge_params_files
from pprobot_model.rig import Rig
from pprobot_tools.bagfile import CheckpointWriter, msgdef_of, msgtype_of, open_reader, \
    qos_to_bag, storage_files
from pprobot_tools.export import output_paths, read_tables, write_tables
from pprobot_vision.tracker import MarkerTracker, TrackerConfig

PPROBOT = str(Path(sys.executable).parent / 'pprobot')
ROOT = Path(__file__).resolve().parents[2]
VISION = ROOT / 'config' / 'vision.yaml'
T0_NS = 1_760_000_000 * 10**9
TICK_NS = 500_000
TICKS = 600                   # 0.3 s at 2 kHz; images every 10 ticks, absolute every 30


def _messages():
    """(topic name, receive ns, message) of a small run, in receive order, as rclpy builds them."""
    render = MarkerRenderer(Rig.default(), seed=3).render
    rng = np.random.default_rng(5)
    out = []
    for k in range(TICKS):
        stamp = T0_NS + k * TICK_NS
        recv = stamp + 300_000
        theta = rng.normal(size=3)
        out.append((JOINT_STATES, recv, make_joint_state(stamp, ACTIVE_JOINTS, position=theta)))
        out.append((MOTOR_TORQUES, recv + 1, make_joint_state(stamp, ACTIVE_JOINTS,
                                                              effort=rng.normal(size=3))))
        out.append((GROUND_TRUTH, recv + 2, position_to_point(rng.normal(size=2) * 0.01, stamp)))
        if k % 30 == 0:
            out.append((JOINT_STATES_ABSOLUTE, recv + 3, make_joint_state(
                stamp, ALL_JOINTS, position=rng.normal(size=6))))
        if k % 10 == 0:
            phase = 2 * math.pi * k / 400.0
            xi = (64.0 + 10.0 * math.cos(phase), 62.0 + 10.0 * math.sin(phase))
            image = render(xi).copy()
            if k == 200:
                image[:] = 20                     # a blank frame: the tracker loses the marker
            out.append((CAMERA_IMAGE, recv + 4_000_000, array_to_image(image, stamp)))
        if k % 200 == 0:
            out.append((DIAGNOSTICS, recv + 5, make_diagnostic_array(stamp, [
                make_diagnostic_status(diagnostic_name('plant', 'loop'), 'OK',
                                       {'rate_hz': 2000.0 - k, 'ticks': k}),
                make_diagnostic_status(diagnostic_name('plant', 'mode'), 'WARN')])))
    out.sort(key=lambda m: m[1])
    return out


def _write(bag, messages, storage='mcap', checkpoint_after=None):
    """Write ``messages`` with rclpy's bytes (a bag as recorded before the canonical cut)."""
    writer = CheckpointWriter(bag, storage)
    writer.open()
    conns = {}
    for i, (name, recv, msg) in enumerate(messages):
        if name not in conns:
            spec = TOPICS[name]
            msgtype = msgtype_of(spec.msg_type)
            msgdef, digest = msgdef_of(msgtype)
            conns[name] = writer.add_connection(spec.full_name, msgtype, msgdef=msgdef,
                                                rihs01=digest,
                                                offered_qos_profiles=[qos_to_bag(spec.qos)])
        writer.write(conns[name], recv, serialize_message(msg))
        if checkpoint_after is not None and i == checkpoint_after - 1:
            writer.checkpoint()
    return writer


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """(bag, messages) of the small run."""
    messages = _messages()
    bag = tmp_path_factory.mktemp('export') / 'bag'
    _write(bag, messages).close()
    return bag, messages


def _stamp(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _of(messages, name):
    return [(recv, msg) for n, recv, msg in messages if n == name]


def _expected_tracker(messages):
    tracker = MarkerTracker(TrackerConfig.from_params(merge_params_files([VISION], 'tracker')))
    out = []
    for _, msg in _of(messages, CAMERA_IMAGE):
        pixels = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(128, 128)
        out.append(tracker.update(pixels))
    return out


def _none_for_na(column):
    return [None if pd.isna(v) else v for v in column]


def _check_tables(tables, messages, every=1):
    """Every table's values equal the bag's messages (every ``every``-th)."""
    full = {TOPICS[n].full_name: n for n in TOPICS}
    for topic, df in tables.items():
        name = full[topic]
        rows = _of(messages, name)
        kept = rows[::every]
        if name == DIAGNOSTICS:
            expect = [(recv, _stamp(m), s.name, s.level[0], s.message, kv.key, kv.value)
                      for recv, m in kept for s in m.status
                      for kv in (s.values or [type('kv', (), {'key': None, 'value': None})])]
            got = list(zip(df.receive_ns, df.stamp_ns, df.status, df.level, df.message,
                           _none_for_na(df.key), _none_for_na(df.value)))
            assert got == expect
            continue
        assert len(df) == len(kept), topic
        assert df.stamp_ns.tolist() == [_stamp(m) for _, m in kept]
        assert df.receive_ns.tolist() == [recv for recv, _ in kept]
        if name in (JOINT_STATES, JOINT_STATES_ABSOLUTE):
            names = ACTIVE_JOINTS if name == JOINT_STATES else ALL_JOINTS
            assert list(df.columns) == ['stamp_ns', 'receive_ns', *names]
            np.testing.assert_array_equal(df[list(names)].to_numpy(),
                                          [list(m.position) for _, m in kept])
        elif name == MOTOR_TORQUES:
            assert list(df.columns) == ['stamp_ns', 'receive_ns', 'tau1', 'tau2', 'tau3']
            np.testing.assert_array_equal(df[['tau1', 'tau2', 'tau3']].to_numpy(),
                                          [list(m.effort) for _, m in kept])
        elif name == GROUND_TRUTH:
            assert list(df.columns) == ['stamp_ns', 'receive_ns', 'x_m', 'y_m', 'z_m']
            np.testing.assert_array_equal(df[['x_m', 'y_m', 'z_m']].to_numpy(),
                                          [[m.point.x, m.point.y, m.point.z] for _, m in kept])
        elif name == CAMERA_IMAGE:
            results = _expected_tracker(messages)[::every]
            assert list(df.columns) == ['stamp_ns', 'receive_ns', 'found', 'x_px', 'y_px',
                                        'area_px', 'reason']
            assert df.found.tolist() == [r.found for r in results]
            np.testing.assert_array_equal(df[['x_px', 'y_px']].to_numpy(),
                                          [[r.x_px, r.y_px] for r in results])
            assert df.reason.fillna('').tolist() == [r.reason for r in results]
            if every == 1:                        # the blank frame, and only it, is lost
                assert df.found.tolist().count(False) == 1
        else:
            raise AssertionError(f'unexpected table {topic}')


def test_given_a_bag_when_exported_then_the_tables_are_its_messages(run):
    bag, messages = run
    tables = read_tables(bag, vision_files=[VISION])
    assert set(tables) == {TOPICS[n].full_name for n in (
        JOINT_STATES, MOTOR_TORQUES, GROUND_TRUTH, JOINT_STATES_ABSOLUTE, CAMERA_IMAGE,
        DIAGNOSTICS)}
    _check_tables(tables, messages)


@pytest.mark.parametrize('suffix', ['.parquet', '.csv'])
def test_given_tables_when_written_and_read_back_then_values_are_equal(run, tmp_path, suffix):
    bag, messages = run
    tables = read_tables(bag, vision_files=[VISION])
    paths = write_tables(tables, tmp_path / f'run{suffix}')
    assert paths[TOPICS[CAMERA_IMAGE].full_name] == tmp_path / f'run_camera_image_raw{suffix}'
    assert paths['/diagnostics'] == tmp_path / f'run_diagnostics{suffix}'
    back = {}
    for topic, path in paths.items():
        back[topic] = pd.read_parquet(path) if suffix == '.parquet' else \
            pd.read_csv(path,
                        dtype={c: str for c in ('status', 'message', 'key', 'value', 'reason')})
    _check_tables(back, messages)


def test_given_every_n_when_exported_then_every_nth_message_is_kept(run):
    bag, messages = run
    tables = read_tables(bag, every=7, vision_files=[VISION])
    _check_tables(tables, messages, every=7)


def test_given_one_topic_then_the_file_is_out_itself(run, tmp_path):
    bag, _ = run
    out = tmp_path / 'js.csv'
    proc = subprocess.run([PPROBOT, 'export', str(bag), '--out', str(out), '--topics',
                           'joint_states'], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['js.csv']
    assert len(pd.read_csv(out)) == TICKS
    assert 'msg/s' not in proc.stderr and '%|' not in proc.stderr   # no progress bar: no TTY
    assert str(out) in proc.stdout


def test_given_a_bag_torn_in_its_final_chunk_then_it_exports_up_to_the_tear(tmp_path):
    messages = _messages()
    n_before = 1000
    bag = tmp_path / 'bag'
    writer = _write(bag, messages, checkpoint_after=n_before)
    # killed in the middle of the next checkpoint's write: new chunk bytes over the summary of
    # the first checkpoint, no footer
    summary_at = writer.storage._data_end
    writer.storage._file.close()
    mcap = storage_files(bag)[0]
    with mcap.open('r+b') as f:
        f.seek(summary_at)
        f.write(b'\x06' + (9000).to_bytes(8, 'little') + b'\x00' * 500)
        f.truncate()
    tables = read_tables(bag, vision_files=[VISION])
    _check_tables(tables, messages[:n_before])
    assert sum(len(df) for t, df in tables.items() if t != '/diagnostics') + sum(
        1 for n, _, _ in messages[:n_before] if n == DIAGNOSTICS) == n_before


def test_given_a_sqlite_bag_then_it_exports_the_same(tmp_path, run):
    _, messages = run
    bag = tmp_path / 'bag'
    _write(bag, messages, storage='sqlite3').close()
    _check_tables(read_tables(bag, vision_files=[VISION]), messages)


@pytest.mark.parametrize('args, named', [
    (['--out', 'x.txt'], '--out'),
    (['--out', 'x.csv', '--every', '0'], '--every'),
    (['--out', 'x.csv', '--topics', 'nope'], '/pprobot/nope'),
])
def test_given_bad_arguments_then_exit_2_naming_them(run, tmp_path, args, named):
    bag, _ = run
    proc = subprocess.run([PPROBOT, 'export', str(bag), *args], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert named in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_given_no_bag_then_exit_2_naming_it(tmp_path):
    proc = subprocess.run([PPROBOT, 'export', str(tmp_path / 'none'), '--out',
                           str(tmp_path / 'x.csv')], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'none' in proc.stderr


def test_output_paths_name_each_topic_beside_out():
    paths = output_paths('/d/run1.parquet', ['/pprobot/joint_states', '/pprobot/camera/image_raw',
                                             '/diagnostics'])
    assert [p.name for p in paths.values()] == [
        'run1_joint_states.parquet', 'run1_camera_image_raw.parquet', 'run1_diagnostics.parquet']
    with pytest.raises(ValueError, match='--out'):
        output_paths('/d/run1.xlsx', ['/pprobot/joint_states'])


def test_given_the_exported_torques_then_they_equal_rclpy_decoding_of_the_bag(run):
    bag, _ = run
    reader = open_reader(bag)
    try:
        from sensor_msgs.msg import JointState
        efforts = [list(deserialize_message(d, JointState).effort)
                   for c, _, d in reader.messages() if c.topic == '/pprobot/motor_torques']
    finally:
        reader.close()
    df = read_tables(bag, topics=['motor_torques'])['/pprobot/motor_torques']
    np.testing.assert_array_equal(df[['tau1', 'tau2', 'tau3']].to_numpy(), efforts)


def test_given_a_terminal_then_a_progress_bar_is_drawn(run, tmp_path):
    import os
    import pty
    import threading

    bag, _ = run
    master, slave = pty.openpty()
    chunks = []

    def drain():
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:                          # EIO: every writer is gone
                return
            if not chunk:
                return
            chunks.append(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        proc = subprocess.run([PPROBOT, 'export', str(bag), '--out', str(tmp_path / 'x.parquet'),
                               '--topics', 'joint_states'], stdout=subprocess.PIPE,
                              stderr=slave, timeout=120)
    finally:
        os.close(slave)
    reader.join(timeout=5)
    os.close(master)
    assert proc.returncode == 0
    drawn = b''.join(chunks).decode(errors='replace')
    assert 'export:' in drawn and f'/{TICKS} [' in drawn and 'msg/s' in drawn


def test_given_resample_then_each_instant_holds_every_topics_latest_message(run, tmp_path):
    from pprobot_tools.resample import wide_table

    bag, messages = run
    tables = read_tables(bag, vision_files=[VISION])
    wide = wide_table(tables, 1000.0)
    grid = wide.stamp_ns.to_numpy()
    assert grid[0] == T0_NS and np.all(np.diff(grid) == 1_000_000)
    assert not any(c.startswith('diagnostics') for c in wide.columns)
    for name, columns in ((JOINT_STATES, lambda m: list(m.position)),
                          (MOTOR_TORQUES, lambda m: list(m.effort)),
                          (JOINT_STATES_ABSOLUTE, lambda m: list(m.position)),
                          (GROUND_TRUTH, lambda m: [m.point.x, m.point.y])):
        rows = sorted(((_stamp(m), columns(m)) for _, m in _of(messages, name)),
                      key=lambda r: r[0])
        stamps = np.array([s for s, _ in rows])
        values = np.array([v for _, v in rows])
        at = np.searchsorted(stamps, grid, side='right') - 1     # latest stamped <= instant
        prefix = TOPICS[name].full_name.split('/pprobot/')[1].replace('/', '_')
        cols = [c for c in wide.columns if c.startswith(prefix + '_') and not c.endswith(
            ('_stamp_ns', '_z_m')) and (name != JOINT_STATES or 'absolute' not in c)]
        assert len(cols) == values.shape[1], cols
        got = wide[cols].to_numpy()
        np.testing.assert_array_equal(got[at >= 0], values[at[at >= 0]])
        assert np.isnan(got[at < 0]).all()
        held = wide[f'{prefix}_stamp_ns']
        assert held[at >= 0].astype('int64').tolist() == stamps[at[at >= 0]].tolist()
    path = tmp_path / 'wide.csv'
    proc = subprocess.run([PPROBOT, 'export', str(bag), '--out', str(path), '--resample', '1000'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    back = pd.read_csv(path)
    np.testing.assert_array_equal(back.joint_states_theta1.to_numpy(),
                                  wide.joint_states_theta1.to_numpy())


def test_given_resample_zero_then_exit_2_naming_it(run, tmp_path):
    bag, _ = run
    proc = subprocess.run([PPROBOT, 'export', str(bag), '--out', str(tmp_path / 'w.csv'),
                           '--resample', '0'], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and '--resample' in proc.stderr
    assert list(tmp_path.iterdir()) == []
