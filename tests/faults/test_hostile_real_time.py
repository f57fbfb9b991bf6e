"""Hostile publishers against the rig in real time: the real-time input paths refuse and count.

In real time the nodes take their inputs on other code paths than in lockstep (the controller
checks each stamp against its wall clock, the plant holds the newest torque), so one kind of bad
message per input topic (hostile.py), plus a burst, is published beside the rig's own
publishers.  Only what does not depend on the host is asserted: the fed node counted them
under the expected reason (at least one: best-effort samples may be lost before the node), every
node is alive and kept going (plant ticks, controller ticks, tracker fixes all advanced).  That
the closed loop does not notice is test_hostile.py's, in lockstep; how close to nominal the
rates stay under a flood is timing, bench/graph.py's.
"""
from __future__ import annotations

import pytest

from faultlib import DIAG_PERIOD_S, Graph, Monitor, num
from hostile import HostileRig

pytestmark = pytest.mark.node

REAL_TIME_KINDS = ('torque_nan', 'joints_stamp_an_hour_ahead', 'absolute_nan', 'vision_wrong_frame',
                   'reference_nan', 'image_64x64', 'joints_burst_20khz')
"""One kind per input topic, the stamp check against the wall clock, and a 20 kHz burst (last,
as in hostile.KINDS: its backlog must not land in another kind's window)."""

ADVANCING = {('controller', 'loop'): 'ticks_total', ('plant', 'loop'): 'ticks',
             ('tracker', 'tracking'): 'fixes_published'}


@pytest.fixture(scope='module')
def hostile(module_node_procs, module_ros_env, module_ros_probe, tmp_path_factory):
    """The module's real-time rig, running and converged, with its hostile publishers."""
    graph = Graph(module_node_procs, module_ros_env, tmp_path_factory.mktemp('hostile_rt'),
                  'constant')
    rig = HostileRig(graph, Monitor(module_ros_probe('hostile_rt'), ()), lockstep=False)
    rig.start()
    return rig


@pytest.mark.parametrize('name', REAL_TIME_KINDS)
def test_given_a_hostile_publisher_in_real_time_then_counted_and_every_node_goes_on(hostile, name):
    mon, graph = hostile.monitor, hostile.graph
    kind, node, part, counted, counted0, restarted = hostile.prepare(name)
    before = {key: mon.status(*key) for key in ADVANCING}

    sent, t0, t1 = hostile.inject(kind)
    after = mon.wait_status(node, part, timeout_s=10.0, after_ns=t1 + int(DIAG_PERIOD_S * 1e9))
    assert after is not None, graph.logs()
    assert all(graph.alive().values()), graph.logs()
    later = {key: mon.wait_status(*key, timeout_s=10.0, after_ns=t1) for key in ADVANCING}
    figures = {
        'sent': sent,
        'restarted_before': restarted,
        'counted': num(after.values, counted, 0.0) - counted0,
        'advanced': {f'{n}.{k}': num(later[n, p].values if later[n, p] else None, k)
                     - num(before[n, p], k) for (n, p), k in ADVANCING.items()},
    }
    print(f'{name}: {figures}')
    assert 1 <= figures['counted'] <= sent, (figures, after.values)
    assert all(d > 0 for d in figures['advanced'].values()), figures
