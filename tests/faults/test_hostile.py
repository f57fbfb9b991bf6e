"""A hostile publisher on every input topic of every node of the rig running in lockstep.

One rig (the four nodes in lockstep simulated time, regulating to a constant set-point) serves
the whole module; each test publishes one kind of bad message (hostile.py: :data:`KINDS`) on
one topic, beside the rig's own publisher, for about half a second (bursts: a second at 20 kHz),
stamped with the graph's simulated time, then checks from ``/diagnostics``:

- the node the topic feeds rejected them and counted them under the expected reason: every one
  when they fit in half the reader's history (the lockstep streams are reliable, keep-last
  10 000; the tracker's images 100), else (bursts) at least one;
- the closed loop did not notice: every node is alive and simulated time went on, the
  controller computed every tick with eq. 44 (mode ``running``: not one tick damping, faulted or
  waiting), no tick was abandoned, no set-point came late, no stamp fell off the tick grid; the
  plant never timed out waiting for an input, stepped no tick with zero torque and its watchdog
  never tripped; the tracker kept answering.  A burst larger than the reader's keep-last
  history can evict the rig's own sample with the hostile ones (2000 images at 2 kHz against
  the tracker's 100: once the plant waited for a pixel until its 5 s timeout): for those kinds
  only the going on and the mode are asserted, the counters moved are printed, and the test
  waits until the node has worked through its backlog (its count steady over two statuses:
  20 000 NaN joint_states once kept the controller busy for more than 5 s on a loaded host, and the plant timed
  out waiting for a torque during the next kind), so that every kind starts from a rig that
  keeps up.

In lockstep these are exact, whatever the host does: no figure here depends on timing
(test_hostile_real_time.py covers the real-time input paths; rates under load are
bench/graph.py's).  A kind that kills a node fails its test; the next test restarts the node.
"""
from __future__ import annotations

import pytest

from faultlib import DIAG_PERIOD_S, Graph, Monitor, num
from hostile import KINDS, HostileRig
from pprobot_interfaces.contract import LOCKSTEP_QOS_DEPTH

pytestmark = [pytest.mark.node, pytest.mark.lockstep]

READER_DEPTH = {'camera/image_raw': 100}
"""History depth of the fed node's reader in lockstep where it is not LOCKSTEP_QOS_DEPTH."""


def _all_arrive(kind) -> bool:
    """True when every message of ``kind`` must reach the node: it sends at most half the
    reader's history (keep-last: a flood beyond it drops the oldest unread samples, and the
    plant's resend recovers a real one lost with them)."""
    depth = READER_DEPTH.get(kind.topic, LOCKSTEP_QOS_DEPTH)
    return kind.rate_hz * kind.duration_s <= depth // 2


UNCHANGED = {
    ('controller', 'control'): ('ticks_damping', 'ticks_fault', 'ticks_waiting',
                                'transitions_running_to_damping', 'lockstep_abandoned_ticks',
                                'lockstep_late_references', 'lockstep_off_grid_stamps'),
    ('plant', 'loop'): ('lockstep_timeouts', 'lockstep_zero_torque_ticks'),
    ('plant', 'torque'): ('watchdog_trips',),
}
"""Counters a bad message must not move: (node, diagnostics part) -> keys."""

ADVANCING = {('controller', 'control'): 'ticks_running', ('plant', 'loop'): 'ticks',
             ('tracker', 'tracking'): 'fixes_published'}
"""Counters that must go on: the loop ran through the injection."""


@pytest.fixture(scope='module')
def hostile(module_node_procs, module_ros_env, module_ros_probe, tmp_path_factory):
    """The module's lockstep rig, running and converged, with its hostile publishers."""
    graph = Graph(module_node_procs, module_ros_env, tmp_path_factory.mktemp('hostile'),
                  'constant', lockstep=True)
    rig = HostileRig(graph, Monitor(module_ros_probe('hostile'), ()), lockstep=True)
    rig.start()
    return rig


def _snapshot(mon: Monitor, after_ns: int | None = None) -> dict:
    """The newest status of every part :data:`UNCHANGED` and :data:`ADVANCING` read (received
    after ``after_ns`` when given, waiting for it)."""
    out = {}
    for node, part in {*UNCHANGED, *ADVANCING}:
        status = mon.wait_status(node, part, timeout_s=10.0, after_ns=after_ns) \
            if after_ns is not None else None
        out[node, part] = status.values if status is not None else mon.status(node, part)
    return out


@pytest.mark.parametrize('name', list(KINDS))
def test_given_a_hostile_publisher_then_every_message_is_counted_and_the_loop_does_not_notice(
        hostile, name):
    mon, graph = hostile.monitor, hostile.graph
    prepared = hostile.prepare(name)
    kind, node, part, counted, counted0, restarted = prepared
    before = _snapshot(mon)

    sent, t0, t1 = hostile.inject(kind)
    # reliable streams: wait until every message reached the node (bursts: a status after them)
    if counted and _all_arrive(kind):
        mon.wait_status(node, part, lambda v: num(v, counted, 0.0) - counted0 >= sent, 10.0,
                        after_ns=t0)
    after = _snapshot(mon, t1 + int(DIAG_PERIOD_S * 1e9))
    assert all(graph.alive().values()), graph.logs()
    assert all(v is not None for v in after.values()), (after, graph.logs())
    fed = mon.status(node, part)
    # a burst beyond the history: the node may still be rejecting it; the next kind starts drained
    drain_s = None if _all_arrive(kind) else hostile.drain(prepared, t1)

    figures = {
        'sent': sent,
        'restarted_before': restarted,
        'counted': (num(fed, counted, 0.0) - counted0) if counted else None,
        'moved': {f'{n}.{k}': num(after[n, p], k, 0.0) - num(before[n, p], k, 0.0)
                  for (n, p), keys in UNCHANGED.items() for k in keys
                  if num(after[n, p], k, 0.0) != num(before[n, p], k, 0.0)},
        'advanced': {f'{n}.{k}': num(after[n, p], k) - num(before[n, p], k)
                     for (n, p), k in ADVANCING.items()},
        'mode': after['controller', 'control'].get('mode'),
        'simulated_s': num(after['plant', 'loop'], 'sim_time_s') - num(before['plant', 'loop'], 'sim_time_s'),
        'wall_s': (t1 - t0) * 1e-9,
        'drain_s': drain_s,
    }
    print(f'{name}: {figures}')
    if counted:
        if _all_arrive(kind):
            assert figures['counted'] == sent, f'{figures} {fed}'
        else:
            assert 1 <= figures['counted'] <= sent, f'{figures} {fed}'
    if _all_arrive(kind):
        assert figures['moved'] == {}, f'{figures}\n{graph.logs()}'
    assert all(d > 0 for d in figures['advanced'].values()), f'{figures}\n{after}'
    assert figures['mode'] == 'running', f'{figures}\n{graph.logs()}'
    if counted and not _all_arrive(kind):
        assert drain_s is not None, f'{figures}: the node still rejecting 60 s after the burst\n{graph.logs()}'
