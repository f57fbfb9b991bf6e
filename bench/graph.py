#!/usr/bin/env python3
"""Benchmark of the whole rig with its recorder; prints ONE JSON object on stdout.

Starts ``pprobot record`` and the four nodes (controller, plant, tracker, reference) from the
repository's configuration (``config/*.yaml`` and ``config/experiments/<--experiment>.yaml``),
each in its own process group on a ROS_DOMAIN_ID of its own with discovery on the local host;
once the controller runs eq. 44 it waits ``--warmup`` s, measures for ``--duration`` s, stops
everything by process id (SIGINT, SIGTERM, SIGKILL) and runs ``pprobot report`` on the bag.
This process polls only ``/diagnostics``; the streams' figures come from the bag afterwards
(``joint_states``, ``joint_states_absolute``, ``end_effector_px``, ``motor_torques``, each
message with the recorder's middleware receive stamp, the bag's timestamp), so the nodes
publish to no reader the rig would not have.  The figures (``bench/README.md`` says how to read
each):

- ``controller_loop``: from the controller's own ``/diagnostics`` (``bench/controller.py``'s
  ``loop_figures``): mean rate, period deviation p50/p99/p99.9/max, overruns (periods > 1 ms)
  and per 10^5 ticks, compute time, lateness;
- ``cpu_percent``: per process over the window (``/proc/<pid>/stat`` utime + stime, all
  threads, % of one core), the four nodes' total and with the recorder;
- ``joint_states_hop_us``: header stamp (the plant's tick) to receipt by the recorder,
  p50/p99 (the controller does not report its own receive times; the hop to the recorder is
  the same kind of hop, plant -> another process);
- ``exposure_to_torque_ms``: exposure stamp of a camera frame to the first torque that used its
  measurement, found by matching the jump of the torque to the one eq. 44 predicts for the
  change of the measured pixel, ``(S^T)^+ K_P R^T (Xi_prev - Xi)`` (frames whose jump is too
  small to stand out, or ambiguous, are not matched; ``matched`` says how many were);
  ``exposure_to_measurement_ms``: exposure stamp to the receipt of its ``end_effector_px`` by
  the recorder;
- ``tracker``: its processing time and image age (exposure to the end of processing), medians of
  its diagnostics windows, lost frames and rejected images;
- ``recorder``: messages and drops (sequence-number gaps) per topic, from its closing summary;
- ``closed_loop``: ``pprobot report`` metrics of the bag (steady-state error, settling, ...);
- ``targets``: the issue 7 targets with the measured value and whether it holds;
- ``platform``: the empty 2 kHz SCHED_FIFO loop (``bench/floor.py --mode sleep``) run in the
  same invocation just before and just after the graph (``--platform-duration`` s each), and
  ``versus_platform``: the controller's overruns per 10^5 ticks as a ratio to the empty loop's
  (target <= 1.5, the empty loop's rate taken as at least one overrun in its ticks:
  :func:`versus_platform`), its period deviation p99 minus the empty loop's (target <= 30 µs) and the
  nodes' and recorder's CPU in cores (target <= 1.0).

The domain is checked to be free first (no node appears on it within 1.5 s), and again during
the run (a second publisher of ``joint_states`` aborts it).  Usage: ``.venv/bin/python
bench/graph.py [--duration 60] [--experiment paper] [--domain-id N]``.  Exit code 0
after a complete run (targets met or not), 2 when a process failed or a figure could not be
measured.  Needs the project's .venv (scripts/setup.sh).

``--platform-during CPU`` also runs the empty loop on that CPU (the controller's is 1) at
SCHED_FIFO 49 during the window: ``platform_during`` and ``versus_platform_during`` (the same
two loop ratios against it) are the platform as the graph loads it, beside the targets, which
stay against the loop run alone.

``--view`` also starts ``robot_markers_node``, ``pprobot view`` and a client subscribed to
every channel (``bench/view_client.py``); ``cpu_percent`` then has ``robot_markers``,
``viewer`` and ``view_client`` (not counted in ``graph_total``) and ``view`` what the client got.
Compare the controller loop with and without it in alternate runs.

``--udp`` runs the bench, the recorder and the nodes over UDP on the loopback alone, without
shared memory (``config/fastdds-udp.xml``, as ``scripts/run_graph.sh --udp``); ``transport``
in the JSON says which.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))

from benchproc import Machine  # noqa: E402
from controller import (CONFIG, VENV_BIN, Processes, _cpu_s, _median, _node,  # noqa: E402
                        _point_from_cdr, _round, loop_figures)

NODES = ('controller', 'plant', 'tracker', 'reference')
"""Start order: the controller first, so it is waiting when the plant starts moving."""
PARAM_FILES = {'plant': ('rig.yaml', 'plant.yaml'), 'tracker': ('rig.yaml', 'vision.yaml'),
               'controller': ('rig.yaml', 'controller.yaml'), 'reference': ('reference.yaml',)}
T_NS = 500_000

TARGETS = {
    'controller_mean_rate_hz': ('>=', 1999.0),
    'period_deviation_p99_us': ('<=', 50.0),
    'period_deviation_p99_9_us': ('<=', 200.0),
    'overruns_per_1e5_ticks': ('<=', 1.0),
    'graph_cores': ('<=', 1.0),
    'joint_states_hop_p50_us': ('<=', 150.0),
}
"""Issue 7, part 2 (all with the full graph and the recorder running); the exposure -> torque
target (camera delay + 0.5 ms) depends on the configuration and is added at run time."""


# --- serialized messages ------------------------------------------------------------------------

def _stamp_of_cdr(raw: bytes) -> int:
    sec, nanosec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


def joint_state_values(raw: bytes, field: int) -> tuple[float, ...]:
    """``position`` (0), ``velocity`` (1) or ``effort`` (2) of a serialized JointState, read as
    the controller reads it (:meth:`pprobot_interfaces.cdr.RawJointState.parse`)."""
    from pprobot_interfaces.cdr import RawJointState

    m = RawJointState.parse(raw)
    return (m.position, m.velocity, m.effort)[field]


BAG_STREAMS = {'joint_states': '/pprobot/joint_states', 'absolute': '/pprobot/joint_states_absolute',
               'vision': '/pprobot/end_effector_px', 'torques': '/pprobot/motor_torques'}
"""The streams the figures read from the bag: name -> topic."""


def streams_from_bag(bag: Path) -> dict[str, list]:
    """``{name: [(receive ns, bytes), ...]}`` of :data:`BAG_STREAMS` in a recorded bag: the
    bag's timestamp of a message is the recorder's middleware receive stamp."""
    from pprobot_tools.bagfile import open_reader

    topics = {topic: name for name, topic in BAG_STREAMS.items()}
    out: dict[str, list] = {name: [] for name in BAG_STREAMS}
    reader = open_reader(bag)
    try:
        connections = [c for c in reader.connections if c.topic in topics]
        for connection, stamp, data in reader.messages(connections=connections):
            out[topics[connection.topic]].append((stamp, bytes(data)))
    finally:
        reader.close()
    return out


# --- the run ----------------------------------------------------------------------------------

def domain_is_free(domain_id: int, listen_s: float = 1.5) -> bool:
    """True when no ROS node shows up on ``domain_id`` (local host) within ``listen_s``."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node('domain_check', context=context, start_parameter_services=False)
        end = time.monotonic() + listen_s
        while time.monotonic() < end:
            if [n for n, _ in node.get_node_names_and_namespaces() if n != 'domain_check']:
                return False
            time.sleep(0.1)
        node.destroy_node()
        return True
    finally:
        context.try_shutdown()


DOMAINS = range(150, 215)
"""Where the graph and soak benches look for a free domain: clear of the test suite (1-100),
run_graph.sh (42) and bench/controller.py (215-232)."""


def pick_domain(tries: int = 8) -> int:
    """The first free domain of :data:`DOMAINS`, starting at one derived from the process id."""
    start = os.getpid() % len(DOMAINS)
    for k in range(tries):
        d = DOMAINS[(start + k) % len(DOMAINS)]
        if domain_is_free(d):
            return d
    raise RuntimeError(f'no free ROS domain in {DOMAINS.start}..{DOMAINS.stop - 1} '
                       f'after {tries} tries')


class GraphRun:
    """The rig's processes and a probe polling their ``/diagnostics``, on a domain of their own.

    Parameters
    ----------
    experiment : str
        ``config/experiments/<experiment>.yaml``.
    domain_id : int
        ROS domain of the run.
    log_dir : Path
        One log file per process.
    bag : Path or None
        Record into this bag (``pprobot record``), or no recorder.
    node_params : dict of str to list of str
        Extra ``name:=value`` per node (``-p``; a value the node's own file sets needs a file).
    overlays : sequence of Path
        Parameter files applied to every node after the experiment's (``/**/<node>:`` sections).
    """

    def __init__(self, experiment: str, domain_id: int, log_dir: Path, bag: Path | None,
                 node_params=None, overlays=()):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from pprobot_interfaces import DIAGNOSTICS, NAMESPACE

        self.experiment = CONFIG / 'experiments' / f'{experiment}.yaml'
        self.bag = bag
        self.node_params = dict(node_params or {})
        self.overlays = list(overlays)
        # discovery range and profile: claim_domain's
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED='1')
        env.pop('ROS_LOCALHOST_ONLY', None)
        self.procs = Processes(env, log_dir)
        self.log_dir = log_dir
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('graph_bench', namespace=NAMESPACE, context=self.context,
                                      start_parameter_services=False)
        self.diag_sub = self.node.create_subscription(
            DiagnosticArray, DIAGNOSTICS, lambda _: None,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                       reliability=ReliabilityPolicy.RELIABLE))
        self._diag_type = DiagnosticArray
        self.statuses: list[dict] = []     # {'name', 'stamp_ns', 'rx_ns', 'values'}

    def start(self) -> None:
        """Start the recorder (when recording) and the nodes; raises RuntimeError on failure."""
        if self.bag is not None:
            self.procs.start('recorder', [VENV_BIN / 'pprobot', 'record', self.bag,
                                          '--progress', '0'])
            if not self.wait(lambda: 'topics subscribed' in self.procs.log('recorder'), 30.0):
                raise RuntimeError(f'recorder did not start: {self.procs.log("recorder")[-2000:]}')
        for name in NODES:
            self.start_node(name)

    def start_node(self, name: str):
        """Start node ``name`` (again, after it died) with its files; returns its Popen."""
        files = [CONFIG / f for f in PARAM_FILES[name]]
        if name != 'tracker':
            files.append(self.experiment)
        files += self.overlays
        params = list(self.node_params.get(name, ()))
        if name == 'controller':
            params.append('check_gains_at_start:=false')
        return self.procs.start(name, _node(f'{name}_node', *files, params=params))

    def wait(self, predicate, timeout_s: float) -> bool:
        """Poll ``/diagnostics`` until ``predicate()``; False after ``timeout_s``; RuntimeError
        naming a process that exited."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.poll()
            if predicate():
                return True
            self.check_alive()
            time.sleep(0.005)
        return False

    def check_alive(self) -> None:
        """Raise RuntimeError naming a process that exited."""
        for name, proc in self.procs.procs.items():
            if proc.poll() is not None:
                raise RuntimeError(f'{name} exited with {proc.returncode}: '
                                   f'{self.procs.log(name)[-2000:]}')

    def check_alone(self) -> None:
        """Raise RuntimeError when another graph publishes on the domain too."""
        from pprobot_interfaces import END_EFFECTOR_PX, JOINT_STATES

        foreign = {t: self.node.count_publishers(t) for t in (JOINT_STATES, END_EFFECTOR_PX)}
        if any(n > 1 for n in foreign.values()):
            raise RuntimeError(f'the domain is shared with another graph (publishers: {foreign})')

    def poll(self) -> None:
        """Take every pending ``/diagnostics`` message."""
        while (r := self.diag_sub.handle.take_message(self._diag_type, False)) is not None:
            msg, rx = r[0], time.time_ns()
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            for st in msg.status:
                self.statuses.append({'name': st.name, 'stamp_ns': stamp, 'rx_ns': rx,
                                      'level': st.level[0],
                                      'values': {kv.key: kv.value for kv in st.values}})

    def wait_running(self, timeout_s: float = 60.0) -> None:
        """Until the controller reports ``running``; RuntimeError when it did not in
        ``timeout_s``."""
        if not self.wait(lambda: any(s['name'] == 'pprobot/controller: control' and
                                      s['values'].get('mode') == 'running'
                                      for s in self.statuses[-20:]), timeout_s):
            raise RuntimeError('the controller never reached running')

    def run_for(self, duration_s: float, every_s: float = 0.0, sample=None) -> None:
        """Poll for ``duration_s``; call ``sample()`` every ``every_s`` s (when given)."""
        end = time.monotonic() + duration_s
        next_sample = time.monotonic()
        while time.monotonic() < end:
            self.poll()
            self.check_alive()
            if sample is not None and time.monotonic() >= next_sample:
                sample()
                next_sample += every_s
            time.sleep(0.002)

    def cpu(self) -> dict[str, float]:
        """CPU time of every process so far [s]."""
        return {n: _cpu_s(p.pid) for n, p in self.procs.procs.items()}

    def rss_kib(self) -> dict[str, int]:
        """Resident memory of every process [KiB] (``VmRSS``)."""
        out = {}
        for n, p in self.procs.procs.items():
            for line in Path(f'/proc/{p.pid}/status').read_text().splitlines():
                if line.startswith('VmRSS:'):
                    out[n] = int(line.split()[1])
        return out

    def stop(self) -> dict:
        """Stop the recorder first (the bag closes while the nodes still publish), then the
        nodes, newest first; shut the probe down.  Returns the exit codes."""
        from controller import _stop

        codes = {}
        if 'recorder' in self.procs.procs:
            codes['recorder'] = _stop(self.procs.procs['recorder'])
        for name in reversed(NODES):
            if name in self.procs.procs:
                codes[name] = _stop(self.procs.procs[name])
        self.node.destroy_node()
        self.context.try_shutdown()
        return codes


# --- figures ------------------------------------------------------------------------------------

def _percentiles(values, qs=(50, 99)) -> dict:
    import numpy as np

    values = np.asarray([v for v in values if v is not None and math.isfinite(v)])
    if values.size == 0:
        return {f'p{q}': None for q in qs}
    return {f'p{q}'.replace('.', '_'): round(float(np.percentile(values, q)), 3) for q in qs}


def hop_figures(raw, t0_ns: int, t1_ns: int) -> dict:
    """joint_states header stamp to receipt here [µs], over the window."""
    hops = [(rx - _stamp_of_cdr(b)) * 1e-3 for rx, b in raw if t0_ns <= rx < t1_ns]
    out = _percentiles(hops, (50, 99, 99.9))
    out.update(samples=len(hops), max=round(max(hops), 1) if hops else None)
    return out


def exposure_to_torque(raw: dict, setup, t0_ns: int, t1_ns: int) -> dict:
    """Exposure -> first torque using the frame (see the module doc), and exposure -> receipt,
    from :func:`streams_from_bag`'s ``raw``."""
    import numpy as np

    from pprobot_model.control_law import PseudoInverses, jacobian_from_angles, rotated_error
    from pprobot_model.kinematics import SingularityError

    law = setup.controller
    vision = sorted((_stamp_of_cdr(b), rx, _point_from_cdr(b)[1:]) for rx, b in raw['vision'])
    vision = [v for v in vision if t0_ns <= v[1] < t1_ns]
    absolute = sorted((rx, joint_state_values(b, 0)) for rx, b in raw['absolute'])
    taus = sorted((_stamp_of_cdr(b), joint_state_values(b, 2)) for _, b in raw['torques'])
    t_tau = np.array([t for t, _ in taus], dtype=np.int64)
    tau = np.array([v for _, v in taus])
    d_tau = np.diff(tau, axis=0)             # d_tau[i] = tau[i + 1] - tau[i], at t_tau[i + 1]
    t_abs = np.array([rx for rx, _ in absolute], dtype=np.int64)
    received = [(rx - e) * 1e-6 for e, rx, _ in vision]
    latencies = []
    tried = 0
    for (e_prev, _, xi_prev), (e, rx, xi) in zip(vision, vision[1:]):
        if e - e_prev > 6_000_000:           # a frame lost in between: no clean step
            continue
        k = int(np.searchsorted(t_abs, rx, side='right')) - 1
        if k < 0:
            continue
        angles = absolute[k][1]
        try:
            P = PseudoInverses(jacobian_from_angles(law.link_length_m, angles[:3], angles[3:]))
        except (SingularityError, ValueError):
            continue
        dY = rotated_error(xi_prev, xi, law.rotation_rad)       # = R^T (Xi_prev - Xi)
        expected = np.array(P.torques((law.kp[0] * dY[0], law.kp[1] * dY[1])))
        lo = int(np.searchsorted(t_tau, rx - 2_000_000)) - 1
        hi = int(np.searchsorted(t_tau, rx + 8_000_000)) - 1
        if lo < 0 or hi <= lo + 2:
            continue
        window = d_tau[lo:hi]
        floor = float(np.median(np.linalg.norm(window, axis=1)))
        size = float(np.linalg.norm(expected))
        if size < 10.0 * max(floor, 1e-9):
            continue                         # the jump would not stand out
        tried += 1
        err = np.linalg.norm(window - expected, axis=1) / size
        order = np.argsort(err)
        if err[order[0]] < 0.3 and err[order[1]] > 0.6:
            latencies.append((t_tau[lo + order[0] + 1] - e) * 1e-6)
    out = {'exposure_to_torque_ms': {**_percentiles(latencies), 'matched': len(latencies),
                                     'candidates': tried, 'frames': len(vision)},
           'exposure_to_measurement_ms': _percentiles(received)}
    return out


def tracker_figures(statuses: list[dict]) -> dict:
    """Medians of the tracker's diagnostics windows; counters over the window."""
    tr = [s['values'] for s in statuses if s['name'] == 'pprobot/tracker: tracking']
    if len(tr) < 2:
        return {'error': f'{len(tr)} tracker statuses in the window'}
    f = lambda v, k: float(v[k]) if k in v else math.nan   # noqa: E731
    return {
        'processing_us': {'p50': _round(_median(f(v, 'processing_p50_us') for v in tr)),
                          'p99': _round(_median(f(v, 'processing_p99_us') for v in tr))},
        'image_age_ms': {'p50': _round(_median(f(v, 'image_age_p50_ms') for v in tr), 3),
                         'p99': _round(_median(f(v, 'image_age_p99_ms') for v in tr), 3)},
        'frames': int(f(tr[-1], 'frames') - f(tr[0], 'frames')),
        'lost_frames': int(f(tr[-1], 'lost_frames') - f(tr[0], 'lost_frames')),
        'rejected_images': int(f(tr[-1], 'rejected_total') - f(tr[0], 'rejected_total')),
    }


def recorder_summary(text: str) -> dict:
    """Messages and drops per topic from ``pprobot record``'s closing summary."""
    topics = {}
    for m in re.finditer(r'^\s+(/\S+)\s+(\d+)\s+(?:\S+ Hz|-)\s+drops (\d+)$', text, re.MULTILINE):
        topics[m.group(1)] = {'messages': int(m.group(2)), 'drops': int(m.group(3))}
    total = re.search(r'record: closed .* (\d+) messages, (\d+) dropped', text)
    return {'messages': int(total.group(1)) if total else None,
            'drops': int(total.group(2)) if total else None, 'topics': topics}


def closed_loop(bag: Path, out_dir: Path, warmup_s: float) -> dict:
    """``pprobot report`` of the bag: the docs/ARCHITECTURE.md §6 metrics."""
    proc = subprocess.run([str(VENV_BIN / 'pprobot'), 'report', str(bag), '--out', str(out_dir),
                           '--warmup', str(warmup_s)], capture_output=True, text=True,
                          timeout=600)
    if proc.returncode != 0:
        return {'error': f'pprobot report exited {proc.returncode}: {proc.stderr[-1000:]}'}
    metrics = json.loads((out_dir / 'metrics.json').read_text())
    keys = ('steady_state_error_px', 'steady_state_error_measured_px', 'settling_time_s',
            'overshoot_px', 'rms_error_px', 'peak_torque_nm', 'segments', 'duration_s')
    return {k: (round(metrics[k], 4) if isinstance(metrics.get(k), float) else metrics.get(k))
            for k in keys}


def _check(value, op: str, target: float) -> dict:
    holds = None if value is None else (value >= target if op == '>=' else value <= target)
    return {'value': value, 'target': f'{op} {target:g}', 'holds': holds}


UDP_PROFILE = CONFIG / 'fastdds-udp.xml'
"""The Fast DDS profile of ``--udp``: UDP on 127.0.0.1 alone, no shared memory."""


def claim_domain(requested: int | None, udp: bool = False) -> int:
    """Discovery on the local host for this probe and every process it starts (with ``udp``
    over UDP on the loopback alone: :data:`UDP_PROFILE`) and a domain nobody uses:
    ``requested``, or one picked by :func:`pick_domain`.  Raises RuntimeError if it is in use."""
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    if udp:     # LOCALHOST would add shared memory to any profile (see the profile)
        os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
                          FASTRTPS_DEFAULT_PROFILES_FILE=str(UDP_PROFILE))
    else:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if requested is None:
        return pick_domain()
    if not domain_is_free(requested):
        raise RuntimeError(f'domain {requested} is in use: pass another --domain-id')
    return requested


def claim_domain_or_report(bench: str, requested: int | None, udp: bool = False) -> int | None:
    """:func:`claim_domain`, or ``None`` after printing the bench's JSON error object
    (``{'bench': bench, 'error': ...}``) when the domain is in use; the caller then exits 2."""
    try:
        return claim_domain(requested, udp)
    except RuntimeError as exc:
        print(json.dumps({'bench': bench, 'error': str(exc)}, indent=2))
        return None


def node_params(specs) -> dict:
    """``['controller:busy_wait_s:=5e-05', ...]`` -> ``{'controller': ['busy_wait_s:=5e-05']}``."""
    out: dict = {}
    for spec in specs:
        node, sep, param = spec.partition(':')
        if not sep or node not in NODES or ':=' not in param:
            raise SystemExit(f'--param {spec!r}: expected NODE:NAME:=VALUE with NODE one of '
                             f'{", ".join(NODES)}')
        out.setdefault(node, []).append(param)
    return out


# --- the platform's floor in the same run (issue 11 part 4) ---------------------------------------

PLATFORM_TARGETS = {
    'overruns_vs_empty_loop': 1.5,
    'period_deviation_p99_excess_us': 30.0,
    'cores_with_recorder': 1.0,
}
"""Real-time mode judged against the machine in the same run: the controller's overruns per
10^5 ticks at most 1.5 x the empty loop's, its period deviation p99 at most the empty loop's
+ 30 µs, and the four nodes with the recorder on at most one core."""


DURING_PRIORITY = 49
"""SCHED_FIFO priority of ``--platform-during``'s empty loop: under the nodes' loops (50), so it
never delays them, above every other thread of the graph."""


def empty_loop(duration_s: float, priority: int = 50) -> dict:
    """``bench/floor.py --mode sleep``: the empty 2 kHz loop at the nodes' SCHED_FIFO
    ``priority``, in a process of its own for ``duration_s``; its figures and the load average.

    Raises RuntimeError when it fails.
    """
    proc = subprocess.run(_floor_argv(duration_s, priority), capture_output=True, text=True,
                          timeout=duration_s + 60.0)
    return _floor_figures(proc.returncode, proc.stdout, proc.stderr)


def _floor_argv(duration_s: float, priority: int, cpu: int | None = None) -> list[str]:
    argv = [sys.executable, str(BENCH / 'floor.py'), '--mode', 'sleep',
            '--duration', str(duration_s), '--priority', str(priority)]
    return argv if cpu is None else ['taskset', '-c', str(cpu)] + argv


def _floor_figures(returncode: int, stdout: str, stderr: str) -> dict:
    if returncode != 0:
        raise RuntimeError(f'floor.py exited {returncode}: {stderr[-1000:]}')
    out = json.loads(stdout)
    loop = out['sleep']
    return {'scheduling': out['scheduling'], 'ticks': loop['ticks'],
            'periods_gt_1ms': loop['periods_gt_1ms'],
            'overruns_per_1e5_ticks': loop['periods_gt_1ms_per_1e5'],
            'period_deviation_us': loop['period_deviation_us'],
            'steal_percent': loop['steal_percent'],
            'load_avg': out['machine'].get('load_avg_before')}


def platform_floor(before: dict, after: dict) -> dict:
    """The empty loop's figures over both runs: overruns pooled (all gaps / all periods), period
    deviation p99 as the mean of the two runs' medians of 1 s windows' p99 (the controller's
    statistic)."""
    ticks = before['ticks'] + after['ticks']
    gaps = before['periods_gt_1ms'] + after['periods_gt_1ms']
    p99 = [r['period_deviation_us'].get('window_p99_median') for r in (before, after)]
    p99 = [v for v in p99 if v is not None]
    return {'before': before, 'after': after, 'ticks': ticks,
            'overruns_per_1e5_ticks': round(1e5 * gaps / max(ticks, 1), 2),
            'period_deviation_p99_us': round(sum(p99) / len(p99), 1) if p99 else None}


def versus_platform(loop: dict, cpu: dict, floor: dict) -> dict:
    """The controller's loop figures as ratios to the empty loop of the same run, and the CPU of
    the nodes with the recorder, each with its target (:data:`PLATFORM_TARGETS`).

    The empty loop's overruns are a count over its ``ticks``: one that saw none has a rate under
    one per its ticks, not a rate of zero.  The overrun target is therefore judged against the
    empty loop's rate or that resolution (one overrun in its ticks), whichever is larger:
    ``resolution_per_1e5`` in the result (5 per 10^5 for 2 x 10 s; without ``ticks``, as for the
    loop run beside the graph, the rate alone).  ``value`` stays the plain ratio (None for
    overruns against none).
    """
    overruns = loop.get('overruns_per_1e5_ticks')
    p99 = loop.get('period_deviation_us', {}).get('p99')
    f_over, f_p99 = floor['overruns_per_1e5_ticks'], floor['period_deviation_p99_us']
    ticks = floor.get('ticks')
    resolution = round(1e5 / ticks, 2) if ticks else 0.0
    ratio = None
    holds_over = None
    if overruns is not None:
        ratio = round(overruns / f_over, 2) if f_over > 0 else (0.0 if overruns == 0 else None)
        holds_over = overruns <= PLATFORM_TARGETS['overruns_vs_empty_loop'] * max(f_over, resolution)
    excess = round(p99 - f_p99, 1) if p99 is not None and f_p99 is not None else None
    cores = round(cpu['with_recorder'] / 100.0, 3)
    return {
        'overruns_vs_empty_loop': {
            'value': ratio, 'controller': overruns, 'empty_loop': f_over,
            'resolution_per_1e5': resolution,
            'target': f'<= {PLATFORM_TARGETS["overruns_vs_empty_loop"]:g} x max(empty_loop, '
                      f'resolution_per_1e5)', 'holds': holds_over},
        'period_deviation_p99_excess_us': {
            'value': excess, 'controller': p99, 'empty_loop': f_p99,
            'target': f'<= {PLATFORM_TARGETS["period_deviation_p99_excess_us"]:g}',
            'holds': None if excess is None else
            excess <= PLATFORM_TARGETS['period_deviation_p99_excess_us']},
        'cores_with_recorder': {
            'value': cores, 'target': f'<= {PLATFORM_TARGETS["cores_with_recorder"]:g}',
            'holds': cores <= PLATFORM_TARGETS['cores_with_recorder']},
    }


def measure(args) -> dict:
    """One run of the graph; the JSON object (see the module doc)."""
    from pprobot_model.experiment import load_experiment

    setup = load_experiment(CONFIG / 'experiments' / f'{args.experiment}.yaml')
    work = Path(tempfile.mkdtemp(prefix='bench_graph_'))
    bag = work / 'bag'
    run = GraphRun(args.experiment, args.domain_id, work, bag, node_params=node_params(args.param))
    out: dict = {'log_dir': str(work)}
    if args.param:
        out['node_params'] = list(args.param)
    during = None
    try:
        run.start()
        if args.view:
            start_view(run)
        run.wait_running(60.0)
        run.run_for(args.warmup)
        run.check_alone()
        if args.platform_during is not None:    # the empty loop beside the graph, in the window
            during = subprocess.Popen(
                _floor_argv(args.duration, DURING_PRIORITY, args.platform_during),
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        cpu0, wall0, t0 = run.cpu(), time.monotonic(), time.time_ns()
        run.run_for(args.duration)
        cpu1, wall1, t1 = run.cpu(), time.monotonic(), time.time_ns()
        run.check_alive()
        run.check_alone()
        if during is not None:
            stdout, stderr = during.communicate(timeout=60.0)
            out['platform_during'] = _floor_figures(during.returncode, stdout, stderr)
            out['platform_during']['cpu'] = args.platform_during
    finally:
        if during is not None and during.poll() is None:
            from benchproc import stop as stop_group
            stop_group(during)
        view = stop_view(run) if args.view else None
        codes = run.stop()
    out['exit_codes'] = codes
    if view is not None:
        out['view'] = view
    span_s = wall1 - wall0
    cpu = {n: round(100.0 * (cpu1[n] - cpu0[n]) / span_s, 1) for n in cpu1}
    cpu['graph_total'] = round(sum(cpu[n] for n in NODES), 1)
    cpu['with_recorder'] = round(cpu['graph_total'] + cpu.get('recorder', 0.0), 1)
    out['cpu_percent'] = cpu

    ctl = [s for s in run.statuses if s['name'].startswith('pprobot/controller') and
           t0 <= s['rx_ns'] <= t1]
    loop = loop_figures(ctl)
    if 'error' not in loop:
        first = next(s for s in ctl if s['name'].endswith('loop'))
        last = [s for s in ctl if s['name'].endswith('loop')][-1]
        ticks = float(last['values']['ticks_total']) - float(first['values']['ticks_total'])
        loop['ticks'] = int(ticks)
        loop['overruns_per_1e5_ticks'] = round(loop['overruns_period_gt_1ms'] * 1e5 / ticks, 2)
    out['controller_loop'] = loop
    raw = streams_from_bag(bag)
    out['joint_states_hop_us'] = hop_figures(raw['joint_states'], t0, t1)
    out.update(exposure_to_torque(raw, setup, t0, t1))
    out['tracker'] = tracker_figures([s for s in run.statuses if t0 <= s['rx_ns'] <= t1])
    out['recorder'] = recorder_summary(run.procs.log('recorder'))
    out['recorder']['bag_mb'] = round(sum(f.stat().st_size for f in bag.rglob('*')) / 1e6, 1)
    out['closed_loop'] = closed_loop(bag, work / 'report', args.report_warmup)
    if not args.keep_bag:
        shutil.rmtree(bag, ignore_errors=True)

    camera_delay_ms = setup.rig['timing.vision_delay_s'] * 1e3
    values = {
        'controller_mean_rate_hz': loop.get('mean_rate_hz'),
        'period_deviation_p99_us': loop.get('period_deviation_us', {}).get('p99'),
        'period_deviation_p99_9_us': loop.get('period_deviation_us', {}).get('p99_9'),
        'overruns_per_1e5_ticks': loop.get('overruns_per_1e5_ticks'),
        'graph_cores': round(cpu['graph_total'] / 100.0, 3),
        'joint_states_hop_p50_us': out['joint_states_hop_us'].get('p50'),
    }
    targets = {k: _check(values[k], *TARGETS[k]) for k in TARGETS}
    targets['exposure_to_torque_p99_ms'] = _check(
        out['exposure_to_torque_ms'].get('p99'), '<=', camera_delay_ms + 0.5)
    out['targets'] = targets
    return out


VIEW = ('robot_markers', 'viewer', 'view_client')


def start_view(run: GraphRun) -> None:
    """``--view``: robot_markers_node, ``pprobot view --port 0`` and a client of every channel."""
    run.procs.start('robot_markers', _node('robot_markers_node', CONFIG / 'rig.yaml'))
    run.procs.start('viewer', [VENV_BIN / 'pprobot', 'view', '--port', '0'])
    if not run.wait(lambda: 'view: serving' in run.procs.log('viewer'), 90.0):
        raise RuntimeError(f'pprobot view did not start: {run.procs.log("viewer")[-2000:]}')
    port = re.search(r'ws://127\.0\.0\.1:(\d+)', run.procs.log('viewer')).group(1)
    run.procs.start('view_client', [VENV_BIN / 'python', BENCH / 'view_client.py', port])


def stop_view(run: GraphRun) -> dict:
    """Stop the client, the viewer and the markers node; what the client received."""
    from controller import _stop

    codes = {n: _stop(run.procs.procs[n]) for n in reversed(VIEW) if n in run.procs.procs}
    log = run.procs.log('view_client') if 'view_client' in run.procs.procs else ''
    lines = [ln for ln in log.splitlines() if ln.startswith('{')]
    return {'exit_codes': codes, 'client': json.loads(lines[-1]) if lines else None}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--view', action='store_true',
                        help='also run robot_markers_node, pprobot view and a client of it')
    parser.add_argument('--duration', type=float, default=60.0, help='measurement window [s]')
    parser.add_argument('--warmup', type=float, default=3.0,
                        help='after the controller runs, before the window [s]')
    parser.add_argument('--experiment', default='paper', help='config/experiments/<name>.yaml')
    parser.add_argument('--report-warmup', type=float, default=5.0,
                        help='pprobot report --warmup: segments starting earlier are not scored [s]')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain (default: a free one of 150-214)')
    parser.add_argument('--keep-bag', action='store_true', help='keep the recorded bag')
    parser.add_argument('--param', action='append', default=[], metavar='NODE:NAME:=VALUE',
                        help='a node parameter (-p) for one run, e.g. controller:busy_wait_s:=5e-05 '
                             '(repeatable; a value the node\'s parameter file sets needs a file)')
    parser.add_argument('--platform-during', type=int, default=None, metavar='CPU',
                        help='also the empty loop on CPU during the window, at SCHED_FIFO '
                             f'{DURING_PRIORITY} (below the loops): the platform as loaded by '
                             'the graph (a figure beside the targets, not one of them)')
    parser.add_argument('--udp', action='store_true',
                        help='every process over UDP on the loopback alone, without shared '
                             'memory (config/fastdds-udp.xml)')
    parser.add_argument('--platform-duration', type=float, default=10.0,
                        help='the empty 2 kHz loop (bench/floor.py) before and after the graph, '
                             'each this long; 0: not run [s]')
    args = parser.parse_args(argv)
    node_params(args.param)                 # a bad spec stops here
    args.domain_id = claim_domain_or_report('graph', args.domain_id, args.udp)
    if args.domain_id is None:
        return 2
    machine = Machine()
    result = {'bench': 'graph', 'duration_s': args.duration, 'experiment': args.experiment,
              'domain_id': args.domain_id, 'machine': machine.figures,
              'transport': 'udp loopback' if args.udp else 'shared memory and udp loopback'}
    try:
        before = empty_loop(args.platform_duration) if args.platform_duration > 0 else None
        result.update(measure(args))
        if before is not None:
            floor = platform_floor(before, empty_loop(args.platform_duration))
            result['platform'] = floor
            result['versus_platform'] = versus_platform(
                result['controller_loop'], result['cpu_percent'], floor)
        if 'platform_during' in result:
            during = result['platform_during']
            loaded = versus_platform(result['controller_loop'], result['cpu_percent'], {
                'overruns_per_1e5_ticks': during['overruns_per_1e5_ticks'],
                'period_deviation_p99_us': during['period_deviation_us'].get('window_p99_median')})
            result['versus_platform_during'] = {k: loaded[k] for k in (
                'overruns_vs_empty_loop', 'period_deviation_p99_excess_us')}
    except (RuntimeError, OSError, ValueError) as exc:
        result['error'] = str(exc)
        print(json.dumps(result, indent=2))
        return 2
    machine.finish()
    print(json.dumps(result, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
