"""The real-time plumbing the plant and the controller share (pprobot_interfaces.realtime and
the OS helpers of pprobot_model.timing): polled callback group, raw templates, timer slack,
SCHED_FIFO with its refusal, the deadline wait and the shape of the nodes' ``main()``."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from pprobot_interfaces import ACTIVE_JOINTS, make_joint_state, position_to_point, stamp_to_ns
from pprobot_interfaces.realtime import PolledCallbackGroup, RawTemplate, apply_realtime_priority
from pprobot_model.timing import set_realtime_priority, set_timer_slack_ns, sleep_until


def in_thread(fn):
    """``fn()`` in a fresh thread (per-thread settings do not leak into pytest's); its result."""
    out = {}
    thread = threading.Thread(target=lambda: out.setdefault('result', fn()))
    thread.start()
    thread.join(10)
    return out['result']


def ros_env() -> dict:
    env = dict(os.environ)
    env.pop('ROS_LOCALHOST_ONLY', None)
    env['ROS_DOMAIN_ID'] = str(1 + (os.getpid() + 37) % 100)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


# --- PolledCallbackGroup -------------------------------------------------------------------------

def test_given_a_polled_callback_group_then_an_executor_never_runs_its_callbacks():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env()['ROS_DOMAIN_ID']))
    try:
        node = rclpy.create_node('polled_probe', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        fired = {'polled': 0, 'default': 0}
        group = PolledCallbackGroup()
        node.create_timer(0.001, lambda: fired.__setitem__('polled', fired['polled'] + 1),
                          callback_group=group)
        node.create_timer(0.001, lambda: fired.__setitem__('default', fired['default'] + 1))
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        assert fired['default'] > 5          # the executor does run the ordinary timer
        assert fired['polled'] == 0
        assert not group.can_execute(None) and not group.beginning_execution(None)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


# --- RawTemplate ---------------------------------------------------------------------------------

def _set_effort(msg, values):
    msg.effort = list(values)


def _set_point(msg, values):
    msg.point.x, msg.point.y, msg.point.z = values


def test_given_a_raw_template_then_each_fill_is_the_bytes_rclpy_would_send():
    raw = RawTemplate(make_joint_state(0, ACTIVE_JOINTS, effort=(0.0,) * 3), _set_effort, 3)
    for stamp, tau in ((1, (0.0, 0.0, 0.0)), (1_797_000_000_123_456_789, (0.5, -1.25, 2.5e-7))):
        assert raw.fill(stamp, tau) == serialize_message(
            make_joint_state(stamp, ACTIVE_JOINTS, effort=tau))
    point = deserialize_message(
        RawTemplate(position_to_point((0.0, 0.0), 0), _set_point, 3).fill(7_000_000_042,
                                                                          (1.0, -2.0, 3.0)),
        PointStamped)
    assert (point.point.x, point.point.y, point.point.z) == (1.0, -2.0, 3.0)
    assert stamp_to_ns(point.header.stamp) == 7_000_000_042


def test_given_fields_that_do_not_write_the_values_then_the_template_refuses():
    with pytest.raises(ValueError, match='cannot locate'):
        RawTemplate(JointState(), lambda msg, values: None, 3)


# --- timer slack, SCHED_FIFO -----------------------------------------------------------------------

def timer_slack_ns() -> int:
    """The calling thread's timer slack, read back with prctl(PR_GET_TIMERSLACK)."""
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl.restype = ctypes.c_long
    return int(libc.prctl(30, 0, 0, 0, 0))       # PR_GET_TIMERSLACK


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='PR_SET_TIMERSLACK is Linux-only')
def test_timer_slack_is_set_for_the_calling_thread_only():
    def set_and_read():
        before = timer_slack_ns()
        return before, set_timer_slack_ns(12_345), timer_slack_ns()

    before, ok, slack = in_thread(set_and_read)
    assert before != 12_345 and ok is True and slack == 12_345
    assert timer_slack_ns() != 12_345           # this thread keeps its own slack
    with pytest.raises(ValueError):
        set_timer_slack_ns(0)


def test_realtime_priority_is_granted_where_the_os_grants_it(sched_fifo_refusal):
    if sched_fifo_refusal:
        pytest.skip(sched_fifo_refusal)

    def try_it():
        error = set_realtime_priority(10)
        policy, prio = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        restored = set_realtime_priority(0)
        return error, policy, prio, restored, os.sched_getscheduler(0)

    error, policy, prio, restored, after = in_thread(try_it)
    assert error is None and policy == os.SCHED_FIFO and prio == 10
    assert restored is None and after == os.SCHED_OTHER


def test_realtime_priority_refusal_says_why(sched_fifo_refusal):
    # an impossible priority is refused everywhere, with the reason; the thread keeps its policy
    def try_it():
        return set_realtime_priority(100), os.sched_getscheduler(0)

    error, policy = in_thread(try_it)
    assert isinstance(error, str) and error and policy == os.SCHED_OTHER
    if sched_fifo_refusal:          # without the right, a legal priority is refused too
        error, policy = in_thread(lambda: (set_realtime_priority(10), os.sched_getscheduler(0)))
        assert isinstance(error, str) and error and policy == os.SCHED_OTHER


class FakeLogger:
    def __init__(self):
        self.warnings = []

    def warning(self, text, **_):
        self.warnings.append(text)


def test_a_refused_realtime_priority_is_a_warning_and_the_loop_keeps_its_scheduling():
    logger = FakeLogger()
    error = in_thread(lambda: apply_realtime_priority(logger, 100))
    assert error and logger.warnings == [
        f'realtime_priority 100 refused ({error}): the loop keeps its scheduling']
    logger = FakeLogger()
    assert in_thread(lambda: (apply_realtime_priority(logger, 0), os.sched_getscheduler(0))) \
        == (None, os.SCHED_OTHER)
    assert logger.warnings == []


# --- sleep_until ---------------------------------------------------------------------------------

class FakeTime:
    def __init__(self):
        self.now = 1_000_000
        self.sleeps = []

    def clock(self):
        self.now += 10           # every reading costs 10 ns, so a busy-wait terminates
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += int(round(s * 1e9))


def test_sleep_until_sleeps_short_of_the_deadline_by_the_busy_wait_then_spins_to_it():
    ft = FakeTime()
    woke = sleep_until(ft.now + 500_000, 100_000, ft.clock, ft.sleep)
    assert ft.sleeps and abs(ft.sleeps[0] - 0.0004) < 1e-7
    assert 1_500_000 <= woke <= 1_500_030 and woke == ft.now


def test_sleep_until_a_passed_deadline_returns_at_once():
    ft = FakeTime()
    assert sleep_until(ft.now - 1_000, 0, ft.clock, ft.sleep) == ft.now
    assert ft.sleeps == []


# --- run_polled_node -------------------------------------------------------------------------------

_CHILD = r'''
import os, signal, sys, threading, time
from rclpy.node import Node
from pprobot_interfaces.realtime import run_polled_node
from pprobot_model.params import ParameterError

mode = sys.argv[1]

class Fake(Node):
    def __init__(self):
        if mode == 'bad':
            raise ParameterError('gains.kp', 'must be > 0')
        super().__init__('fake')
        self._stop = threading.Event()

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
