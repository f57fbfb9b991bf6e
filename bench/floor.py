#!/usr/bin/env python3
"""The machine's own timing floor: an empty 2 kHz loop; prints ONE JSON object on stdout.

What no node can beat on this machine: a Python loop that does nothing but wait for absolute
0.5 ms deadlines (the rig's master clock) with the nodes' settings (timer slack 1 ns,
SCHED_FIFO ``--priority`` when permitted, else normal scheduling), for ``--duration`` s in each
``--mode``:

- ``sleep``: sleeps to each deadline (the plant's and the controller's default);
- ``spin``: sleeps to ``--spin-us`` before it, then spins (the nodes' ``busy_wait_s``).

``--io`` adds a third mode, ``plant_io``: the same sleeping loop doing exactly the plant node's
middleware work and nothing else — ``joint_states`` and ``ground_truth`` published every tick,
``joint_states_absolute`` every 30 ticks and a 128 x 128 image every 10 (pre-serialized, as the
node publishes them), one ``motor_torques`` taken every tick from a peer process that publishes
them at 2 kHz and subscribes to the four streams (as the controller and the recorder do); no
dynamics, no rendering.  Its ``cpu_percent`` (all threads) is what rclpy and the DDS cost the
plant before it computes anything: the plant node's CPU minus it is the simulation's share.

``--graph-io`` adds ``graph_io``: the whole graph's middleware work and nothing else, each part
in a process of its own as on the rig — the plant's in this process's loop (as ``plant_io``, on
CPU 0 as the plant node), the controller's in a 2 kHz loop at the same scheduling on CPU 1
(every queued ``joint_states`` taken, the absolute encoders, pixels and reference polled, one
torque published a tick), the tracker's (the events executor taking each image, publishing a
pixel) and the real ``pprobot record`` of everything: ``cpu_percent`` per process and
``cores_with_recorder``, the floor of ``graph.py``'s figure of the same name (``readers``: the
subscriptions each plant stream had matched when the run began; ``images_published`` and
``images_answered``: the tracker's share is a measurement only when it answered them all).  A
peer that exits during the run fails the bench, named with the end of its output.

Per mode: ``lateness_us`` (wake-up minus deadline: p50, p99, p99_9, max), ``period_deviation_us``
(``|period - 0.5 ms|``: p50, p99, p99_9, max over the run, and ``window_p99_median``, the median
of each 1 s window's p99, as the controller's diagnostics report it), ``periods_gt_1ms`` and
``periods_gt_1ms_per_1e5`` (what the graph bench counts as overruns), the longest gaps
(``worst_gaps``: time into the run [s], length [µs]), ``cpu_percent`` of the loop and
``steal_percent``: the hypervisor's steal time over the run, in % of all CPUs.  Run it on a
quiet machine next to ``graph.py``: a figure the empty loop cannot reach is the platform's, not
the rig's.  Exit 0 (a measurement, no target).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from benchproc import Machine, StealWindow  # bench/ is on sys.path
from pprobot_interfaces.realtime import percentile, set_timer_slack_ns, sleep_until

PERIOD_NS = 500_000


_PEER = r'''
from pprobot_interfaces.realtime import sleep_until
import sys, time, rclpy
from rclpy.node import Node
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import Image, JointState
from pprobot_interfaces import (ACTIVE_JOINTS, CAMERA_IMAGE, GROUND_TRUTH, JOINT_STATES,
    JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, NAMESPACE, command_qos, make_joint_state, sensor_qos)
from rclpy.serialization import serialize_message
rclpy.init()
node = Node('platform_peer', namespace=NAMESPACE)
subs = [node.create_subscription(t, n, lambda _: None, sensor_qos(), raw=True)
        for t, n in ((JointState, JOINT_STATES), (PointStamped, GROUND_TRUTH),
                     (JointState, JOINT_STATES_ABSOLUTE), (Image, CAMERA_IMAGE))]
pub = node.create_publisher(JointState, MOTOR_TORQUES, command_qos())
raw = serialize_message(make_joint_state(0, ACTIVE_JOINTS, effort=(0.0, 0.0, 0.0)))
deadline = time.monotonic_ns()
end = deadline + int(float(sys.argv[1]) * 1e9)
while deadline < end:
    deadline += 500_000
    sleep_until(deadline)
    pub.publish(raw)
    for sub in subs:
        while sub.handle.take_message(JointState, True) is not None:
            pass
node.destroy_node()
rclpy.try_shutdown()
'''


_CONTROLLER_IO = r"""
import os, sys, time, rclpy
from rclpy.node import Node
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState
from pprobot_interfaces import (ACTIVE_JOINTS, END_EFFECTOR_PX, JOINT_STATES,
    JOINT_STATES_ABSOLUTE, MOTOR_TORQUES, NAMESPACE, REFERENCE_PX, command_qos, sensor_qos)
from pprobot_interfaces.cdr import joint_state_template
from pprobot_interfaces.contract import reference_qos
from pprobot_interfaces.realtime import set_timer_slack_ns, sleep_until
from pprobot_interfaces.realtime.scheduling import thread_ids
duration_s, priority, cpu = float(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
rclpy.init()
node = Node('controller_io', namespace=NAMESPACE)
subs = [(node.create_subscription(t, n, lambda _: None, q, raw=True).handle, t) for t, n, q in (
    (JointState, JOINT_STATES, sensor_qos()), (JointState, JOINT_STATES_ABSOLUTE, sensor_qos()),
    (PointStamped, END_EFFECTOR_PX, sensor_qos()), (PointStamped, REFERENCE_PX, reference_qos(False)))]
pub = node.create_publisher(JointState, MOTOR_TORQUES, command_qos())
torque = joint_state_template(ACTIVE_JOINTS, 'effort')
set_timer_slack_ns(1)
if priority > 0:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:             # as the node: normal scheduling then
        pass
if cpu in os.sched_getaffinity(0):
    for tid in thread_ids():
        os.sched_setaffinity(tid, {cpu})
deadline = time.monotonic_ns()
end = deadline + int(duration_s * 1e9)
while deadline < end:
    deadline += 500_000
    sleep_until(deadline)
    for handle, msg_type in subs:
        while handle.take_message(msg_type, True) is not None:
            pass
    pub.publish(torque.fill(deadline, (0.0, 0.0, 0.0)))
node.destroy_node()
rclpy.try_shutdown()
"""

_TRACKER_IO = r"""
import sys, time, rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import Image
from pprobot_interfaces import (CAMERA_FRAME, CAMERA_IMAGE, END_EFFECTOR_PX, NAMESPACE,
    check_stamp, sensor_qos)
from pprobot_interfaces.cdr import point_template, read_image
rclpy.init()
node = Node('tracker_io', namespace=NAMESPACE)
point = point_template(CAMERA_FRAME)
pub = node.create_publisher(PointStamped, END_EFFECTOR_PX, sensor_qos())

answered = 0

def on_image(raw):
    global answered
    pub.publish(point.fill(check_stamp(read_image(raw).header.stamp), (64.0, 64.0, 0.0)))
    answered += 1

node.create_subscription(Image, CAMERA_IMAGE, on_image, sensor_qos(), raw=True)
executor = EventsExecutor()
executor.add_node(node)
end = time.monotonic() + float(sys.argv[1])
try:
    while time.monotonic() < end and rclpy.ok():
        executor.spin_once(timeout_sec=0.5)
except (KeyboardInterrupt, ExternalShutdownException):     # the bench's stop
    pass
finally:
    print('answered', answered, flush=True)     # the images answered: the bench checks they came
node.destroy_node()
rclpy.try_shutdown()
"""

class PlantIO:
    """The plant node's per-tick middleware work (see the module docstring), in this process.

    ``graph``: instead of the one peer, the rest of the graph's middleware work, each in its
    process as on the rig (``--graph-io``): the controller's (``_CONTROLLER_IO``: a 2 kHz loop
    at the same scheduling and CPU as the controller node taking its four inputs and publishing
    one torque), the tracker's (``_TRACKER_IO``: the events executor taking each image and
    publishing a pixel) and the real ``pprobot record`` of everything into a bag.
    """

    def __init__(self, duration_s: float, graph: bool = False, priority: int = 0,
                 workdir: str | None = None):
        import subprocess

        import rclpy
        from geometry_msgs.msg import PointStamped
        from rclpy.node import Node
        from sensor_msgs.msg import Image, JointState

        from pprobot_interfaces import (ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, CAMERA_IMAGE,
                                        GROUND_TRUTH, JOINT_STATES, JOINT_STATES_ABSOLUTE,
                                        MOTOR_TORQUES, NAMESPACE, command_qos, make_joint_state,
                                        position_to_point, sensor_qos)
        from pprobot_interfaces.cdr import RawImage, RawTemplate

        domain = 141 + os.getpid() % 9             # free of the tests (1-100) and other benches
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        env.pop('ROS_LOCALHOST_ONLY', None)
        lasting = str(duration_s + 20.0)
        if graph:
            commands = {
                'controller': [sys.executable, '-c', _CONTROLLER_IO, lasting, str(priority), '1'],
                'tracker': [sys.executable, '-c', _TRACKER_IO, lasting],
                'recorder': [str(Path(sys.executable).parent / 'pprobot'), 'record',
                             str(Path(workdir) / 'bag'), '--progress', '0', '--duration', lasting]}
        else:
            commands = {'peer': [sys.executable, '-c', _PEER, lasting]}
        # each peer's output in a file of its own: a peer that died is named with its reason
        self.logs = {name: (Path(workdir) / f'{name}.log') if workdir else None
                     for name in commands}
        self._outputs = [open(log, 'w') for log in self.logs.values() if log]
        outputs = iter(self._outputs)
        self.peers = {name: subprocess.Popen(
            argv, env=env, stdout=next(outputs) if log else subprocess.DEVNULL,
            stderr=subprocess.STDOUT if log else subprocess.DEVNULL, start_new_session=True)
            for (name, argv), log in zip(commands.items(), self.logs.values())}
        os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        rclpy.init(domain_id=domain)
        self.node = Node('platform_io', namespace=NAMESPACE)
        qos = sensor_qos()
        self.pubs = [self.node.create_publisher(t, n, qos) for t, n in (
            (JointState, JOINT_STATES), (PointStamped, GROUND_TRUTH),
            (JointState, JOINT_STATES_ABSOLUTE), (Image, CAMERA_IMAGE))]
        self.sub = self.node.create_subscription(JointState, MOTOR_TORQUES, lambda _: None,
                                                 command_qos(), raw=True)
        self.joints = RawTemplate(make_joint_state(0, ACTIVE_JOINTS, position=(0.0,) * 3),
                                  lambda m, v: setattr(m, 'position', list(v)), 3)
        self.absolute = RawTemplate(make_joint_state(0, ALL_JOINTS, position=(0.0,) * 6),
                                    lambda m, v: setattr(m, 'position', list(v)), 6)

        def set_point(m, v):
            m.point.x, m.point.y, m.point.z = v
        self.truth = RawTemplate(position_to_point((0.0, 0.0), 0), set_point, 3)
        self.image = RawImage(128, 128, CAMERA_FRAME)        # stamped as the plant stamps it
        self.msg_type = JointState
        self.k = 0
        self.taken = 0
        self.images = 0
        deadline = time.monotonic() + 20.0          # the peer publishes, discovery is done
        while time.monotonic() < deadline and self.sub.handle.take_message(JointState, True) is None:
            time.sleep(0.01)
        # every reader the graph has: the controller and the recorder on each stream, and the
        # tracker on the images
        readers = (2, 1, 2, 2) if graph else (1, 1, 1, 1)
        while time.monotonic() < deadline and any(
                pub.get_subscription_count() < n for pub, n in zip(self.pubs, readers)):
            time.sleep(0.05)
        self.readers = [pub.get_subscription_count() for pub in self.pubs]

    def tick(self, stamp_ns: int) -> None:
        if self.sub.handle.take_message(self.msg_type, True) is not None:
            self.taken += 1
        pub_j, pub_t, pub_a, pub_i = self.pubs
        pub_j.publish(self.joints.fill(stamp_ns, (0.1, 0.2, 0.3)))
        pub_t.publish(self.truth.fill(stamp_ns, (0.01, 0.02, 0.0)))
        k = self.k
        if k % 30 == 0:
            pub_a.publish(self.absolute.fill(stamp_ns, (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)))
        if k % 10 == 8:
            pub_i.publish(self.image.fill(stamp_ns))
            self.images += 1
        self.k = k + 1

    def close(self) -> None:
        import rclpy

        from benchproc import stop
        self.node.destroy_node()
        rclpy.try_shutdown()
        for peer in self.peers.values():
            stop(peer)
        for output in self._outputs:
            output.close()

    def check_alive(self) -> None:
        """Raise RuntimeError naming every peer that has exited, with the end of its output: its
        CPU figure would be a dead process's."""
        dead = [name for name, peer in self.peers.items() if peer.poll() is not None]
        if dead:
            raise RuntimeError('; '.join(
                f'the {name} peer exited ({self.peers[name].returncode}) during the run: '
                f'{self.output(name)[-400:]!r}' for name in dead))

    def output(self, name: str) -> str:
        """What peer ``name`` has written so far (graph mode), '' without a log."""
        log = self.logs[name]
        return log.read_text(errors='replace') if log and log.exists() else ''

    def peers_cpu_s(self) -> dict:
        """CPU time of each peer process (all its threads) so far [s]."""
        from benchproc import cpu_s
        return {name: cpu_s(peer.pid) for name, peer in self.peers.items()}


def run(duration_s: float, spin_ns: int, work=None) -> dict:
    """One loop of ``duration_s`` with a spin tail of ``spin_ns`` (0: sleep only); ``work(ns)``
    runs every tick when given."""
    clock = time.monotonic_ns
    steal = StealWindow()
    cpu0 = time.process_time()
    start = clock()
    deadline = start
    end = start + int(duration_s * 1e9)
    late, dev, gaps = [], [], []
    prev = None
    while deadline < end:
        deadline += PERIOD_NS
        now = sleep_until(deadline, spin_ns, clock)
        late.append(now - deadline)
        if work is not None:
            work(now)
        if prev is not None:
            period = now - prev
            dev.append(abs(period - PERIOD_NS))
            if period > 2 * PERIOD_NS:
                gaps.append((round((now - start) * 1e-9, 3), round(period * 1e-3)))
        prev = now
        if now - deadline >= PERIOD_NS:          # skip what was missed, as the controller does
            deadline += (now - deadline) // PERIOD_NS * PERIOD_NS
    wall_s = (clock() - start) * 1e-9
    cpu = 100.0 * (time.process_time() - cpu0) / wall_s

    def pct(values):
        values = sorted(values)
        return {'p50': round(percentile(values, 50) * 1e-3, 1),
                'p99': round(percentile(values, 99) * 1e-3, 1),
                'p99_9': round(percentile(values, 99.9) * 1e-3, 1),
                'max': round(values[-1] * 1e-3, 1)}

    deviation = pct(dev)
    # as the controller reports it: the median over 1 s windows of each window's p99
    per_s = int(round(1e9 / PERIOD_NS))
    windows = [sorted(dev[i:i + per_s]) for i in range(0, len(dev) - per_s + 1, per_s)]
    deviation['window_p99_median'] = round(
        percentile(sorted(percentile(w, 99) for w in windows), 50) * 1e-3, 1) if windows else None
    return {'ticks': len(late), 'lateness_us': pct(late), 'period_deviation_us': deviation,
            'periods_gt_1ms': len(gaps),
            'periods_gt_1ms_per_1e5': round(1e5 * len(gaps) / max(len(dev), 1), 2),
            'worst_gaps': sorted(gaps, key=lambda g: -g[1])[:5],
            'cpu_percent': round(cpu, 1), 'steal_percent': steal.percent()}


def graph_io(duration_s: float, priority: int) -> dict:
    """The graph_io mode (module docstring): the plant's middleware work in this process's loop
    on CPU 0 (the plant node's CPU), the others' in theirs; CPU of each over the loop's run."""
    import tempfile

    from pprobot_interfaces.realtime.scheduling import thread_ids

    cpus = os.sched_getaffinity(0)
    with tempfile.TemporaryDirectory(prefix='floor_graph_io_') as work:
        io = PlantIO(duration_s, graph=True, priority=priority, workdir=work)
        try:
            for tid in thread_ids() if 0 in cpus else ():   # as the plant node's cpu_affinity 0
                os.sched_setaffinity(tid, {0})
            before, t0 = io.peers_cpu_s(), time.monotonic()
            loop = run(duration_s, 0, io.tick)
            after, wall_s = io.peers_cpu_s(), time.monotonic() - t0
            io.check_alive()
        finally:
            io.close()
            os.sched_setaffinity(0, cpus)
        answered = [line.split()[1] for line in io.output('tracker').splitlines()
                    if line.startswith('answered ')]
    cpu = {'plant': loop['cpu_percent'],
           **{name: round(100.0 * (after[name] - before[name]) / wall_s, 1) for name in after}}
    return {'cpu_percent': cpu, 'cores_with_recorder': round(sum(cpu.values()) / 100.0, 3),
            'readers': dict(zip(('joint_states', 'ground_truth', 'joint_states_absolute',
                                 'camera_image'), io.readers)),
            'commands_taken_hz': round(io.taken / duration_s, 1),
            'images_published': io.images, 'images_answered': int(answered[-1]) if answered else None,
            'plant_loop': loop}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='per mode [s]')
    parser.add_argument('--mode', choices=('sleep', 'spin', 'both'), default='both')
    parser.add_argument('--spin-us', type=float, default=100.0, help='spin tail of --mode spin [µs]')
    parser.add_argument('--io', action='store_true',
                        help='also the plant_io mode: the plant node\'s middleware work, no simulation')
    parser.add_argument('--graph-io', action='store_true',
                        help='also the graph_io mode: the whole graph\'s middleware work and the '
                             'recorder, no simulation, no control, no tracking')
    parser.add_argument('--priority', type=int, default=50,
                        help='SCHED_FIFO priority (0: normal scheduling; the nodes use 50)')
    args = parser.parse_args(argv)
    set_timer_slack_ns(1)
    scheduling = 'normal'
    if args.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            scheduling = f'SCHED_FIFO {args.priority}'
        except PermissionError:
            scheduling = 'normal (SCHED_FIFO refused)'
    machine = Machine()
    out = {'bench': 'platform', 'period_us': PERIOD_NS / 1e3, 'scheduling': scheduling,
           'machine': machine.figures}
    modes = ('sleep', 'spin') if args.mode == 'both' else (args.mode,)
    for mode in modes:
        spin_ns = int(args.spin_us * 1e3) if mode == 'spin' else 0
        out[mode] = dict(run(args.duration, spin_ns), spin_us=spin_ns / 1e3)
    if args.io:
        io = PlantIO(args.duration)
        try:
            out['plant_io'] = dict(run(args.duration, 0, io.tick), spin_us=0.0,
                                   commands_taken_hz=round(io.taken / args.duration, 1))
        finally:
            io.close()
    if args.graph_io:
        out['graph_io'] = graph_io(args.duration, args.priority)
    machine.finish()
    print(json.dumps(out, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
