"""Process helpers shared by the benchmarks (run as ``python bench/<name>.py``, so this folder
is on ``sys.path``): the CPU time of a process, its stop by process group, and the machine's
steal time (the hypervisor running someone else on our virtual CPUs)."""
from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

__all__ = ['cpu_s', 'stop', 'steal_s', 'StealWindow', 'Machine', 'DDS_PROFILE']

DDS_PROFILE = Path(__file__).resolve().parent.parent / 'config' / 'fastdds.xml'
"""The rig's Fast DDS profile (fast re-discovery), as scripts/run_graph.sh uses it."""

# every bench imports this module before it starts rclpy or a process: the bench itself and all
# it starts run with the rig's profile, as the graph does (unless one is set already)
os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(DDS_PROFILE))


def cpu_s(pid: int) -> float:
    """utime + stime of process ``pid`` (all its threads) [s], from ``/proc/<pid>/stat``."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def steal_s() -> float:
    """Steal time of all CPUs since boot [s], from ``/proc/stat`` (0 where not reported)."""
    for line in Path('/proc/stat').read_text().splitlines():
        if line.startswith('cpu '):
            fields = line.split()
            return int(fields[8]) / os.sysconf('SC_CLK_TCK') if len(fields) > 8 else 0.0
    return 0.0


class StealWindow:
    """Steal time over a window, in % of the machine's CPUs (100 = every CPU stolen).

    A few tenths of a percent is the normal background of the project's VM; a percent or more
    means the host is busy and every timing figure of the window is suspect.
    """

    def __init__(self):
        self.start()

    def start(self) -> None:
        import time
        self._t0, self._s0 = time.monotonic(), steal_s()

    def percent(self) -> float:
        import time
        elapsed = max(time.monotonic() - self._t0, 1e-9)
        return round(100.0 * (steal_s() - self._s0) / (elapsed * (os.cpu_count() or 1)), 3)


class Machine:
    """The machine around a bench run, for its JSON's ``machine`` object.

    ``figures`` holds ``cpus`` and ``load_avg_before`` (1-minute load average) from construction;
    :meth:`finish` adds ``load_avg_after`` and ``steal_percent`` (:class:`StealWindow` over the
    run) to the same dict, so a result that already holds it is complete.
    """

    def __init__(self):
        self._steal = StealWindow()
        self.figures = {'cpus': os.cpu_count(), 'load_avg_before': round(os.getloadavg()[0], 2)}

    def finish(self) -> dict:
        self.figures['load_avg_after'] = round(os.getloadavg()[0], 2)
        self.figures['steal_percent'] = self._steal.percent()
        return self.figures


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
