"""Shared fixtures for tests that run ROS 2 nodes, in their own processes or in the test.

Every test gets its own DDS domain, so node tests never see each other's traffic, not even when
two test suites run on one machine; discovery stays on the local host.

Fixtures
--------
``ros_env`` : dict
    Environment for node processes: a copy of ``os.environ`` with a unique ``ROS_DOMAIN_ID``
    (1..100) for this test, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``PYTHONUNBUFFERED=1``,
    ``PYTHONFAULTHANDLER=1`` and the virtual environment's ``bin`` first on ``PATH``.
    ``int(ros_env['ROS_DOMAIN_ID'])`` is the domain.
``node_procs`` : :class:`NodeProcesses`
    ``node_procs(argv, env=None, name=None) -> subprocess.Popen`` starts a process in its own
    process group (env defaults to ``ros_env``), stdout and stderr to
    ``tmp_path/<name>.stdout.log`` / ``.stderr.log``.  Every process started is stopped at
    teardown, by its process-group id, even when the test failed: SIGINT, 3 s, SIGTERM, 2 s,
    SIGABRT (Python writes every thread's stack to the stderr log), 2 s, SIGKILL.
    ``node_procs.stop(proc)`` does the same earlier and returns the exit code;
    ``node_procs.wait(proc, timeout_s)`` waits for an exit and fails with the stacks of a
    process that hangs; ``node_procs.log(proc, 'stderr')`` reads a log.
``ros_probe`` : callable
    ``ros_probe(name='probe', namespace=NAMESPACE, domain_id=None) -> RosProbe``: an rclpy node
    in the test process, in its own ``rclpy.Context`` initialised on the test's domain (or
    ``domain_id``; no global rclpy state is touched), with helpers to publish, collect messages
    and wait with a timeout.  Closed at teardown.
``ros_env_b`` : dict
    Like ``ros_env`` on another domain of this test only: for tests of two graphs that must not
    see each other (``ros_probe(..., domain_id=int(ros_env_b['ROS_DOMAIN_ID']))`` probes it).
``module_ros_env``, ``module_node_procs``, ``module_ros_probe``
    The same three for a whole test module: one domain, processes and probes shared by the
    module's tests (e.g. one running graph that several tests inject faults into), stopped and
    closed after the module's last test.

``scriptlib.py`` beside this file (put on ``sys.path`` here) holds what the tests of the shell
scripts share.

Tests that use ``node_procs``, ``ros_probe`` or a ``ros_env`` fixture are marked ``node``
automatically (``pytest -m "not node"`` skips them); mark the module
``pytestmark = pytest.mark.node`` too so the intent is visible, and mark any other test that
puts something on a DDS domain.  ``scripts/test.sh`` runs the other tests in parallel
(pytest-xdist), then the node tests one at a time, alone on the machine.

Example
-------
::

    pytestmark = pytest.mark.node

    def test_given_an_image_then_a_pixel(ros_env, node_procs, ros_probe):
        proc = node_procs(['tracker_node'], name='tracker')
        probe = ros_probe()
        points = probe.collect(PointStamped, END_EFFECTOR_PX, sensor_qos())
        pub = probe.publisher(Image, CAMERA_IMAGE, sensor_qos())
        assert probe.wait_for_match(pub) and probe.wait_for_match(probe.subscription_of(points))
        pub.publish(image)
        assert probe.wait_for_messages(points, 1, timeout_s=3.0), node_procs.log(proc, 'stderr')
"""
from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import pytest

__all__ = ['NodeProcesses', 'RosProbe', 'make_ros_env', 'next_domain_id']

_FIXTURES_OF_NODE_TESTS = {'node_procs', 'ros_probe', 'ros_env', 'ros_env_b', 'module_node_procs',
                           'module_ros_probe', 'module_ros_env'}
_DOMAIN_OFFSET = os.getpid() % 100
_domain_counter = itertools.count()
_VENV_BIN = str(Path(sys.executable).parent)
sys.path.insert(0, str(Path(__file__).resolve().parent))


def next_domain_id() -> int:
    """A ROS domain id in 1..100 not used before by this pytest process (until 100 tests).

    Counter-based and offset by the process id, so two pytest processes (two suites, or two
    xdist workers) on one machine very likely use different domains at the same time.
    """
    return 1 + (_DOMAIN_OFFSET + next(_domain_counter)) % 100


def pytest_collection_modifyitems(config, items):
    """Mark every test that starts nodes or uses an in-test node with ``node``.

    No test is run again after a failure: closed-loop results are asserted in lockstep (marker
    ``lockstep``), where they do not depend on the host; the real-time node tests assert
    counts, survival and structure, and rates only as sanity bounds far below nominal (the
    figures are the benches').
    """
    for item in items:
        if _FIXTURES_OF_NODE_TESTS & set(getattr(item, 'fixturenames', ())) or \
                item.get_closest_marker('lockstep'):
            item.add_marker(pytest.mark.node)


# the rig's Fast DDS profile (config/fastdds.xml: fast re-discovery) for this process's probes
# and every process a test starts, as scripts/run_graph.sh does
os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE',
                      str(Path(__file__).resolve().parent.parent / 'config' / 'fastdds.xml'))


def make_ros_env() -> dict[str, str]:
    """A copy of ``os.environ`` for node processes on a new domain (see ``ros_env``)."""
    env = dict(os.environ)
    env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated in Jazzy; conflicts with the range below
    env['ROS_DOMAIN_ID'] = str(next_domain_id())
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env['PYTHONFAULTHANDLER'] = '1'  # SIGABRT writes every thread's Python stack to stderr
    env['PATH'] = _VENV_BIN + os.pathsep + env.get('PATH', '')
    return env


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for node processes, on a DDS domain of this test only (see module doc)."""
    return make_ros_env()


@pytest.fixture
def ros_env_b(ros_env) -> dict[str, str]:
    """A second environment for node processes, on another domain of this test only."""
    env = make_ros_env()
    assert env['ROS_DOMAIN_ID'] != ros_env['ROS_DOMAIN_ID']
    return env


@pytest.fixture(scope='module')
def module_ros_env() -> dict[str, str]:
    """Environment for node processes, on a DDS domain of this test module only."""
    return make_ros_env()


_SETPRIV = shutil.which('setpriv')
_DIE_WITH_THE_TEST = (_SETPRIV, '--pdeathsig', 'KILL', '--') if _SETPRIV else ()
"""Put before a node's command: the kernel kills it when the test process dies (util-linux's
``setpriv --pdeathsig``, which then execs the command; nothing where it is missing).  A test
process that cannot run its teardown leaves no node behind: once pytest died of a segmentation
fault inside rclpy's ``destroy_node`` in a fixture's teardown, and the rig it had started, two
SCHED_FIFO loops at 2 kHz, ran on, and three more runs of the test failed beside it."""


class NodeProcesses:
    """Starts processes for one test and stops all of them at its end (the ``node_procs`` fixture).

    Parameters
    ----------
    log_dir : Path
        Where the ``<name>.stdout.log`` / ``<name>.stderr.log`` files go.
    default_env : mapping
        Environment of a process started without ``env``.
    """

    SIGINT_WAIT_S = 3.0
    SIGTERM_WAIT_S = 2.0
    SIGABRT_WAIT_S = 2.0

    def __init__(self, log_dir: Path, default_env: Mapping[str, str]):
        self._log_dir = Path(log_dir)
        self._default_env = dict(default_env)
        self._procs: list[subprocess.Popen] = []
        self._names: set[str] = set()

    def __call__(self, argv: Sequence[str], env: Mapping[str, str] | None = None,
                 name: str | None = None) -> subprocess.Popen:
        """Start ``argv`` in its own process group; return the Popen.

        Parameters
        ----------
        argv : sequence of str
            Command; a bare ``argv[0]`` (``'tracker_node'``) is looked up in the virtual
            environment's ``bin`` first, then on the env's ``PATH``.
        env : mapping, optional
            Full environment of the process (default ``ros_env``); build it as
            ``{**ros_env, 'X': '1'}`` to keep the test's domain.
        name : str, optional
            Log file stem (default: the executable's name, made unique with a counter).

        Returns
        -------
        subprocess.Popen
            With extra attributes ``stdout_log`` and ``stderr_log`` (Path).
        """
        env = dict(self._default_env if env is None else env)
        argv = [str(a) for a in argv]
        if os.sep not in argv[0]:
            found = shutil.which(argv[0], path=_VENV_BIN) or \
                shutil.which(argv[0], path=env.get('PATH', ''))
            if found is None:
                raise FileNotFoundError(f'{argv[0]}: not in {_VENV_BIN} nor on PATH')
            argv[0] = found
        stem = name or Path(argv[0]).name
        unique, k = stem, 1
        while unique in self._names:
            k += 1
            unique = f'{stem}-{k}'
        self._names.add(unique)
        stdout_log = self._log_dir / f'{unique}.stdout.log'
        stderr_log = self._log_dir / f'{unique}.stderr.log'
        with open(stdout_log, 'wb') as out, open(stderr_log, 'wb') as err:
            proc = subprocess.Popen([*_DIE_WITH_THE_TEST, *argv], env=env, stdout=out, stderr=err,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        proc.stdout_log = stdout_log
        proc.stderr_log = stderr_log
        self._procs.append(proc)
        return proc

    @staticmethod
    def wait_for_output(proc: subprocess.Popen, text: str, timeout_s: float = 20.0) -> bool:
        """True once ``text`` appears in ``proc``'s stdout log; False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if proc.stdout_log.exists() and text in proc.stdout_log.read_text(errors='replace'):
                return True
            time.sleep(0.05)
        return False

    def wait(self, proc: subprocess.Popen, timeout_s: float) -> int:
        """Wait ``timeout_s`` [s] for ``proc`` to exit; return its exit code.

        Raises
        ------
        AssertionError
            When it is still running then: it is aborted (:meth:`abort`: its stacks go to its
            stderr) and the message holds the end of its stderr, so a hang says where it hung.
        """
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pass
        self.abort(proc)
        name = proc.stderr_log.name.removesuffix('.stderr.log')
        raise AssertionError(f'{name}: still running after {timeout_s:g} s; aborted, its '
                             f'stderr ends:\n{self.log(proc)[-6000:]}')

    def abort(self, proc: subprocess.Popen) -> int:
        """SIGABRT to ``proc`` (with ``PYTHONFAULTHANDLER``, which ``ros_env`` sets, Python first
        writes every thread's stack to stderr), then, :attr:`SIGABRT_WAIT_S` later, SIGKILL to
        its group; return the exit code.  For a process that does not stop when asked."""
        if proc.poll() is not None:
            return proc.returncode
        self._signal(proc, signal.SIGABRT, group=False)
        deadline = time.monotonic() + self.SIGABRT_WAIT_S
        while time.monotonic() < deadline and not self._exited(proc):
            time.sleep(0.02)
        self._signal(proc, signal.SIGKILL)  # the leader is not reaped yet: its group id is ours
        return proc.wait()

    @staticmethod
    def _exited(proc: subprocess.Popen) -> bool:
        """True once ``proc`` has exited, without reaping it (its group id stays reserved)."""
        try:
            return os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
        except ChildProcessError:
            return True

    @staticmethod
    def _signal(proc: subprocess.Popen, sig: int, group: bool = True) -> None:
        """``sig`` to the group ``proc`` leads (start_new_session), or to ``proc`` alone."""
        try:
            (os.killpg if group else os.kill)(proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, proc: subprocess.Popen, sigint_wait_s: float | None = None) -> int:
        """Stop ``proc`` and its group: SIGINT, wait 3 s (or ``sigint_wait_s``), SIGTERM, wait
        2 s, then :meth:`abort` (SIGABRT, its stacks to its log; 2 s; SIGKILL).

        The group is signalled only while its leader ``proc`` has not been reaped, so the
        signal never reaches a process that reused the id.

        Returns
        -------
        int
            The exit code (negative: killed by that signal).
        """
        if proc.poll() is None:
            first = self.SIGINT_WAIT_S if sigint_wait_s is None else sigint_wait_s
            for sig, wait_s in ((signal.SIGINT, first), (signal.SIGTERM, self.SIGTERM_WAIT_S)):
                self._signal(proc, sig)
                try:
                    return proc.wait(timeout=wait_s)
                except subprocess.TimeoutExpired:
                    continue
            return self.abort(proc)
        # once the leader is reaped its id may be reused: never signal that group again
        return proc.returncode

    def stop_all(self) -> None:
        """Stop every process started, newest first."""
        for proc in reversed(self._procs):
            self.stop(proc)

    @staticmethod
    def log(proc: subprocess.Popen, stream: str = 'stderr') -> str:
        """Text written so far by ``proc`` to ``'stdout'`` or ``'stderr'``."""
        path = proc.stdout_log if stream == 'stdout' else proc.stderr_log
        return path.read_text(errors='replace')


@pytest.fixture
def node_procs(tmp_path, ros_env):
    """Start processes on the test's domain; all are stopped at teardown (see module doc)."""
    procs = NodeProcesses(tmp_path, ros_env)
    try:
        yield procs
    finally:
        procs.stop_all()


class RosProbe:
    """An rclpy node in its own context on a given domain, with waiting helpers.

    Parameters
    ----------
    domain_id : int
        ROS domain (the test's: ``int(ros_env['ROS_DOMAIN_ID'])``).
    name : str
        Node name.
    namespace : str
        Node namespace (``pprobot_interfaces.NAMESPACE`` for the graph's relative topics).
    """

    def __init__(self, domain_id: int, name: str = 'probe', namespace: str = '/'):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._subscriptions: dict[int, object] = {}

    def publisher(self, msg_type, topic: str, qos):
        """``node.create_publisher(msg_type, topic, qos)``."""
        return self.node.create_publisher(msg_type, topic, qos)

    def collect(self, msg_type, topic: str, qos, raw: bool = False) -> list:
        """Subscribe ``topic`` and return the list every received message is appended to.

        With ``raw=True`` the list receives ``(receive time ns, serialized bytes)`` tuples, the
        time taken from ``time.time_ns()`` in the callback.
        """
        messages: list = []
        if raw:
            def callback(data):
                messages.append((time.time_ns(), data))
        else:
            callback = messages.append
        sub = self.node.create_subscription(msg_type, topic, callback, qos, raw=raw)
        self._subscriptions[id(messages)] = sub
        return messages

    def subscription_of(self, messages: list):
        """The subscription that fills a list returned by :meth:`collect`."""
        return self._subscriptions[id(messages)]

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        """Spin the probe until ``predicate()`` is true; False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            self.executor.spin_once(timeout_sec=min(0.05, remaining))

    def wait_for_messages(self, messages: list, count: int = 1, timeout_s: float = 5.0) -> bool:
        """Spin until ``len(messages) >= count``; False after ``timeout_s``."""
        return self.spin_until(lambda: len(messages) >= count, timeout_s)

    def wait_for_match(self, endpoint, count: int = 1, timeout_s: float = 10.0) -> bool:
        """Spin until a publisher has ``count`` matched subscriptions (or a subscription
        ``count`` matched publishers); False after ``timeout_s``.  Use it before publishing
        to a node that was just started: discovery takes a fraction of a second."""
        if hasattr(endpoint, 'get_subscription_count'):
            matched = endpoint.get_subscription_count
        else:
            matched = endpoint.get_publisher_count
        return self.spin_until(lambda: matched() >= count, timeout_s)

    def close(self) -> None:
        """Destroy the node and shut the context down (idempotent)."""
        if self.context is None:
            return
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
        self.context = None


@pytest.fixture(scope='module')
def module_node_procs(tmp_path_factory, module_ros_env):
    """Start processes on the module's domain; all are stopped after the module's last test."""
    procs = NodeProcesses(tmp_path_factory.mktemp('module_nodes'), module_ros_env)
    try:
        yield procs
    finally:
        procs.stop_all()


def _probe_factory(env: Mapping[str, str], monkeypatch: pytest.MonkeyPatch):
    """Generator behind ``ros_probe`` and ``module_ros_probe``: yields the factory, then
    closes every probe it made."""
    from pprobot_interfaces.contract import NAMESPACE

    # the test process itself discovers on the local host only, like the nodes it starts
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    probes: list[RosProbe] = []

    def make(name: str = 'probe', namespace: str = NAMESPACE,
             domain_id: int | None = None) -> RosProbe:
        domain = int(env['ROS_DOMAIN_ID']) if domain_id is None else int(domain_id)
        probe = RosProbe(domain, name, namespace)
        probes.append(probe)
        return probe

    try:
        yield make
    finally:
        for probe in reversed(probes):
            probe.close()


@pytest.fixture
def ros_probe(ros_env, monkeypatch):
    """Factory of :class:`RosProbe` nodes on the test's domain; all closed at teardown."""
    yield from _probe_factory(ros_env, monkeypatch)


@pytest.fixture(scope='module')
def module_ros_probe(module_ros_env):
    """Factory of :class:`RosProbe` nodes on the module's domain; closed after the module."""
    with pytest.MonkeyPatch.context() as monkeypatch:
        yield from _probe_factory(module_ros_env, monkeypatch)


def _probe_sched_fifo() -> str | None:
    """None when this process may switch a thread to SCHED_FIFO (root or CAP_SYS_NICE, and the
    container lets it), else the OS's refusal; probed with the standard library in a throw-away
    thread, so pytest's own threads keep their policy."""
    out: dict = {}

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            out['refusal'] = None
        except (OSError, AttributeError) as exc:
            out['refusal'] = f'SCHED_FIFO refused here: {exc}'

    import threading
    thread = threading.Thread(target=probe)
    thread.start()
    thread.join(10)
    return out.get('refusal', 'SCHED_FIFO probe did not finish')


@pytest.fixture(scope='session')
def sched_fifo_refusal() -> str | None:
    """None where SCHED_FIFO is granted (as root on this machine), else why not: tests assert the
    granted policy where it is granted and the refusal (or skip) where it is not."""
    return _probe_sched_fifo()
