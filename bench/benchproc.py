"""Process helpers shared by the benchmarks (run as ``python bench/<name>.py``, so this folder
is on ``sys.path``): the CPU time of a process, its stop by process group, the machine's
steal time (the hypervisor running someone else on our virtual CPUs) and its speed (what a
fixed piece of work costs on our virtual CPUs now)."""
from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

__all__ = ['cpu_s', 'stop', 'steal_s', 'StealWindow', 'speed', 'Machine', 'DDS_PROFILE']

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


def _python_work() -> float:
    s = 0.0
    for i in range(100_000):
        s += (i % 7) * 0.5
    return s


def speed(repeats: int = 5) -> dict:
    """What fixed pieces of work cost on this process's CPU now, the fastest of ``repeats``:

    - ``python_loop_ms``: 10^5 iterations of a pure-Python loop, CPU time [ms];
    - ``clock_read_ns``: one ``time.monotonic_ns()`` [ns];
    - ``syscall_ns``: one system call (``getppid``) [ns].

    On the project's VM the same code's CPU figures move with the host by 2-3x within hours
    (bench/README.md, "The host's speed"): compare CPU figures across runs only where these
    agree, or alternate the runs.  About 0.1 s.
    """
    import time
    loop, clock, call = [], [], []
    for _ in range(repeats):
        t = time.process_time()
        _python_work()
        loop.append(time.process_time() - t)
        t = time.perf_counter_ns()
        for _ in range(10_000):
            time.monotonic_ns()
        clock.append((time.perf_counter_ns() - t) / 10_000)
        t = time.perf_counter_ns()
        for _ in range(10_000):
            os.getppid()
        call.append((time.perf_counter_ns() - t) / 10_000)
    return {'python_loop_ms': round(1e3 * min(loop), 2), 'clock_read_ns': round(min(clock), 1),
            'syscall_ns': round(min(call), 1)}


class Machine:
    """The machine around a bench run, for its JSON's ``machine`` object.

    ``figures`` holds ``cpus``, ``load_avg_before`` (1-minute load average) and
    ``speed_before`` (:func:`speed`) from construction; :meth:`finish` adds ``load_avg_after``,
    ``steal_percent`` (:class:`StealWindow` over the run) and ``speed_after`` to the same dict,
    so a result that already holds it is complete.
    """

    def __init__(self):
        self._steal = StealWindow()
        self.figures = {'cpus': os.cpu_count(), 'load_avg_before': round(os.getloadavg()[0], 2),
                        'speed_before': speed()}

    def finish(self) -> dict:
        self.figures['load_avg_after'] = round(os.getloadavg()[0], 2)
        self.figures['steal_percent'] = self._steal.percent()
        self.figures['speed_after'] = speed()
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
