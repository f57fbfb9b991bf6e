"""scripts/run_graph.sh: health check, clean stop by id, crash detection, subset of nodes, and no
process left behind in any of these cases.

Every run gets a unique marker in its environment; afterwards no process on the machine may carry
it (``/proc/<pid>/environ``), whatever happened.  Runs use the plant and the tracker (a subset:
``--no-controller --no-reference``) to stay short on two cores.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import pytest

from scriptlib import DEFAULT_SIGINT

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / 'scripts' / 'run_graph.sh'
SUBSET = ['--no-controller', '--no-reference']


def _processes_with(marker: str) -> list[int]:
    found = []
    needle = f'PPROBOT_TEST_MARKER={marker}'.encode()
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle in (entry / 'environ').read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


@pytest.fixture
def graph(tmp_path, ros_env):
    """Start run_graph.sh in its own process group; yields a starter; at teardown the script's
    group is stopped if still running and no marked process may remain."""
    marker = uuid.uuid4().hex
    started = []

    def start(*args, log_dir=None):
        env = {**ros_env, 'PPROBOT_TEST_MARKER': marker}
        log_dir = log_dir or tmp_path / 'logs'
        argv = [*DEFAULT_SIGINT, 'bash', str(SCRIPT), '--domain-id', ros_env['ROS_DOMAIN_ID'],
                '--log-dir', str(log_dir), '--health-timeout', '15', *args]
        out = open(tmp_path / 'run_graph.out', 'wb')
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        proc.output = lambda: (tmp_path / 'run_graph.out').read_text(errors='replace')
        proc.log_dir = log_dir
        started.append((proc, out))
        return proc

    yield start
    for proc, out in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        out.close()
    leftovers = _processes_with(marker)
    for pid in leftovers:  # do not leave them to other tests, but fail
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not leftovers, f'processes left behind: {leftovers}'


def _pids(log_dir: Path) -> dict[str, int]:
    pids = {}
    path = log_dir / 'pids'
    if path.exists():
        for line in path.read_text().splitlines():
            name, pid = line.split()
            pids[name] = int(pid)
    return pids


def _wait_for(predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def test_given_a_subset_and_a_duration_then_healthy_recorded_and_stopped_cleanly(graph, tmp_path):
    bag = tmp_path / 'bag'
    proc = graph(*SUBSET, '--duration', '2', '--record', str(bag))
    assert proc.wait(timeout=90) == 0, proc.output()
    out = proc.output()
    assert 'healthy: plant' in out and 'healthy: tracker' in out
    assert 'run_graph: done' in out
    for name in ('recorder', 'plant', 'tracker'):
        assert f'stopped {name} (exit 0)' in out, out
        assert (proc.log_dir / f'{name}.log').exists()
    assert set(_pids(proc.log_dir)) == {'recorder', 'plant', 'tracker'}
    assert 'ROS_DOMAIN_ID=' in (proc.log_dir / 'env.sh').read_text()
    from pprobot_tools.bagfile import STATE_CLOSED, bag_state, open_reader
    assert bag_state(bag) == STATE_CLOSED
    reader = open_reader(bag)
    try:
        counts = {t: info.msgcount for t, info in reader.topics.items()}
    finally:
        reader.close()
    assert counts['/pprobot/joint_states'] > 1000
    assert counts['/pprobot/end_effector_px'] > 100


def test_given_udp_then_healthy_without_shared_memory_and_env_sh_says_how(graph):
    # still this host only: SUBNET discovery, but the profile keeps every participant on 127.0.0.1
    proc = graph(*SUBSET, '--udp', '--duration', '4')
    assert _wait_for(lambda: 'all up' in proc.output() or proc.poll() is not None, 60), \
        proc.output()
    pids = _pids(proc.log_dir)
    # Fast DDS maps a /dev/shm/fastrtps_* segment per participant over shared memory
    mapped = {name: [line.split()[-1] for line in Path(f'/proc/{pid}/maps').read_text()
                     .splitlines() if '/dev/shm/fastrtps_' in line]
              for name, pid in pids.items()}
    assert proc.wait(timeout=90) == 0, proc.output()
    assert mapped == {'plant': [], 'tracker': []}, mapped
    out = proc.output()
    assert 'healthy: plant' in out and 'healthy: tracker' in out
    env_sh = (proc.log_dir / 'env.sh').read_text()
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET' in env_sh
    assert 'config/fastdds-udp.xml' in env_sh


def test_given_a_node_with_a_bad_parameter_then_everything_stops_and_it_is_named(graph,
                                                                                 tmp_path):
    overlay = tmp_path / 'bad.yaml'
    overlay.write_text('/**/plant:\n  ros__parameters:\n    watchdog_timeout_s: -1.0\n')
    proc = graph(*SUBSET, '--duration', '30', '--experiment', str(overlay))
    assert proc.wait(timeout=60) == 1, proc.output()
    out = proc.output()
    assert 'plant exited with code 2' in out
    assert 'FAILED: plant' in out
    assert 'watchdog_timeout_s' in out            # the node's own message, from its log
    assert 'stopped tracker' in out


def test_given_a_node_killed_mid_run_then_everything_stops_and_it_is_named(graph):
    proc = graph(*SUBSET, '--duration', '60')
    assert _wait_for(lambda: 'all up' in proc.output() or proc.poll() is not None, 60), \
        proc.output()
    pids = _pids(proc.log_dir)
    os.kill(pids['tracker'], signal.SIGKILL)
    assert proc.wait(timeout=30) == 1, proc.output()
    out = proc.output()
    assert 'tracker exited with code 137' in out
    assert 'FAILED: tracker died during the run' in out
    assert 'stopped plant (exit 0)' in out


def test_given_ctrl_c_then_every_node_is_stopped_by_sigint(graph):
    proc = graph(*SUBSET)
    assert _wait_for(lambda: 'all up' in proc.output() or proc.poll() is not None, 60), \
        proc.output()
    os.killpg(proc.pid, signal.SIGINT)   # the terminal's Ctrl-C reaches the script's group
    assert proc.wait(timeout=30) == 0, proc.output()
    out = proc.output()
    assert 'stopped tracker (exit 0)' in out and 'stopped plant (exit 0)' in out


def test_given_bad_usage_then_exit_2(graph, tmp_path):
    proc = graph('--no-such-option')
    assert proc.wait(timeout=30) == 2
    assert 'unknown option' in proc.output()
    existing = tmp_path / 'exists'
    existing.mkdir()
    proc = graph('--record', str(existing))
    assert proc.wait(timeout=30) == 2
    assert 'not overwriting' in proc.output()
    proc = graph('--udp', '--network')
    assert proc.wait(timeout=30) == 2
    assert 'FASTDDS_BUILTIN_TRANSPORTS=UDPv4' in proc.output()
