"""The two shapes of a node's main() (pprobot_interfaces.node_main): exit codes, the parameter
thread, signals."""

import signal
import subprocess
import sys
import threading

import pytest

from wirelib import ros_env

pytestmark = pytest.mark.node  # its children are nodes on a DDS domain


# --- run_polled_node -------------------------------------------------------------------------------

_CHILD = r'''
import os, signal, sys, threading, time
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from pprobot_interfaces.node_main import run_polled_node
from pprobot_model.params import ParameterError

mode = sys.argv[1]
if mode == 'bad-late':
    rclpy.try_shutdown = lambda shutdown=rclpy.try_shutdown: (print('shutdown', flush=True),
                                                               shutdown())

class Fake(Node):
    def __init__(self):
        if mode == 'bad':
            raise ParameterError('gains.kp', 'must be > 0')
        super().__init__('fake')
        self.create_publisher(String, 'out', 1)
        if mode == 'bad-late':
            raise ParameterError('gains.ki', 'must be >= 0')
        self._stop = threading.Event()

    def destroy_node(self):
        if mode == 'bad-late':
            print('destroyed', len(list(self.publishers)), 'publishers', flush=True)
        super().destroy_node()

    def stop(self):
        self._stop.set()

    def run(self):
        spinner = [t for t in threading.enumerate() if t.name == 'fake-parameters']
        print('run', bool(spinner and spinner[0].daemon and spinner[0].is_alive()), flush=True)
        print('stopped' if self._stop.wait(30) else 'timeout', flush=True)

def before_run(node):
    print('before', flush=True)
    if mode == 'signal-early':
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.1)

args = ['fake', '--ros-args', '--params-file', '/nonexistent/x.yaml'] if mode == 'badargs' else None
code = run_polled_node('fake', Fake, args, before_run=before_run)
print('exit', code, flush=True)
sys.exit(code)
'''


def readline(proc, timeout_s=60.0) -> str:
    """``proc.stdout.readline()`` that fails the test (and kills the child) after ``timeout_s``."""
    out = []
    reader = threading.Thread(target=lambda: out.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    if reader.is_alive():
        proc.kill()
        pytest.fail(f'no line from the child within {timeout_s} s')
    return out[0]


def _child(mode):
    return subprocess.Popen([sys.executable, '-c', _CHILD, mode], env=ros_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_run_polled_node_exits_2_with_the_node_name_on_a_bad_parameter():
    proc = _child('bad')
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert 'fake: gains.kp: must be > 0' in err and 'before' not in out


def test_given_a_node_refused_after_its_entities_are_made_then_it_is_destroyed_before_shutdown():
    proc = _child('bad-late')
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert 'fake: gains.ki: must be >= 0' in err
    # rclpy's own parameter-event publisher and ours; then rclpy shuts down, and only then
    assert out.split('\n')[:3] == ['destroyed 2 publishers', 'shutdown', 'exit 2'], out


def test_run_polled_node_exits_2_when_rclpy_cannot_start():
    proc = _child('badargs')
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert 'fake: cannot start:' in err


def test_run_polled_node_serves_parameters_in_a_thread_and_sigterm_stops_the_loop():
    proc = _child('run')
    try:
        assert readline(proc).strip() == 'before'
        assert readline(proc).strip() == 'run True'
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert out.split() == ['stopped', 'exit', '0']


def test_run_polled_node_does_not_start_the_loop_after_a_signal_during_before_run():
    proc = _child('signal-early')
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert out.split() == ['before', 'exit', '0']


# --- run_spinning_node -----------------------------------------------------------------------------

_SPINNING = r'''
import sys
from rclpy.node import Node
from pprobot_interfaces.node_main import run_spinning_node
from pprobot_model.params import ParameterError

mode = sys.argv[1]

class Spinning(Node):
    def __init__(self):
        if mode == 'bad':
            raise ParameterError('segments', 'must not be empty')
        super().__init__('spinning')
        self.create_timer(0.01, self.tick)
        self.ticks = 0

    def tick(self):
        self.ticks += 1
        if self.ticks == 5:
            print('spinning', flush=True)

print('exit', run_spinning_node('spinning', Spinning), flush=True)
'''


def test_run_spinning_node_runs_callbacks_until_sigterm_and_exits_0():
    proc = subprocess.Popen([sys.executable, '-c', _SPINNING, 'run'], env=ros_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert readline(proc).strip() == 'spinning'
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert out.split() == ['exit', '0'] and 'Traceback' not in err


def test_run_spinning_node_exits_2_with_the_node_name_on_a_bad_parameter():
    proc = subprocess.run([sys.executable, '-c', _SPINNING, 'bad'], env=ros_env(), text=True,
                          capture_output=True, timeout=60)
    assert proc.stdout.split() == ['exit', '2'], proc.stderr
    assert 'spinning: segments: must not be empty' in proc.stderr


# --- the lockstep stop: every reliable sample acknowledged before the process goes --------------

_BURST = r'''
import os, signal, sys, time
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from sensor_msgs.msg import Image
from pprobot_interfaces.node_main import run_spinning_node

N = int(sys.argv[1])

class Burst(Node):
    """A lockstep node that publishes N large samples at once and is stopped at once."""
    def __init__(self):
        super().__init__('burst')
        self.lockstep = True
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=N,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(Image, '/burst', qos)
        self.timer = self.create_timer(0.05, self.burst)

    def burst(self):
        if self.pub.get_subscription_count() < 1:
            return
        self.timer.cancel()
        time.sleep(0.5)
        msg = Image(height=128, width=128, encoding='mono8', step=128, data=bytes(128 * 128))
        for i in range(N):
            msg.header.frame_id = str(i)
            self.pub.publish(msg)
        os.kill(os.getpid(), signal.SIGTERM)     # the spin loop ends after this callback

print('exit', run_spinning_node('burst', Burst), flush=True)
'''


def test_a_lockstep_node_stopped_right_after_a_burst_still_delivers_every_reliable_sample(
        ros_env, ros_probe):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    n = 3000                                           # 49 MB: longer to send than to exit
    probe = ros_probe(namespace='/')
    got = probe.collect(Image, '/burst', QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=n, reliability=ReliabilityPolicy.RELIABLE))
    proc = subprocess.Popen([sys.executable, '-c', _BURST, str(n)], env=ros_env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        out, err = proc.communicate(timeout=90)
    finally:
        proc.kill()
    assert out.split() == ['exit', '0'], err
    assert 'did not acknowledge' not in err
    probe.spin_until(lambda: len(got) >= n, 10.0)
    assert [m.header.frame_id for m in got] == [str(i) for i in range(n)]
