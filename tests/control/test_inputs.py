"""pprobot_control.inputs on fake subscriptions (no DDS): what each input stage takes, feeds and
refuses, with the wire layer's serialized bytes."""
import math
from collections import deque
from types import SimpleNamespace

from rclpy.serialization import serialize_message

from pprobot_control.inputs import INPUTS, REFERENCE_POLL_TICKS, ControllerInputs, InputStream
from pprobot_interfaces import ACTIVE_JOINTS, ALL_JOINTS, CAMERA_FRAME, make_joint_state, pixel_to_point

NOW = 1_800_000_000_000_000_000


class FakeSubscription:
    """A subscription whose ``handle.take_message(type, raw)`` pops queued bytes."""

    def __init__(self):
        self.queue = deque()
        self.handle = SimpleNamespace(take_message=self._take)

    def _take(self, msg_type, raw):
        return (self.queue.popleft(), None) if self.queue else None


class FakeCore:
    def __init__(self):
        self.fed = []

    def joint_state(self, theta, stamp, now):
        self.fed.append(('joint_state', tuple(theta), stamp))

    def absolute(self, theta, alpha, stamp, now):
        self.fed.append(('absolute', tuple(theta), tuple(alpha), stamp))

    def vision(self, xi, stamp, now):
        self.fed.append(('vision', tuple(xi), stamp))

    def reference(self, xi, stamp, now):
        self.fed.append(('reference', tuple(xi), stamp))


def make_inputs():
    streams = {name: InputStream(name, topic, FakeSubscription(), msg_type, 0.0)
               for name, (topic, msg_type) in INPUTS.items()}
    warnings = []
    return ControllerInputs(streams, warnings.append), streams, warnings


def push(streams, name, msg):
    streams[name].sub.queue.append(serialize_message(msg))


def test_real_time_feeds_every_encoder_sample_and_only_the_newest_of_the_others():
    inputs, streams, _ = make_inputs()
    for k in range(3):
        push(streams, 'joint_states', make_joint_state(NOW + k, ACTIVE_JOINTS, position=(k, 0.0, 0.0)))
        push(streams, 'absolute', make_joint_state(NOW + k, ALL_JOINTS, position=(k,) * 6))
        push(streams, 'vision', pixel_to_point((k, 1.0), NOW + k, CAMERA_FRAME))
        push(streams, 'reference', pixel_to_point((64.0, k), NOW + k, CAMERA_FRAME))
    core = FakeCore()
    inputs.poll_real_time(core, NOW, 1)                  # not a reference tick
    assert [f[0] for f in core.fed] == ['joint_state'] * 3 + ['absolute', 'vision']
    assert core.fed[3] == ('absolute', (2.0,) * 3, (2.0,) * 3, NOW + 2)
    assert core.fed[4] == ('vision', (2.0, 1.0), NOW + 2)
    core.fed.clear()
    inputs.poll_real_time(core, NOW, REFERENCE_POLL_TICKS)
    assert core.fed == [('reference', (64.0, 2.0), NOW + 2)]
    assert {n: s.taken for n, s in streams.items()} == {n: 3 for n in INPUTS}


def test_real_time_refuses_a_stamp_far_from_the_node_clock_and_counts_every_refusal():
    inputs, streams, warnings = make_inputs()
    push(streams, 'joint_states', make_joint_state(NOW - 5 * 10**9, ACTIVE_JOINTS, position=(1.0, 2.0, 3.0)))
    push(streams, 'joint_states', make_joint_state(NOW, ACTIVE_JOINTS, position=(math.nan, 2.0, 3.0)))
    push(streams, 'joint_states', make_joint_state(NOW, ('theta1', 'theta2'), position=(1.0, 2.0)))
    push(streams, 'vision', pixel_to_point((1.0, 2.0), NOW, 'elsewhere'))
    core = FakeCore()
    inputs.poll_real_time(core, NOW, 1)
    assert core.fed == []
    assert streams['joint_states'].rejects.counts == {'bad_stamp': 1, 'non_finite': 1, 'missing_name': 1}
    assert streams['vision'].rejects.counts == {'wrong_frame': 1}
    assert len(warnings) == 4 and all(w.startswith('dropped ') for w in warnings)


class FakeLockstepInputs:
    def __init__(self, last_tick=None):
        self.last_tick = last_tick
        self.offered = []

    def stamp_ns(self, k):
        return NOW + k * 500_000

    def expected_ns(self):
        return None if self.last_tick is None else self.stamp_ns(self.last_tick + 1)

    def offer_joint_state(self, theta, stamp):
        self.offered.append(('joint_state', stamp))

    def offer_absolute(self, theta, alpha, stamp):
        self.offered.append(('absolute', stamp))

    def offer_vision(self, xi, stamp):
        self.offered.append(('vision', None if xi is None else tuple(xi), stamp))

    def offer_reference(self, xi, stamp):
        self.offered.append(('reference', tuple(xi), stamp))


def test_lockstep_offers_every_sample_a_nan_pixel_as_lost_and_sees_a_resent_tick():
    inputs, streams, _ = make_inputs()
    feed = FakeLockstepInputs(last_tick=4)
    push(streams, 'joint_states', make_joint_state(feed.stamp_ns(4), ACTIVE_JOINTS, position=(1.0, 2.0, 3.0)))
    push(streams, 'joint_states', make_joint_state(feed.stamp_ns(5), ACTIVE_JOINTS, position=(1.0, 2.0, 3.0)))
    push(streams, 'vision', pixel_to_point((math.nan, math.nan), NOW, CAMERA_FRAME))
    push(streams, 'vision', pixel_to_point((3.0, 4.0), NOW + 1, CAMERA_FRAME))
    push(streams, 'reference', pixel_to_point((64.0, 60.0), NOW, CAMERA_FRAME))
    assert inputs.poll_lockstep(feed) is True          # tick 4 came again: the plant resends
    assert feed.offered == [('joint_state', feed.stamp_ns(5)), ('vision', None, NOW),
                            ('vision', (3.0, 4.0), NOW + 1), ('reference', (64.0, 60.0), NOW)]
    assert inputs.poll_lockstep(feed) is False


def test_lockstep_refuses_a_stamp_far_from_the_tick_awaited_in_the_real_time_order_of_checks():
    inputs, streams, warnings = make_inputs()
    feed = FakeLockstepInputs(last_tick=4)
    hour = 3600 * 10**9
    # on the tick grid an hour ahead: offered, it would move the controller's tick
    push(streams, 'joint_states', make_joint_state(feed.stamp_ns(5) + hour, ACTIVE_JOINTS, position=(1.0, 2.0, 3.0)))
    push(streams, 'absolute', make_joint_state(feed.stamp_ns(5) - hour, ALL_JOINTS, position=(1.0,) * 6))
    push(streams, 'vision', pixel_to_point((3.0, 4.0), feed.stamp_ns(5) + hour, CAMERA_FRAME))
    push(streams, 'vision', pixel_to_point((math.nan, math.nan), feed.stamp_ns(5), 'elsewhere'))
    push(streams, 'vision', pixel_to_point((math.nan, 4.0), feed.stamp_ns(5), CAMERA_FRAME))
    push(streams, 'reference', pixel_to_point((64.0, 60.0), feed.stamp_ns(5) + hour, CAMERA_FRAME))
    assert inputs.poll_lockstep(feed) is False
    # the reference is exempt (published ahead of its stamp, transient-local)
    assert feed.offered == [('reference', (64.0, 60.0), feed.stamp_ns(5) + hour)]
    assert streams['joint_states'].rejects.counts == {'bad_stamp': 1}
    assert streams['absolute'].rejects.counts == {'bad_stamp': 1}
    # a "lost" answer is one in the camera frame: elsewhere its NaNs are values like any other
    assert streams['vision'].rejects.counts == {'bad_stamp': 1, 'non_finite': 2}
    assert 'from the tick awaited' in warnings[0]
    # before the first incremental sample nothing is awaited: no distance to check
    first = FakeLockstepInputs()
    push(streams, 'joint_states', make_joint_state(NOW + hour, ACTIVE_JOINTS, position=(1.0, 2.0, 3.0)))
    inputs.poll_lockstep(first)
    assert first.offered == [('joint_state', NOW + hour)]
