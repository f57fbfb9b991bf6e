"""pprobot_sim.lockstep_gate.LockstepGate.await_inputs on a stand-in node (no DDS): what tick k
waits for, what it counts as stale, how it resends, times out and stops."""
from collections import deque
from types import SimpleNamespace

from rclpy.serialization import serialize_message

from pprobot_interfaces import CAMERA_FRAME, pixel_to_point
from pprobot_model.plant_config import PlantConfig
from pprobot_sim.lockstep_gate import LATE, OK, STOP, TIMEOUT, LockstepGate


class Logger:
    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(('info', text))

    def error(self, text):
        self.lines.append(('error', text))

    warning = info


class Node:
    """What the gate reads of a PlantNode: commands, pixel answers, a waiter, the configuration."""

    def __init__(self, **config):
        self.config = PlantConfig(lockstep=True, **config)
        self.commands = deque()       # (tau, stamp) batches, one per take_commands call
        self.pixels = deque()
        self.sub_pixel = SimpleNamespace(handle=SimpleNamespace(take_message=self._take_pixel))
        self.clock = SimpleNamespace(schedule=SimpleNamespace(period_s=0.0005))
        self.running = True
        self.logger = Logger()
        self.waits = []
        self.waiter = SimpleNamespace(wait=self.waits.append)
        self.diagnostics = 0

    def _take_pixel(self, msg_type, raw):
        return (self.pixels.popleft(), None) if self.pixels else None

    def take_commands(self):
        return iter(self.commands.popleft() if self.commands else ())

    def get_logger(self):
        return self.logger

    def publish_diagnostics_now(self, stamp):
        self.diagnostics += 1


def pixel(stamp):
    return serialize_message(pixel_to_point((1.0, 2.0), stamp, CAMERA_FRAME))


def test_given_the_torque_of_the_tick_then_it_steps_and_stale_commands_are_counted():
    node = Node()
    gate = LockstepGate(node)
    node.commands.append([((9.0, 9.0, 9.0), 100), ((1.0, 2.0, 3.0), 200)])
    assert gate.await_inputs(3, 200, None, lambda: None, False) == ((1.0, 2.0, 3.0), OK)
    assert gate.counts['stale_commands'] == 1 and gate.waiting_for == ''


def test_given_a_delivery_tick_then_it_also_waits_for_the_pixel_of_its_exposure():
    node = Node()
    gate = LockstepGate(node)
    node.commands.extend([[((1.0, 2.0, 3.0), 200)], []])
    node.pixels.extend([pixel(50)])                      # an older frame's answer only
    node.waiter = SimpleNamespace(wait=lambda s: node.pixels.append(pixel(100)))   # it comes
    tau, outcome = gate.await_inputs(3, 200, 100, lambda: None, False)
    assert (tau, outcome) == ((1.0, 2.0, 3.0), OK) and gate.last_delivered == 100
    assert 100 not in gate.answered and 50 in gate.answered


def test_given_no_answer_then_it_resends_then_times_out_with_zero_torque_saying_what_it_waits_for():
    node = Node(lockstep_resend_s=0.01, lockstep_timeout_s=0.05)
    gate = LockstepGate(node)
    node.waiter = SimpleNamespace(wait=lambda s: __import__('time').sleep(max(s, 0.0)))
    resent = []
    tau, outcome = gate.await_inputs(3, 200, None, lambda: resent.append(1), False)
    assert tau is None and outcome == TIMEOUT and len(resent) >= 2
    assert gate.counts['timeouts'] == 1 and gate.waiting_for.endswith('stamped 200 ns (tick 3)')
    assert node.diagnostics == 1 and node.logger.lines[-1][0] == 'error'
    # degraded: one period of wall time, then the next tick goes on with zero torque
    assert gate.await_inputs(4, 700, None, lambda: None, True) == (None, LATE)


def test_given_on_timeout_stop_or_a_stopped_node_then_it_stops():
    node = Node(lockstep_timeout_s=0.01, lockstep_on_timeout='stop')
    node.waiter = SimpleNamespace(wait=lambda s: __import__('time').sleep(max(s, 0.0)))
    assert LockstepGate(node).await_inputs(3, 200, None, lambda: None, False) == (None, STOP)
    node = Node()
    node.running = False
    assert LockstepGate(node).await_inputs(3, 200, None, lambda: None, False) == (None, STOP)
