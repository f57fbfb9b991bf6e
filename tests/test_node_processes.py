"""The processes a test starts through ``node_procs`` die with the test process, even when it
cannot run its teardown (``conftest._DIE_WITH_THE_TEST``)."""
from __future__ import annotations

import os
import shutil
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
