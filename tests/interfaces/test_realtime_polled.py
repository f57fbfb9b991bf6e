"""The polled-node skeleton (pprobot_interfaces.realtime.polled): the callback group an executor
never runs, the configuration handed over between ticks, diagnostics in chunks, stop."""

import threading
import time

import pytest
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor

from pprobot_interfaces.realtime import PolledCallbackGroup, PolledNode

from wirelib import ros_env

pytestmark = pytest.mark.node  # in-test nodes on a DDS domain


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




# --- PolledNode ------------------------------------------------------------------------------------

class Loop(PolledNode):
    """A PolledNode that records what the skeleton asks of it."""

    def __init__(self, context):
        super().__init__('polled_loop', context=context)
        self.config = ('first',)
        self.configured = []
        self.published = []

    def configure(self, old, new):
        self.configured.append((old, new))

    def diagnostics_job(self, stamp_ns):
        self.published.append(('start', stamp_ns))
        yield
        self.published.append(('middle', stamp_ns))
        yield
        self.published.append(('end', stamp_ns))


@pytest.fixture
def loop():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env()['ROS_DOMAIN_ID']))
    node = Loop(context)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_given_a_configuration_offered_then_the_loop_takes_it_once_between_ticks(loop):
    loop.take_config()
    assert loop.configured == []                  # nothing offered yet
    second = ('second',)
    loop.offer_config(second)                     # from the parameter thread
    assert loop.config == ('first',)              # not before the loop asks
    loop.take_config()
    loop.take_config()
    assert loop.configured == [(('first',), second)] and loop.config is second


def test_given_a_diagnostics_job_then_it_runs_one_chunk_per_step_and_never_two_at_once(loop):
    assert loop.schedule_diagnostics(1)
    assert not loop.schedule_diagnostics(2)        # one job at a time
    loop.step_diagnostics()
    assert loop.published == [('start', 1)]
    loop.step_diagnostics()
    loop.step_diagnostics()
    assert loop.published == [('start', 1), ('middle', 1), ('end', 1)]
    loop.step_diagnostics()                        # finished: nothing more
    assert len(loop.published) == 3
    assert loop.schedule_diagnostics(3)
    loop.publish_diagnostics_now(4)                # at once, independently of the chunked job
    assert loop.published[3:] == [('start', 4), ('middle', 4), ('end', 4)]


def test_given_stop_then_the_loop_is_no_longer_running_and_a_waiter_is_woken(loop):
    sub = loop.create_subscription(PointStamped, 'nobody_publishes', lambda _: None, 10,
                                   callback_group=PolledCallbackGroup(), raw=True)
    waiter = loop.make_waiter([sub])
    assert loop.running
    woke = threading.Event()

    def wait():
        waiter.wait(30.0)
        woke.set()

    thread = threading.Thread(target=wait)
    thread.start()
    time.sleep(0.1)
    loop.stop()
    thread.join(10.0)
    assert woke.is_set() and not loop.running


def test_given_lockstep_then_the_loop_keeps_normal_scheduling(loop, monkeypatch):
    import pprobot_interfaces.realtime.polled as polled
    calls = []
    monkeypatch.setattr(polled, 'apply_realtime_priority', lambda logger, p, m: calls.append((p, m)))
    monkeypatch.setattr(polled, 'set_timer_slack_ns', lambda ns: calls.append(('slack', ns)))
    loop.lockstep = True
    loop.prepare_loop(1, 50)
    loop.apply_realtime(50)
    assert calls == []
    loop.lockstep = False
    loop.prepare_loop(1, 50)
    loop.apply_realtime(50, 40)
    assert calls == [('slack', 1), (50, 0), (50, 40)]
