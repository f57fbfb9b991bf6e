"""Helpers of the fault-injection suite (tests/faults): the rig started node by node, a polling
monitor of its topics and diagnostics, CDR readers, network namespaces.

Imported by the suite's modules as ``faultlib`` (``tests/faults/conftest.py`` puts this folder on
``sys.path``; the suite runs with ``--import-mode=importlib``, which does not).

Every node runs with ``diagnostics_period_s`` 0.2 s (faster verdicts) and the controller without
its start-up gain check (3 s); the rest is the repository's configuration.
"""
from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, NamedTuple, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
VENV_BIN = Path(sys.executable).parent
HERE = Path(__file__).resolve().parent

NODES = ('plant', 'tracker', 'controller', 'reference')
EXECUTABLES = {'plant': 'plant_node', 'tracker': 'tracker_node', 'controller': 'controller_node',
               'reference': 'reference_node'}
PARAM_FILES = {'plant': ('rig.yaml', 'plant.yaml'), 'tracker': ('rig.yaml', 'vision.yaml'),
               'controller': ('rig.yaml', 'controller.yaml'), 'reference': ('reference.yaml',)}
DIAG_PERIOD_S = 0.2
FAST_PARAMS = {'plant': {'diagnostics_period_s': DIAG_PERIOD_S},
               'tracker': {'diagnostics_period_s': DIAG_PERIOD_S},
               'controller': {'diagnostics_period_s': DIAG_PERIOD_S, 'check_gains_at_start': False},
               'reference': {'diagnostics_period_s': DIAG_PERIOD_S}}
"""Parameters every node of a :class:`Graph` gets on top of the repository's files."""
T_NS = 500_000
"""Master clock period [ns]."""


# --- serialized messages (XCDR1 as rclpy writes it) --------------------------------------------

def stamp_of_cdr(raw: bytes) -> int:
    """``header.stamp`` [ns] of a serialized message whose first field is a Header."""
    sec, nanosec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


def point_of_cdr(raw: bytes) -> tuple[float, float]:
    """``(point.x, point.y)`` of a serialized ``geometry_msgs/PointStamped``."""
    o = '<' if raw[1] == 1 else '>'
    n = struct.unpack_from(o + 'I', raw, 12)[0]
    pos = 16 + n
    pos += -(pos - 4) % 8
    return struct.unpack_from(o + '2d', raw, pos)


def joint_state_of_cdr(raw: bytes) -> tuple[list[str], tuple, tuple, tuple]:
    """``(name, position, velocity, effort)`` of a serialized ``sensor_msgs/JointState``."""
    o = '<' if raw[1] == 1 else '>'
    u32 = struct.Struct(o + 'I')
    pos = 12
    pos += 4 + u32.unpack_from(raw, pos)[0]
    pos += -(pos - 4) % 4
    count = u32.unpack_from(raw, pos)[0]
    pos += 4
    names = []
    for _ in range(count):
        pos += -(pos - 4) % 4
        n = u32.unpack_from(raw, pos)[0]
        names.append(raw[pos + 4:pos + 3 + n].decode())
        pos += 4 + n
    fields = []
    for _ in range(3):
        pos += -(pos - 4) % 4
        n = u32.unpack_from(raw, pos)[0]
        pos += 4
        if n:
            pos += -(pos - 4) % 8
        fields.append(struct.unpack_from(f'{o}{n}d', raw, pos))
        pos += 8 * n
    return names, fields[0], fields[1], fields[2]


# --- the monitor ----------------------------------------------------------------------------------

def _polled_group():
    from rclpy.callback_groups import CallbackGroup

    class Polled(CallbackGroup):
        """Subscriptions the monitor takes from itself: an executor never runs them."""

        def can_execute(self, entity) -> bool:
            return False

        def beginning_execution(self, entity) -> bool:
            return False

        def ending_execution(self, entity) -> None:
            pass

    return Polled()


class Status(NamedTuple):
    """One ``diagnostic_msgs/DiagnosticStatus`` as the monitor received it."""

    rx_ns: int
    """Receive time, wall clock [ns]."""
    stamp_ns: int
    """``header.stamp`` of its DiagnosticArray [ns]."""
    name: str
    level: int
    """0 OK, 1 WARN, 2 ERROR, 3 STALE."""
    message: str
    values: dict


STREAMS = ('ground_truth', 'torques', 'vision', 'reference')
"""Streams a :class:`Monitor` takes by default (``joint_states`` is also available)."""


class Monitor:
    """Polls the graph's topics and ``/diagnostics`` from the test process.

    Each stream is subscribed raw with a deep history (nothing is lost while the test does
    something else for a few hundred milliseconds) in a callback group an executor never runs,
    so the probe's executor stays free for service calls.

    Parameters
    ----------
    probe : RosProbe
        The node the subscriptions belong to.
    streams : iterable of str
        Names among ``ground_truth``, ``torques``, ``vision``, ``reference``, ``joint_states``.

    Attributes
    ----------
    data : dict of str to list
        Per stream ``(receive ns, stamp ns, values)``: ``(x, y)`` of a point, the efforts of
        ``torques``, the positions of ``joint_states``.
    diagnostics : list of Status
        Every status received, oldest first.
    unreadable : int
        Samples that did not parse (skipped).
    """

    def __init__(self, probe, streams: Iterable[str] = STREAMS):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from pprobot_interfaces import (DIAGNOSTICS, END_EFFECTOR_PX, GROUND_TRUTH, JOINT_STATES,
                                        MOTOR_TORQUES, REFERENCE_PX, latched_qos)

        self.probe = probe
        group = _polled_group()
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                          reliability=ReliabilityPolicy.BEST_EFFORT)
        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                              reliability=ReliabilityPolicy.RELIABLE)
        table = {'ground_truth': (PointStamped, GROUND_TRUTH, deep, point_of_cdr),
                 'vision': (PointStamped, END_EFFECTOR_PX, deep, point_of_cdr),
                 'reference': (PointStamped, REFERENCE_PX, latched_qos(), point_of_cdr),
                 'torques': (JointState, MOTOR_TORQUES, deep,
                             lambda raw: joint_state_of_cdr(raw)[3]),
                 'joint_states': (JointState, JOINT_STATES, deep,
                                  lambda raw: joint_state_of_cdr(raw)[1])}
        self._subs = {}
        for name in streams:
            msg_type, topic, qos, parse = table[name]
            sub = probe.node.create_subscription(msg_type, topic, lambda _: None, qos,
                                                 callback_group=group, raw=True)
            self._subs[name] = (sub, msg_type, parse)
        self._diag = probe.node.create_subscription(DiagnosticArray, DIAGNOSTICS, lambda _: None,
                                                    reliable, callback_group=group)
        self._diag_type = DiagnosticArray
        self.data: dict[str, list] = {name: [] for name in self._subs}
        self.diagnostics: list[Status] = []
        self.unreadable = 0

    def poll(self) -> None:
        """Take everything pending."""
        for name, (sub, msg_type, parse) in self._subs.items():
            take, out = sub.handle.take_message, self.data[name]
            while (r := take(msg_type, True)) is not None:
                raw = r[0]
                try:
                    out.append((r[1]['received_timestamp'], stamp_of_cdr(raw), parse(raw)))
                except (struct.error, IndexError, UnicodeDecodeError):
                    self.unreadable += 1       # a test's own hostile bytes
        while (r := self._diag.handle.take_message(self._diag_type, False)) is not None:
            msg, rx = r[0], time.time_ns()
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            for status in msg.status:
                self.diagnostics.append(Status(rx, stamp, status.name, status.level[0],
                                               status.message,
                                               {kv.key: kv.value for kv in status.values}))

    def until(self, predicate: Callable[[], bool], timeout_s: float,
              every: Callable[[], None] | None = None) -> bool:
        """Poll every ~2 ms until ``predicate()``; False after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while True:
            self.poll()
            if predicate():
                return True
            if time.monotonic() >= end:
                return False
            if every is not None:
                every()
            time.sleep(0.002)

    def run(self, duration_s: float, every: Callable[[], None] | None = None) -> tuple[int, int]:
        """Poll for ``duration_s``; return the wall-clock window ``(t0, t1)`` [ns]."""
        t0 = time.time_ns()
        self.until(lambda: False, duration_s, every)
        return t0, time.time_ns()

    def statuses(self, node: str, part: str, after_ns: int = 0) -> list[Status]:
        """Statuses ``pprobot/<node>: <part>`` received after ``after_ns``, oldest first."""
        name = f'pprobot/{node}: {part}'
        return [s for s in self.diagnostics if s.name == name and s.rx_ns > after_ns]

    def status(self, node: str, part: str, after_ns: int = 0) -> dict | None:
        """Values of the newest status ``pprobot/<node>: <part>`` received after ``after_ns``."""
        found = self.statuses(node, part, after_ns)
        return found[-1].values if found else None

    def wait_status(self, node: str, part: str, predicate: Callable[[dict], bool] = lambda v: True,
                    timeout_s: float = 10.0, after_ns: int | None = None) -> Status | None:
        """The first status received after ``after_ns`` (default: now) whose values satisfy
        ``predicate``; None after ``timeout_s``."""
        after = time.time_ns() if after_ns is None else after_ns

        def found():
            return next((s for s in self.statuses(node, part, after) if predicate(s.values)), None)

        return found() if self.until(lambda: found() is not None, timeout_s) else None

    def count(self, name: str, after_ns: int = 0) -> int:
        """Messages of stream ``name`` received after ``after_ns``."""
        return sum(1 for rx, _, _ in self.data[name] if rx > after_ns)


def num(values: Mapping[str, str] | None, key: str, default: float = math.nan) -> float:
    """A numeric diagnostic value (``default`` when the status or the key is absent)."""
    if values is None or key not in values:
        return default
    return float(values[key])


# --- closed-loop error --------------------------------------------------------------------------

_RIG = []


def _rig():
    """The rig of ``config/rig.yaml`` (the nodes' camera model), built once."""
    if not _RIG:
        from pprobot_model import Rig
        _RIG.append(Rig.default())
    return _RIG[0]

def image_errors(monitor: Monitor, t0_ns: int, t1_ns: int) -> np.ndarray:
    """``|X_i* - X_i|`` [px] of every ground-truth sample stamped in ``[t0_ns, t1_ns)``.

    The true image position is the ground truth projected by the camera model of
    ``config/rig.yaml``; the reference is the one in force at the sample's stamp.
    """
    from pprobot_model.camera import project

    refs = sorted((st, xy) for _, st, xy in monitor.data['reference'])
    gt = [(st, xy) for _, st, xy in monitor.data['ground_truth'] if t0_ns <= st < t1_ns]
    if not refs or not gt:
        return np.zeros(0)
    ref_t = np.array([st for st, _ in refs])
    ref_xy = np.array([xy for _, xy in refs])
    t = np.array([st for st, _ in gt])
    true_px = project(_rig(), np.array([xy for _, xy in gt]))
    k = np.searchsorted(ref_t, t, side='right') - 1
    keep = k >= 0
    return np.linalg.norm(ref_xy[k[keep]] - true_px[keep], axis=1)


# --- the graph --------------------------------------------------------------------------------

def params_yaml(node: str, values: Mapping[str, object]) -> str:
    """A ROS 2 parameter file setting ``values`` (dotted names allowed) of node ``node``.

    A file, not ``-p name:=value``: rcl applies a command-line ``-p`` to every node (``/**``), and
    a node-specific entry of a parameter file (``/**/plant``) wins over it.
    """
    import json

    tree: dict = {}
    for name, value in values.items():
        *groups, leaf = name.split('.')
        level = tree
        for g in groups:
            level = level.setdefault(g, {})
        level[leaf] = value

    def emit(d: dict, indent: int) -> list[str]:
        lines = []
        for key, value in d.items():
            if isinstance(value, dict):
                lines += [' ' * indent + f'{key}:'] + emit(value, indent + 2)
            else:
                lines.append(' ' * indent + f'{key}: {json.dumps(value)}')
        return lines

    return '\n'.join([f'/**/{node}:', '  ros__parameters:'] + emit(tree, 4)) + '\n'


class Graph:
    """The rig's four nodes started one by one with the repository's parameter files.

    Parameters
    ----------
    node_procs : NodeProcesses
        Starts and stops the processes (by id).
    env : mapping
        Environment of every node (the test's domain).
    work_dir : Path
        Where the overlay parameter files go.
    experiment : str or None
        ``config/experiments/<experiment>.yaml`` applied to every node after its own files.
    params : mapping of str to mapping, optional
        Extra parameters per node (``{'plant': {'watchdog_timeout_s': 0.05}}``), in an overlay
        file applied last, with :data:`FAST_PARAMS`.
    prefix : mapping of str to sequence of str, optional
        A command put before a node's executable (e.g. ``ip netns exec a``).
    envs : mapping of str to mapping, optional
        A full environment per node (default ``env``).
    """

    def __init__(self, node_procs, env: Mapping[str, str], work_dir: Path,
                 experiment: str | None = 'constant',
                 params: Mapping[str, Mapping[str, object]] | None = None,
                 prefix: Mapping[str, Sequence[str]] | None = None,
                 envs: Mapping[str, Mapping[str, str]] | None = None):
        self.node_procs = node_procs
        self.env = dict(env)
        self.work_dir = Path(work_dir)
        self.experiment = experiment
        self.params = {n: {**FAST_PARAMS[n], **(params or {}).get(n, {})} for n in NODES}
        self.prefix = dict(prefix or {})
        self.envs = dict(envs or {})
        self.procs: dict[str, subprocess.Popen] = {}

    def argv(self, node: str) -> list[str]:
        """The command line of ``node``."""
        argv = [*self.prefix.get(node, ()), str(VENV_BIN / EXECUTABLES[node]), '--ros-args']
        files = [CONFIG / f for f in PARAM_FILES[node]]
        if self.experiment:
            files.append(CONFIG / 'experiments' / f'{self.experiment}.yaml')
        overlay = self.work_dir / f'{node}.overlay.yaml'
        overlay.write_text(params_yaml(node, self.params[node]))
        for f in files + [overlay]:
            argv += ['--params-file', str(f)]
        return argv

    def start(self, *nodes: str) -> None:
        """Start ``nodes`` (default: all four, controller first so it waits for the others)."""
        for node in nodes or ('controller', 'plant', 'tracker', 'reference'):
            self.procs[node] = self.node_procs(self.argv(node), env=self.envs.get(node, self.env),
                                               name=node)

    def kill(self, node: str) -> int:
        """SIGKILL ``node``'s process group; returns the wall-clock time of the kill [ns]."""
        proc = self.procs[node]
        assert proc.poll() is None, f'{node} already exited: {self.log(node)}'
        t_ns = time.time_ns()
        os.killpg(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
        return t_ns

    def alive(self) -> dict[str, bool]:
        """Which started nodes are still running."""
        return {n: p.poll() is None for n, p in self.procs.items()}

    def log(self, node: str) -> str:
        """stderr of ``node`` so far (the nodes log there)."""
        return self.node_procs.log(self.procs[node], 'stderr')[-3000:]

    def logs(self) -> str:
        """The tail of every node's stderr (for assertion messages)."""
        return '\n'.join(f'--- {n} (exit {p.poll()}):\n{self.log(n)}' for n, p in self.procs.items())

    def wait_running(self, monitor: Monitor, timeout_s: float = 30.0,
                     after_ns: int = 0) -> bool:
        """Until a controller status received after ``after_ns`` says ``running`` and (when the
        monitor takes them) 100 torques arrived after ``after_ns``; False if a node exited."""
        def done():
            if not all(self.alive().values()):
                return True
            values = monitor.status('controller', 'control', after_ns)
            flowing = 'torques' not in monitor.data or monitor.count('torques', after_ns) > 100
            return values is not None and values.get('mode') == 'running' and flowing
        return monitor.until(done, timeout_s) and all(self.alive().values())


# --- network namespaces -------------------------------------------------------------------------

def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=10, check=check)


class NetnsPair:
    """Two network namespaces ``a`` (10.<n>.0.1) and ``b`` (10.<n>.0.2) on one Ethernet segment.

    Directly a veth pair, or (``impaired``) a veth pair from each to a third namespace ``m``
    where ``tests/faults/impairment.py`` forwards the frames both ways with loss and delay.

    Attributes
    ----------
    a, b, m : str
        Namespace names (``m`` is None when not impaired).
    addr_a, addr_b : str
        IPv4 addresses in ``a`` and ``b``.
    """

    def __init__(self, tag: str, subnet: int, impaired: bool):
        self.tag, self.subnet, self.impaired = tag, subnet, impaired
        self.a, self.b = f'pp{tag}a', f'pp{tag}b'
        self.m = f'pp{tag}m' if impaired else None
        self.addr_a, self.addr_b = f'10.{subnet}.0.1', f'10.{subnet}.0.2'
        self.created: list[str] = []

    def create(self) -> None:
        """Create the namespaces and links; raises CalledProcessError on a failure."""
        for ns in (self.a, self.b) + ((self.m,) if self.m else ()):
            ip('netns', 'add', ns)
            self.created.append(ns)
            ip('-n', ns, 'link', 'set', 'lo', 'up')
        if self.m is None:
            ip('link', 'add', f'pp{self.tag}va', 'type', 'veth', 'peer', 'name', f'pp{self.tag}vb')
            links = ((self.a, f'pp{self.tag}va', self.addr_a), (self.b, f'pp{self.tag}vb', self.addr_b))
        else:
            for side in ('a', 'b'):
                ip('link', 'add', f'pp{self.tag}{side}0', 'type', 'veth', 'peer',
                    'name', f'pp{self.tag}{side}1')
                ip('link', 'set', f'pp{self.tag}{side}1', 'netns', self.m)
                ip('-n', self.m, 'link', 'set', f'pp{self.tag}{side}1', 'promisc', 'on', 'up')
            links = ((self.a, f'pp{self.tag}a0', self.addr_a), (self.b, f'pp{self.tag}b0', self.addr_b))
        for ns, dev, addr in links:
            ip('link', 'set', dev, 'netns', ns)
            ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            ip('-n', ns, 'link', 'set', dev, 'up')
            # Fast DDS sends its discovery to 239.255.0.1: route multicast out of the link
            ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev)

    @property
    def forward_links(self) -> tuple[str, str]:
        """The two interfaces of ``m`` the impairment forwards between."""
        return f'pp{self.tag}a1', f'pp{self.tag}b1'

    def exec_prefix(self, ns: str) -> list[str]:
        """``ip netns exec <ns>``."""
        return ['ip', 'netns', 'exec', ns]

    def delete(self) -> None:
        """Delete every namespace created (their interfaces go with them)."""
        for ns in reversed(self.created):
            ip('netns', 'delete', ns, check=False)
        self.created.clear()
