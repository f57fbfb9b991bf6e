"""What the tests of pprobot_interfaces share: value strategies, the stamp of "now", the
rejection matcher and the round trip through the wire; a fresh thread and an isolated ROS
environment for the real-time layer's tests.  Put on ``sys.path`` by conftest.py."""
import os
import threading

import pytest
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message

from pprobot_interfaces import NS_PER_S, REASONS, MessageRejected

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
stamps_ns = st.integers(min_value=1, max_value=(2**31 - 1) * NS_PER_S)
NOW_NS = 1_700_000_000 * NS_PER_S


def rejected(reason):
    """Context manager: the block raises MessageRejected with ``reason``."""
    assert reason in REASONS
    return pytest.raises(MessageRejected, match=f'^{reason}: ')


def wire(msg):
    """The message as a subscriber receives it (serialised then deserialised)."""
    return deserialize_message(serialize_message(msg), type(msg))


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


class FakeClock:
    """A monotonic clock [ns] for the pacers' and the deadline wait's tests: it moves when slept
    on (by the time asked plus ``oversleep_ns``), by ``step_ns`` per reading (so a busy wait
    ends), or when a test adds the work of a tick to :attr:`now`.  Call it, or its
    :meth:`clock`, to read it; :attr:`sleeps` [s] and :attr:`readings` count what was asked."""

    def __init__(self, now=0, step_ns=0, oversleep_ns=0):
        self.now, self.step_ns, self.oversleep_ns = now, step_ns, oversleep_ns
        self.sleeps, self.readings = [], 0

    def __call__(self):
        self.readings += 1
        self.now += self.step_ns
        return self.now

    clock = __call__

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += int(round(s * 1e9)) + self.oversleep_ns
