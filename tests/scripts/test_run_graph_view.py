"""scripts/run_graph.sh --view: robot_markers_node and pprobot view start with the graph (plant
and tracker only, to stay short), the viewer relays the markers, and both are stopped cleanly
with the rest; no process of the run is left behind."""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import uuid
from pathlib import Path

from scriptlib import DEFAULT_SIGINT

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / 'scripts' / 'run_graph.sh'


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _processes_with(marker: str) -> list[int]:
    needle = f'PPROBOT_TEST_MARKER={marker}'.encode()
    found = []
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if needle in (entry / 'environ').read_bytes():
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


def test_given_view_then_markers_and_viewer_run_and_stop_cleanly(tmp_path, ros_env):
    port, marker = _free_port(), uuid.uuid4().hex
    log_dir = tmp_path / 'logs'
    argv = [*DEFAULT_SIGINT, 'bash', str(SCRIPT), '--domain-id', ros_env['ROS_DOMAIN_ID'], '--log-dir', str(log_dir),
            '--health-timeout', '60', '--no-controller', '--no-reference', '--duration', '3',
            '--view', str(port)]
    proc = subprocess.Popen(argv, env={**ros_env, 'PPROBOT_TEST_MARKER': marker},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        leftovers = _processes_with(marker)
        for pid in leftovers:
            os.kill(pid, signal.SIGKILL)
    assert not leftovers, f'processes left behind: {leftovers}'
    assert proc.returncode == 0, out
    assert f'Foxglove: ws://127.0.0.1:{port}' in out, out
    for name in ('robot_markers', 'viewer'):
        assert f'stopped {name} (exit 0)' in out, out
    viewer_log = (log_dir / 'viewer.log').read_text()
    assert f'ws://127.0.0.1:{port} (read-only' in viewer_log
    relayed = int(re.search(r'/pprobot/robot_markers (\d+)', viewer_log).group(1))
    assert relayed >= 30, viewer_log          # ~3 s at 30 Hz, from the plant's joint states
