"""The paper's two-computer architecture: two network namespaces joined by a veth pair.

Namespace ``a`` (the rig's computer) runs the plant, the tracker and the recorder; namespace
``b`` (the control computer) runs the controller and the reference node.  DDS discovers over the
link (``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``) and every sample travels over UDP
(``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``): joint_states, the absolute encoders and the tracker's
pixels from a to b, the torques from b to a.  The test process is in neither namespace, so the
run is judged from the bag recorded in ``a`` (which also holds the controller's diagnostics,
received over the link):

- the closed loop converges: the error (ground truth vs reference) over the last 0.5 s is
  below 1 px, it never exceeds the initial step (no
  divergence), and the rig never hit a mechanical stop (the controller's modes are printed,
  not asserted: damping and fault are its designed reactions to a host that starves it);
- with 5 % loss and 1 ms delay each way (``tc netem``, or ``impairment.py`` in a third
  namespace where the kernel has no netem) the rig never hits a stop.  How close it comes to
  the set-point, and how far it strays on the way, are printed, not asserted: the link is then
  what the host makes of it.  On a loaded host the Python forwarder delays frames by up to 45
  ms (p99) and the starved controller damps and faults, 4.2 px left after 10 s once at load
  average 5, still converging; once (two busy loops beside the suite) the forwarder's p99
  delay was 159 ms and it lost 52 % of the torques, the loop, fed pixels that old, swung out
  to 24 px for 1.5 s and came back to 1.2 px; on a slow host (2026-12-21, a clean-clone CI
  alone) 216 ms p99, 44 % of the torques lost, and the loop swung between 2 and 28 px for the
  10 s.  Whether the loop holds over the impaired link is the lockstep test's (below): there
  every torque is the offline run's.  And the diagnostics show the degradation: the controller takes fewer of the plant's joint_states (its
  ``joint_states_taken`` against the plant's ticks) and their age grows by the delay.  The
  link's own loss is measured by a second recorder in ``b`` (sequence-number gaps of the samples
  that crossed) and by the one in ``a`` for the torques.  These are asserted one-sided (at
  least the impairment): a recorder starved of CPU on a loaded host drops samples too (2 % of
  the torques on the clean link once, at load average 4), so how little a clean link loses is
  a measurement, printed, not asserted.

In lockstep (the plant owns simulated time, every stream reliable) the same two hosts and the
same impaired link change how long a run takes, not what it computes: 0.5 s of the constant
experiment (1000 ticks) gives every torque and every ground-truth sample of ``pprobot
experiment --vision rendered`` bit for bit (11 s of wall time through the forwarder, each lost
sample waiting for its repair; 1 s, 2000 ticks, took 23 s).
"""
from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from faultlib import VENV_BIN, errors_px, impair, num
from lockstepcheck import assert_bag_ticks_equal_offline

pytestmark = pytest.mark.node

RUN_S = 10.0
"""Closed-loop run recorded after the torques first cross the link [s]: the 16 px step of
config/experiments/constant.yaml settles below 0.1 px in about 7 s (the integral charging
against the load)."""
LOSS, DELAY_MS = 0.05, 1.0


def recorded(summary_text: str) -> dict[str, tuple[int, int]]:
    """``{topic: (messages, drops)}`` from the summary ``pprobot record`` prints at its close
    (drops: gaps in the publisher's sequence numbers, i.e. samples lost on the way)."""
    found = {}
    for m in re.finditer(r'^\s+(/\S+)\s+(\d+)\s+(?:\S+ Hz|-)\s+drops (\d+)$', summary_text,
                         re.MULTILINE):
        found[m.group(1)] = (int(m.group(2)), int(m.group(3)))
    return found


def _loss(counts: tuple[int, int]) -> float:
    return counts[1] / max(1, counts[0] + counts[1])


def _statuses(series, name: str, after_ns: int) -> list[tuple[int, dict]]:
    out = []
    for stamp, array in series.diagnostics:
        for status in array.status:
            if status.name == name and stamp >= after_ns:
                out.append((stamp, {kv.key: kv.value for kv in status.values}))
    return sorted(out, key=lambda s: s[0])


def _rate(statuses, key: str) -> float:
    """``Δkey / Δstamp`` between the first and the last status [1/s]."""
    (t0, v0), (t1, v1) = statuses[0], statuses[-1]
    return (num(v1, key) - num(v0, key)) / ((t1 - t0) * 1e-9)


@pytest.mark.parametrize('impaired', [False, True], ids=['clean', 'loss5pct_delay1ms'])
def test_given_the_rig_on_two_hosts_then_the_loop_converges_and_degradation_shows(
        impaired, netns, rig, node_procs, ros_env, tmp_path):
    from pprobot_tools.report import read_series

    pair = netns(impaired)
    env = {**ros_env, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
           'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    method, forwarder = impair(pair, node_procs, LOSS, DELAY_MS) if impaired else ('none', None)
    in_a, in_b = pair.exec_prefix(pair.a), pair.exec_prefix(pair.b)
    bag = tmp_path / 'bag'
    recorder = node_procs([*in_a, VENV_BIN / 'pprobot', 'record', bag, '--progress', '1'],
                          env=env, name='recorder')
    # what crosses a -> b, as received in b (the recorder's history never overflows: its drops
    # are the link's losses)
    counter_b = node_procs([*in_b, VENV_BIN / 'pprobot', 'record', tmp_path / 'bag_b',
                            '--topics', 'joint_states', 'end_effector_px', '--progress', '0'],
                           env=env, name='recorder_b')
    graph = rig('constant', env=env, prefix={'plant': in_a, 'tracker': in_a,
                                             'controller': in_b, 'reference': in_b})

    def recorder_has(*topics):
        out = node_procs.log(recorder, 'stdout')
        return all(f'first message on /pprobot/{t}' in out for t in topics)

    def wait(predicate, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            assert all(graph.alive().values()) and recorder.poll() is None, graph.logs()
            time.sleep(0.05)
        return False

    for r in (recorder, counter_b):
        assert wait(lambda: 'topics subscribed' in node_procs.log(r, 'stdout'), 20.0), \
            node_procs.log(r)
    graph.start()
    # the loop is closed once the controller's torques, computed from the plant's joint states
    # and the tracker's pixels, come back over the link
    assert wait(lambda: recorder_has('ground_truth', 'end_effector_px', 'motor_torques'), 40.0), \
        (node_procs.log(recorder, 'stdout')[-2000:], graph.logs())
    closed_ns = time.time_ns()
    assert not wait(lambda: False, RUN_S)
    # a clean exit (bag closed, summary printed, code 0), not a quick one: on a loaded fresh-clone
    # CI the impaired run's recorder, 42 000 samples behind, closed its bag but took over 3 s to exit
    for r in (recorder, counter_b):
        assert node_procs.stop(r, sigint_wait_s=15.0) == 0, node_procs.log(r)
    assert all(graph.alive().values()), graph.logs()
    in_b_counts = recorded(node_procs.log(counter_b, 'stdout'))
    in_a_counts = recorded(node_procs.log(recorder, 'stdout'))
    stats = None
    if forwarder is not None:
        assert node_procs.stop(forwarder) == 0, node_procs.log(forwarder)
        stats = json.loads(node_procs.log(forwarder, 'stdout'))

    s = read_series(bag)
    end_ns = int(s.gt_ns[-1])
    e = errors_px(s.ref_ns, s.ref_px, s.gt_ns, s.gt_m)
    t = s.gt_ns[np.searchsorted(s.gt_ns, s.ref_ns.min()):] if s.ref_ns.size else s.gt_ns
    final = e[t >= end_ns - 500_000_000]
    late = e[t >= end_ns - 2_000_000_000]
    closed = e[t >= closed_ns]
    settled = _statuses(s, 'pprobot/plant: mechanics', closed_ns)
    control = _statuses(s, 'pprobot/controller: control', closed_ns + 1_000_000_000)
    plant_loop = _statuses(s, 'pprobot/plant: loop', closed_ns + 1_000_000_000)
    torque = _statuses(s, 'pprobot/plant: torque', closed_ns + 1_000_000_000)
    figures = {
        'impairment': method,
        'final_error_px': round(float(final.mean()), 3),
        'last_2s_max_error_px': round(float(late.max()), 3),
        'max_error_px': round(float(closed.max()), 3),
        'stops': num(settled[-1][1], 'stop_count') - num(settled[0][1], 'stop_count'),
        'peak_torque_nm': round(float(np.abs(s.tau_nm[s.tau_ns >= closed_ns]).max()), 3),
        'link_loss_a_to_b': round(_loss(in_b_counts['/pprobot/joint_states']), 4),
        'link_loss_b_to_a': round(_loss(in_a_counts['/pprobot/motor_torques']), 4),
        'controller_takes_of_plant_ticks': round(_rate(control, 'joint_states_taken')
                                                 / _rate(plant_loop, 'ticks'), 4),
        'joint_states_age_ms_median': round(float(np.median(
            [num(v, 'joint_states_age_ms') for _, v in control])), 2),
        'vision_age_ms_median': round(float(np.median(
            [num(v, 'vision_age_ms') for _, v in control])), 2),
        'plant_commands_hz_median': round(float(np.median(
            [num(v, 'commands_hz') for _, v in torque]))),
        'damping_entries': num(control[-1][1], 'transitions_running_to_damping'),
        'modes': sorted({v['mode'] for _, v in control}),
        'forwarder': stats,
    }
    print(f'two computers ({method}): {figures}')
    print('error per 0.5 s [px]:', [round(float(e[(t >= a) & (t < a + 500_000_000)].mean()), 2)
                                    for a in range(int(t[0]), end_ns - 250_000_000, 500_000_000)])
    # enough ground truth for the last 0.5 s's mean (100 at 200 Hz, fewer over the lossy link: 89
    # at 5 % loss; a recorder the host starves drops more: 393 of 1000 once at 2 kHz, beside two
    # more rclpy processes starting and stopping in a loop)
    assert final.size >= 25, figures
    if not impaired:
        assert figures['final_error_px'] < 1.0, figures
    if not impaired:
        # last_2s_max_error_px is printed, not asserted: a controller starved by the host damps
        # or faults for a while and the error swings (2.2-2.3 px once at load average 4)
        assert figures['max_error_px'] < 20.0, figures        # the step is 15.6 px
    assert figures['stops'] == 0, figures
    # no assertion on the modes: in real time damping (vision 15 ms late) and fault (encoders
    # stale) are the controller's designed reactions to a starved host, and both came with
    # load (fault at load average 6, still converging to 0.2 px); the loop must recover
    if impaired:
        # 5 % of the frames lost each way, the controller's joint states a millisecond older.
        # One-sided: the impairment must show; a loaded host only adds to each figure (a
        # recorder starved of CPU drops samples it then counts as lost on the link)
        for way in ('link_loss_a_to_b', 'link_loss_b_to_a'):
            assert figures[way] >= 0.02, figures
        assert figures['controller_takes_of_plant_ticks'] <= 0.98, figures
        assert figures['joint_states_age_ms_median'] >= DELAY_MS, figures


LOCKSTEP_RUN_S = 0.5
"""Simulated time of the lockstep run over the impaired link [s] (1000 ticks: 33 absolute samples,
100 exposures and deliveries)."""


@pytest.mark.lockstep
@pytest.mark.timeout(400)
def test_given_the_lockstep_rig_on_two_hosts_and_a_lossy_delayed_link_then_every_torque_is_the_offline_one(
        netns, node_procs, ros_env, tmp_path):
    """Lockstep across the link: 5 % loss and 1 ms delay each way change how long the run takes,
    not what it computes: every tick's torque, as the plant received it in ``a``, and every
    ground-truth sample equal ``pprobot experiment --vision rendered`` bit for bit."""
    from faultlib import Graph
    from pprobot_model.experiment import load_experiment, run_experiment
    from pprobot_tools.report import read_series

    pair = netns(True)
    env = {**ros_env, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
           'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    method, forwarder = impair(pair, node_procs, LOSS, DELAY_MS)
    in_a, in_b = pair.exec_prefix(pair.a), pair.exec_prefix(pair.b)
    bag = tmp_path / 'bag'
    recorder = node_procs([*in_a, VENV_BIN / 'pprobot', 'record', bag, '--lockstep', '--progress', '0'],
                          env=env, name='recorder')
    end = time.monotonic() + 20.0
    while 'topics subscribed' not in node_procs.log(recorder, 'stdout'):
        assert time.monotonic() < end and recorder.poll() is None, node_procs.log(recorder)
        time.sleep(0.05)
    graph = Graph(node_procs, env, tmp_path, 'constant', lockstep=True,
                  params={'plant': {'stop_after_s': LOCKSTEP_RUN_S, 'lockstep_start_subscribers': 2}},
                  prefix={'plant': in_a, 'tracker': in_a, 'controller': in_b, 'reference': in_b})
    t0 = time.monotonic()
    graph.start()
    plant = graph.procs['plant']
    # the plant ends the run itself after LOCKSTEP_RUN_S of simulated time, with code 0
    while plant.poll() is None:
        others = {n: a for n, a in graph.alive().items() if n != 'plant'}
        assert all(others.values()) and recorder.poll() is None and time.monotonic() - t0 < 300.0, \
            graph.logs()
        time.sleep(0.1)
    wall_s = time.monotonic() - t0
    assert plant.returncode == 0, graph.logs()
    assert node_procs.stop(recorder, sigint_wait_s=15.0) == 0, node_procs.log(recorder)
    stats = None
    if forwarder is not None:
        assert node_procs.stop(forwarder) == 0, node_procs.log(forwarder)
        stats = json.loads(node_procs.log(forwarder, 'stdout'))
    factor = re.search(r'real-time factor ([0-9.]+)', graph.log('plant'))

    setup = load_experiment(Path(__file__).resolve().parents[2] / 'config' / 'experiments' / 'constant.yaml')
    offline = run_experiment(setup.replace(vision='rendered'), duration_s=LOCKSTEP_RUN_S)
    n = int(round(LOCKSTEP_RUN_S / 0.0005))
    s = read_series(bag)
    print(f'lockstep over two hosts ({method}, {LOSS:.0%} loss, {DELAY_MS:g} ms each way): '
          f'{n} ticks in {wall_s:.1f} s from the start of the nodes, plant: '
          f'{factor.group(0) if factor else "?"}; torques recorded {len(s.tau_ns)} '
          f'(re-sent ticks answered again); forwarder {stats}')
    # every tick of simulated time, each torque and ground-truth sample the offline one
    assert_bag_ticks_equal_offline(s, offline, n, setup)
    if stats is not None:
        # the forwarder did drop samples both ways (the reliable lockstep streams repaired them)
        assert all(d['dropped'] > 0 for d in stats['directions'].values()), stats
