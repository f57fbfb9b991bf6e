"""Two rigs on one machine with different ROS_DOMAIN_IDs do not see each other.

Rig A is the whole graph regulating to (76, 54) px, in lockstep for 2 s of simulated time (its
convergence is then the same on any host); rig B, on another domain, is a real-time plant that
starts elsewhere (0.03, 0) m with no load, so it rests exactly there without commands, and a
reference node holding (40, 90) px.  Same node names, same topics.  A probe on each domain:

- on A the graph has one plant and one reference, every reference received is A's, no ground
  truth sample is B's resting position, and A's controller brings A's end effector towards A's
  set-point (its error in the last 0.5 s is under half of that in the first 0.1 s);
- on B no torque ever arrives (A's controller does not drive B: B's watchdog is still waiting
  for its first command), the end effector has not moved, and the reference is B's.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from faultlib import Graph, Monitor, image_errors, num

pytestmark = [pytest.mark.node, pytest.mark.lockstep]

B_START_M = (0.03, 0.0)
B_REFERENCE_PX = (40.0, 90.0)
A_REFERENCE_PX = (76.0, 54.0)       # config/experiments/constant.yaml
A_RUN_S = 2.0
"""Simulated time rig A runs for before the checks [s]."""


def test_given_two_rigs_on_two_domains_then_neither_sees_the_other(
        node_procs, ros_env, ros_env_b, ros_probe, tmp_path):
    domain_b = int(ros_env_b['ROS_DOMAIN_ID'])
    work_b = tmp_path / 'rig_b'
    work_b.mkdir()
    rig_b = Graph(node_procs, ros_env_b, work_b, 'constant', params={
                      'plant': {'initial.end_effector_m': list(B_START_M),
                                'load.active_torque_nm': [0.0, 0.0, 0.0]},
                      'reference': {'centre_px': list(B_REFERENCE_PX)}})
    rig_b.start('plant', 'reference')
    rig_a = Graph(node_procs, ros_env, tmp_path, 'constant', lockstep=True)
    on_a = Monitor(ros_probe('probe_a'))
    on_b = Monitor(ros_probe('probe_b', domain_id=domain_b))
    rig_a.start()
    assert rig_a.wait_running(on_a, 30.0), rig_a.logs()

    def simulated_s() -> float:
        stamps = [st for _, st, _ in on_a.data['ground_truth']]
        return (max(stamps) - min(stamps)) * 1e-9 if stamps else 0.0
    t0 = time.monotonic()
    assert on_a.until(lambda: simulated_s() >= A_RUN_S, 120.0), (simulated_s(), rig_a.logs())
    print(f'rig A: {simulated_s():.2f} s of simulated time in {time.monotonic() - t0:.1f} s')
    on_b.poll()
    assert on_b.until(lambda: on_b.data['ground_truth'] and on_b.data['reference']
                      and on_b.status('plant', 'torque') is not None, 10.0), rig_b.logs()
    assert all(rig_b.alive().values()), rig_b.logs()

    node = on_a.probe.node
    names = sorted(f'{ns}/{n}' for n, ns in node.get_node_names_and_namespaces()
                   if ns == '/pprobot')
    print(f'domain {on_a.probe.context.get_domain_id()}: {names}; domain {domain_b}: rig B')
    assert names.count('/pprobot/plant') == 1 and names.count('/pprobot/reference') == 1, names
    assert node.count_publishers('/pprobot/ground_truth') == 1
    assert {xy for _, _, xy in on_a.data['reference']} == {A_REFERENCE_PX}
    a_xy = np.array([xy for _, _, xy in on_a.data['ground_truth']])
    assert np.linalg.norm(a_xy - B_START_M, axis=1).min() > 5e-3       # A never rests at B's start
    # A's loop closed on A's plant: its error fell to under half of what it was at the start
    # (stamps are simulated time; in real time a slow host left 3.3 px of 5.5 in the last 0.5 s
    # of 5 s, the error swinging from 6.5 back to 1.8 px: 2026-12-21, a clean-clone CI)
    stamps = [st for _, st, _ in on_a.data['ground_truth']]
    first = max(min(stamps), min(st for _, st, _ in on_a.data['reference']))  # errors need a reference
    newest = max(stamps)
    e0 = image_errors(on_a, first, first + 100_000_000)
    e = image_errors(on_a, newest - 500_000_000, newest + 1)
    print(f'rig A error: first 0.1 s {e0.mean():.2f} px, last 0.5 s {e.mean():.2f} px')
    # (ground truth at 200 Hz: 20 samples in the first 0.1 s, 100 in the last 0.5 s; most of them)
    assert e0.size >= 10 and e.size >= 50 and e.mean() < 0.5 * e0.mean(), \
        (e0.size, e.size, e0.mean(), e.mean())

    assert on_b.data['torques'] == []
    torque_b = on_b.status('plant', 'torque')
    assert torque_b['watchdog'] == 'waiting' and num(torque_b, 'commands_total') == 0, torque_b
    b_xy = np.array([xy for _, _, xy in on_b.data['ground_truth']])
    assert np.abs(b_xy - B_START_M).max() < 1e-9                 # B never moved
    assert {xy for _, _, xy in on_b.data['reference']} == {B_REFERENCE_PX}
