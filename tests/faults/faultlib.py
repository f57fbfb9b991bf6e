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
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, NamedTuple, Sequence

import numpy as np

from pprobot_interfaces.cdr import RawJointState, read_point_stamped
from pprobot_interfaces import MessageRejected
from pprobot_interfaces.realtime import PolledCallbackGroup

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
HEAR_TIMEOUT_S = 15.0
"""How long :meth:`Graph.restart` waits for a restarted node to hear its peers [s] (a restart
beside two busy loops heard them 1.1-5.1 s after its start)."""
HEARING = {
    'controller': ('control',
                   lambda v: all(float(v[k]) >= 0.0 for k in v if k.endswith('_age_ms'))),
    'tracker': ('tracking', lambda v: float(v.get('frames', 0)) > 0),
}
"""Per node, the diagnostics part and the predicate on its values that say a restarted node
hears its peers: every input of the controller received once (an input never received has age
-1), a frame received by the tracker."""
FAST_PARAMS = {'plant': {'diagnostics_period_s': DIAG_PERIOD_S},
               'tracker': {'diagnostics_period_s': DIAG_PERIOD_S},
               'controller': {'diagnostics_period_s': DIAG_PERIOD_S, 'check_gains_at_start': False},
               'reference': {'diagnostics_period_s': DIAG_PERIOD_S}}
"""Parameters every node of a :class:`Graph` gets on top of the repository's files."""
LOCKSTEP_DIAG_PERIOD_S = 0.1
"""The nodes' /diagnostics period in a lockstep :class:`Graph` [s of simulated time].

The nodes' diagnostics timers run on simulated time there, so :data:`DIAG_PERIOD_S` would be
0.2 / (real-time factor) of wall time between two statuses: 2.7 s at the 0.073 of a slow host.
A test waiting for a status after an event (test_hostile.py waits for two or three per kind)
waited most of that for nothing; 0.1 s is the plant's smallest."""
T_NS = 500_000
"""Master clock period [ns]."""


# --- serialized messages (XCDR1 as rclpy writes it) --------------------------------------------

def stamp_of_cdr(raw: bytes) -> int:
    """``header.stamp`` [ns] of a serialized message whose first field is a Header."""
    sec, nanosec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


def point_of_cdr(raw: bytes) -> tuple[float, float]:
    """``(point.x, point.y)`` of a serialized ``geometry_msgs/PointStamped`` (the controller's
    reader, :func:`pprobot_interfaces.cdr.read_point_stamped`)."""
    point = read_point_stamped(raw).point
    return point.x, point.y


# --- the monitor ----------------------------------------------------------------------------------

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
        self.group = group = PolledCallbackGroup()
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                          reliability=ReliabilityPolicy.BEST_EFFORT)
        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                              reliability=ReliabilityPolicy.RELIABLE)
        table = {'ground_truth': (PointStamped, GROUND_TRUTH, deep, point_of_cdr),
                 'vision': (PointStamped, END_EFFECTOR_PX, deep, point_of_cdr),
                 'reference': (PointStamped, REFERENCE_PX, latched_qos(), point_of_cdr),
                 'torques': (JointState, MOTOR_TORQUES, deep,
                             lambda raw: RawJointState.parse(raw).effort),
                 'joint_states': (JointState, JOINT_STATES, deep,
                                  lambda raw: RawJointState.parse(raw).position)}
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
                except (MessageRejected, struct.error, IndexError):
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

def errors_px(ref_ns, ref_px, gt_ns, gt_m) -> np.ndarray:
    """``|X_i* - X_i|`` [px] at each ground-truth sample, the reference being the one in force at
    the sample's stamp (samples before the first reference are dropped).

    Parameters
    ----------
    ref_ns, ref_px : (k,), (k, 2)
        Reference stamps [ns] and set-points [px], any order.
    gt_ns, gt_m : (n,), (n, 2)
        Ground-truth stamps [ns] and positions [m]; projected by the camera model of
        ``config/rig.yaml``.
    """
    from pprobot_model.camera import project

    ref_ns, gt_ns = np.asarray(ref_ns, dtype=np.int64), np.asarray(gt_ns, dtype=np.int64)
    if ref_ns.size == 0 or gt_ns.size == 0:
        return np.zeros(0)
    order = np.argsort(ref_ns, kind='stable')
    ref_ns, ref_px = ref_ns[order], np.asarray(ref_px, dtype=float).reshape(-1, 2)[order]
    true_px = project(_rig(), np.asarray(gt_m, dtype=float).reshape(-1, 2))
    k = np.searchsorted(ref_ns, gt_ns, side='right') - 1
    keep = k >= 0
    return np.linalg.norm(ref_px[k[keep]] - true_px[keep], axis=1)


def image_errors(monitor: Monitor, t0_ns: int, t1_ns: int) -> np.ndarray:
    """:func:`errors_px` of the ground-truth samples a monitor took, stamped in
    ``[t0_ns, t1_ns)``."""
    gt = [(st, xy) for _, st, xy in monitor.data['ground_truth'] if t0_ns <= st < t1_ns]
    refs = [(st, xy) for _, st, xy in monitor.data['reference']]
    return errors_px([st for st, _ in refs], [xy for _, xy in refs],
                     [st for st, _ in gt], [xy for _, xy in gt])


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
        file applied last, with :data:`FAST_PARAMS` (in lockstep with the diagnostics period
        :data:`LOCKSTEP_DIAG_PERIOD_S`).
    prefix : mapping of str to sequence of str, optional
        A command put before a node's executable (e.g. ``ip netns exec a``).
    envs : mapping of str to mapping, optional
        A full environment per node (default ``env``).
    lockstep : bool
        Run in lockstep simulated time: ``config/lockstep.yaml`` after the experiment's file, as
        ``scripts/run_graph.sh --lockstep`` does.
    """

    def __init__(self, node_procs, env: Mapping[str, str], work_dir: Path,
                 experiment: str | None = 'constant',
                 params: Mapping[str, Mapping[str, object]] | None = None,
                 prefix: Mapping[str, Sequence[str]] | None = None,
                 envs: Mapping[str, Mapping[str, str]] | None = None, lockstep: bool = False):
        self.node_procs = node_procs
        self.lockstep = lockstep
        self.env = dict(env)
        self.work_dir = Path(work_dir)
        self.experiment = experiment
        fast = {n: {**FAST_PARAMS[n], 'diagnostics_period_s': LOCKSTEP_DIAG_PERIOD_S}
                if lockstep else FAST_PARAMS[n] for n in NODES}
        self.params = {n: {**fast[n], **(params or {}).get(n, {})} for n in NODES}
        self.prefix = dict(prefix or {})
        self.envs = dict(envs or {})
        self.procs: dict[str, subprocess.Popen] = {}
        self.deaf_restarts: list[str] = []
        """Why :meth:`restart` had to start a node twice, one line each."""

    def argv(self, node: str) -> list[str]:
        """The command line of ``node``."""
        argv = [*self.prefix.get(node, ()), str(VENV_BIN / EXECUTABLES[node]), '--ros-args']
        files = [CONFIG / f for f in PARAM_FILES[node]]
        if self.experiment:
            files.append(CONFIG / 'experiments' / f'{self.experiment}.yaml')
        if self.lockstep:
            files.append(CONFIG / 'lockstep.yaml')
        overlay = self.work_dir / f'{node}.overlay.yaml'
        overlay.write_text(params_yaml(node, self.params[node]))
        for f in files + [overlay]:
            argv += ['--params-file', str(f)]
        return argv

    def start(self, *nodes: str) -> None:
        """Start ``nodes`` (default: all four, controller first so it waits for the others)."""
        for node in nodes or ('controller', 'plant', 'tracker', 'reference'):
            self._launch(node, self.envs.get(node, self.env))

    def _launch(self, node: str, env: Mapping[str, str]) -> None:
        self.procs[node] = self.node_procs(self.argv(node), env=env, name=node)

    def restart(self, node: str, monitor: 'Monitor | None' = None) -> int:
        """Start ``node`` again after :meth:`kill`, as :meth:`start` started it; with ``monitor``,
        start it once more if it does not hear all its peers (see below).  Returns the number of
        starts (1 or 2); :attr:`deaf_restarts` says why each extra one was needed.

        Fast DDS 2.14.5 can leave a node restarted after a SIGKILL deaf on shared memory.  The
        new process takes the dead one's shared-memory port (the first free one: the dead one's
        lock on it is gone), finds it abandoned ("zombie"), removes the segment and makes a new
        one, while the peers' writers keep the removed segment mapped and write into it.  They
        reopen the port only once some process's port watchdog has marked it broken, and the
        watchdog marks a dead reader only if it was killed waiting for data or while handling a
        message, not between two messages (``SharedMemGlobal.hpp``), which a loaded host makes
        likely.  Measured in a kill-restart loop of the controller beside two busy loops: 2 of 30
        restarts deaf to the tracker and the reference.  A restarted node that hears nothing is
        itself idle, waiting for data, when killed again, so the watchdog marks the port and the
        peers reopen it: a second start heard them every time (2 of 2).  Other ways around it
        failed: ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` or a UDP-only default profile still leave
        the node on shared memory (rmw_fastrtps sets the transports itself), and a participant id
        of its own (a new port) left 8 of 17 restarts deaf to the plant.  ``HEARING`` says what
        hearing its peers means for each node; a node not in it is started once.
        """
        env = self.envs.get(node, self.env)
        self._launch(node, env)
        if monitor is None or node not in HEARING:
            return 1
        t_ns = time.time_ns()
        part, hears = HEARING[node]
        if monitor.wait_status(node, part, hears, HEAR_TIMEOUT_S, after_ns=t_ns) is not None:
            return 1
        heard = monitor.status(node, part, t_ns)
        why = (f'{node} restarted at {t_ns} ns did not hear all its peers in {HEAR_TIMEOUT_S} s '
               f'(newest {part} status: {heard}); started once more')
        self.deaf_restarts.append(why)
        print(f'Fast DDS shared-memory defect: {why}', flush=True)
        self.kill(node)
        self._launch(node, env)
        return 2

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

    def not_running(self, monitor: Monitor, after_ns: int = 0) -> str:
        """Why :meth:`wait_running` failed, for its assertion: the newest controller status
        received after ``after_ns`` (mode, ages, transitions), the torques counted, the logs."""
        values = monitor.status('controller', 'control', after_ns) or {}
        shown = {k: v for k, v in values.items()
                 if k == 'mode' or k.endswith('_age_ms') or (k.startswith('transitions_') and v != '0')}
        torques = monitor.count('torques', after_ns) if 'torques' in monitor.data else None
        return f'controller status: {shown or None}; torques received: {torques}\n{self.logs()}'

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

IP = shutil.which('ip') or '/usr/sbin/ip'


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``ip <args>`` (iproute2)."""
    return subprocess.run([IP, *args], capture_output=True, text=True, timeout=10, check=check)


NETEM_MISSING = 'Specified qdisc kind is unknown'
"""What ``tc`` says when the kernel has no ``sch_netem``."""


class NetnsPair:
    """Two network namespaces ``a`` (10.<n>.0.1) and ``b`` (10.<n>.0.2) on one Ethernet segment.

    Directly a veth pair, or (``middle``) a veth pair from each to a third namespace ``m``, where
    ``tests/faults/impairment.py`` forwards the frames between :attr:`forward_links`.

    Attributes
    ----------
    a, b, m : str
        Namespace names (``m`` is None without a middle).
    addr_a, addr_b : str
        IPv4 addresses in ``a`` and ``b``.
    dev_a, dev_b : str
        The interfaces of ``a`` and ``b``.
    """

    def __init__(self, tag: str, subnet: int, middle: bool):
        self.tag, self.subnet = tag, subnet
        self.a, self.b = f'pp{tag}a', f'pp{tag}b'
        self.m = f'pp{tag}m' if middle else None
        self.addr_a, self.addr_b = f'10.{subnet}.0.1', f'10.{subnet}.0.2'
        self.dev_a, self.dev_b = (f'pp{tag}a0', f'pp{tag}b0') if middle else \
            (f'pp{tag}va', f'pp{tag}vb')
        self.created: list[str] = []

    def create(self) -> None:
        """Create the namespaces and links; raises CalledProcessError on a failure."""
        for ns in (self.a, self.b) + ((self.m,) if self.m else ()):
            ip('netns', 'add', ns)
            self.created.append(ns)
            ip('-n', ns, 'link', 'set', 'lo', 'up')
        if self.m is None:
            ip('link', 'add', self.dev_a, 'type', 'veth', 'peer', 'name', self.dev_b)
        else:
            for dev, inner in ((self.dev_a, self.forward_links[0]),
                               (self.dev_b, self.forward_links[1])):
                ip('link', 'add', dev, 'type', 'veth', 'peer', 'name', inner)
                ip('link', 'set', inner, 'netns', self.m)
                ip('-n', self.m, 'link', 'set', inner, 'promisc', 'on', 'up')
        for ns, dev, addr in ((self.a, self.dev_a, self.addr_a), (self.b, self.dev_b, self.addr_b)):
            ip('link', 'set', dev, 'netns', ns)
            ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            ip('-n', ns, 'link', 'set', dev, 'up')
            # Fast DDS sends its discovery to 239.255.0.1: route multicast out of the link
            ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev)

    @property
    def forward_links(self) -> tuple[str, str]:
        """The two interfaces of ``m`` that the impairment forwards between."""
        return f'pp{self.tag}a1', f'pp{self.tag}b1'

    @staticmethod
    def exec_prefix(ns: str) -> list[str]:
        """``ip netns exec <ns>``."""
        return [IP, 'netns', 'exec', ns]

    def delete(self) -> None:
        """Delete every namespace created (their interfaces go with them)."""
        for ns in reversed(self.created):
            ip('netns', 'delete', ns, check=False)
        self.created.clear()


def netem_available(tag: str) -> bool:
    """Whether ``tc ... netem`` works here (tried on a dummy link in a scratch namespace)."""
    ns = f'pp{tag}t'
    ip('netns', 'add', ns)
    try:
        ip('-n', ns, 'link', 'add', 'd0', 'type', 'dummy')
        r = subprocess.run(['tc', '-n', ns, 'qdisc', 'add', 'dev', 'd0', 'root', 'netem',
                            'delay', '1ms'], capture_output=True, text=True, timeout=10)
        return r.returncode == 0
    except (OSError, subprocess.CalledProcessError):
        return False
    finally:
        ip('netns', 'delete', ns, check=False)


def impair(pair: NetnsPair, node_procs, loss: float, delay_ms: float):
    """Loss and delay on the link between ``pair.a`` and ``pair.b``, both directions.

    With ``tc netem`` on each end of a direct veth pair; with ``impairment.py`` in the middle
    namespace otherwise.  Returns ``(method, process)``: ``'netem'`` and None, or
    ``'forwarder'`` and the forwarder's Popen (its stdout gets its JSON at the stop).
    """
    if pair.m is None:
        for ns, dev in ((pair.a, pair.dev_a), (pair.b, pair.dev_b)):
            subprocess.run(['tc', '-n', ns, 'qdisc', 'add', 'dev', dev, 'root', 'netem',
                            'loss', f'{loss * 100:g}%', 'delay', f'{delay_ms:g}ms'],
                           check=True, capture_output=True, text=True, timeout=10)
        return 'netem', None
    proc = node_procs([*pair.exec_prefix(pair.m), sys.executable, str(HERE / 'impairment.py'),
                       *pair.forward_links, '--loss', str(loss), '--delay-ms', str(delay_ms)],
                      name='impairment')
    return 'forwarder', proc
