"""The processes a test starts through ``node_procs``: they die with the test process, even when it
cannot run its teardown (``conftest._DIE_WITH_THE_TEST``), and one that hangs leaves its stacks."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def _dead(pid: int) -> bool:
    """No process ``pid``, or only its zombie."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] == 'Z'
    except FileNotFoundError:
        return True


@pytest.mark.skipif(shutil.which('setpriv') is None, reason='util-linux setpriv not installed')
def test_given_the_test_process_killed_then_the_processes_it_started_die_with_it(tmp_path):
    parent = tmp_path / 'parent.py'
    parent.write_text(textwrap.dedent(f'''
        import os, sys, time
        sys.path.insert(0, {str(HERE)!r})
        from conftest import NodeProcesses
        child = NodeProcesses({str(tmp_path)!r}, dict(os.environ))(['sleep', '600'], name='child')
        print(child.pid, flush=True)
        time.sleep(600)
    '''))
    proc = subprocess.Popen([sys.executable, str(parent)], stdout=subprocess.PIPE, text=True)
    child = None
    try:
        child = int(proc.stdout.readline())
        time.sleep(0.2)
        assert not _dead(child), 'the child did not start'
        proc.kill()                                 # no teardown, no finally: as a segfault
        proc.wait(timeout=10)
        end = time.monotonic() + 5.0
        while not _dead(child) and time.monotonic() < end:
            time.sleep(0.05)
        assert _dead(child), f'pid {child} outlived the process that started it'
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if child is not None and not _dead(child):
            os.kill(child, 9)


HANGS = textwrap.dedent('''
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

    def stuck_in_here():
        print('started', flush=True)
        time.sleep(600)

    stuck_in_here()
''')
"""A process that ignores the polite signals, hung in a function we can look for."""


def test_given_a_process_that_hangs_then_waiting_for_its_exit_fails_with_its_stack(
        node_procs, tmp_path):
    script = tmp_path / 'hangs.py'
    script.write_text(HANGS)
    proc = node_procs([sys.executable, script], name='hangs')
    assert node_procs.wait_for_output(proc, 'started', timeout_s=20.0)
    with pytest.raises(AssertionError) as failed:
        node_procs.wait(proc, timeout_s=0.5)
    assert 'hangs: still running after 0.5 s' in str(failed.value)
    assert 'in stuck_in_here' in str(failed.value), str(failed.value)
    assert proc.returncode == -signal.SIGABRT


def test_given_a_process_that_ignores_sigint_and_sigterm_then_stop_leaves_its_stack_in_its_log(
        node_procs, tmp_path, monkeypatch):
    script = tmp_path / 'hangs.py'
    script.write_text(HANGS)
    proc = node_procs([sys.executable, script], name='hangs')
    assert node_procs.wait_for_output(proc, 'started', timeout_s=20.0)
    monkeypatch.setattr(node_procs, 'SIGINT_WAIT_S', 0.2)
    monkeypatch.setattr(node_procs, 'SIGTERM_WAIT_S', 0.2)
    assert node_procs.stop(proc) == -signal.SIGABRT
    assert 'in stuck_in_here' in node_procs.log(proc, 'stderr')
