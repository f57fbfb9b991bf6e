"""Process helpers shared by the benchmarks (run as ``python bench/<name>.py``, so this folder
is on ``sys.path``): the CPU time of a process and its stop by process group."""
from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

__all__ = ['cpu_s', 'stop']


def cpu_s(pid: int) -> float:
    """utime + stime of process ``pid`` (all its threads) [s], from ``/proc/<pid>/stat``."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def stop(proc: subprocess.Popen, grace_s: tuple = (5.0, 3.0, 3.0)) -> int | None:
    """SIGINT the process group ``proc`` leads, then SIGTERM, then SIGKILL, waiting the
    matching ``grace_s`` entry after each (None: without limit) while it lives.

    Returns the exit code (None if it outlived a bounded wait after SIGKILL).
    """
    for sig, wait_s in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), grace_s):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            continue
    return proc.returncode
