"""Processes of the running rig killed with SIGKILL, then restarted.

- the controller: the plant's watchdog zeroes the torque ``watchdog_timeout_s`` (20 ms) after
  the last command and says so in ``/diagnostics``; a new controller takes over and the loop
  converges again;
- the tracker: the controller's vision goes stale and it enters damping within 50 ms; a new
  tracker brings it back to running and the error converges again;
- the recorder (``pprobot record``) of the running rig: the bag reads back everything the
  recorder had written by a progress line 0.6 s (a checkpoint) before its last one, ``pprobot
  report`` accepts it, and the rig lives on (every node lives, the torques still flow; the
  longest gap in them is printed).

The times are measured on the wire, not taken from the nodes' word: the plant's torque cut is
found in its ground truth (the end effector's acceleration jumps when the held command drops to
zero), timed from the command the plant says it held (``last_command_stamp_ns``), the damping
in the controller's torques (the torque that balances the load under eq. 44 collapses to
``-(S^T)^+ K_D Xdot``, which is zero at rest).  Runs use
``config/experiments/constant.yaml`` (regulation to (76, 54) px): after a kill the load drives
the rig onto a mechanical stop (about 43 px away), from where the new process must bring it
back.  The new process is started as the first was, and once more if it does not hear all its
peers within 15 s (``faultlib.Graph.restart``: Fast DDS 2.14.5 can leave a process restarted
after a SIGKILL deaf on shared memory; a second start hears them).  The test prints each extra
start.

A SIGKILL can also stall a peer for seconds (Fast DDS's shared-memory transport: beside two busy
loops the plant's loop stopped for 0.1-3.0 s at 2-4 % of the controller's kills; README.md and
``bench/kill_loop.py``).  The plant then steps the ticks it missed without publishing them
(``max_catchup_s``), and the watchdog's cut may fall among them, unseen.  When the plant's own
diagnostics count such ticks (``skipped_ticks``) between the kill and the trip, the watchdog test
restarts the controller and kills the new one (:data:`KILLS`), and prints it.
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest

from faultlib import T_NS, VENV_BIN, image_errors, num

pytestmark = pytest.mark.node

CONVERGED_PX = 1.0
"""Mean error over 0.5 s that counts as converged again [px] (offline: 0.003 px; on the graph
~0.2 px after 5 s)."""
KILLS = 2
"""Controllers the watchdog test may kill: one more when the plant stalled at the first kill
(see the module doc)."""


def _converges(monitor, after_ns: int, timeout_s: float) -> tuple[bool, float, float]:
    """Poll until the mean error over the newest 0.5 s of ground truth is below CONVERGED_PX;
    returns (converged, seconds it took from ``after_ns``, that mean error [px])."""
    found = {'mean': math.nan, 's': math.nan}

    def converged():
        newest = max((st for _, st, _ in monitor.data['ground_truth']), default=0)
        if newest - after_ns < 500_000_000:
            return False
        e = image_errors(monitor, newest - 500_000_000, newest + 1)
        if e.size < 50:                  # 0.5 s of ground truth: 100 samples at 200 Hz
            return False
        found.update(mean=float(e.mean()), s=(newest - after_ns) * 1e-9)
        return found['mean'] < CONVERGED_PX

    ok = monitor.until(converged, timeout_s)
    return ok, found['s'], found['mean']


def torque_steps(monitor, from_ns: int, to_ns: int) -> tuple[list[tuple[int, float]], list]:
    """The ticks at which the torque applied by the plant may have jumped, largest first, as
    ``(stamp [ns], prominence)``: the jump's size relative to the median tick-to-tick change;
    and the gaps of the ground truth received in the window, ``(from, to)`` stamps [ns].

    The ground truth (the plant's ``ground_truth_period_s: 0.0``) is sampled every tick at the tick's start and the torque is held over the
    tick, so a torque step at tick k is a step of the end effector's acceleration: a change of
    the second difference ``x[j+1] - 2 x[j] + x[j-1]`` between consecutive ticks, searched in
    ``[from_ns, to_ns)`` over four samples each one tick after the other (a sample received
    twice counts once).
    """
    gt = sorted({st: xy for _, st, xy in monitor.data['ground_truth']
                 if from_ns - 4 * T_NS <= st < to_ns + 4 * T_NS}.items())
    t = np.array([st for st, _ in gt], dtype=np.int64)
    x = np.array([xy for _, xy in gt])
    gaps = [(int(a), int(b)) for a, b in zip(t[:-1], t[1:]) if b - a != T_NS]
    if len(t) < 24:
        return [], gaps
    a = x[2:] - 2 * x[1:-1] + x[:-2]                       # at t[1:-1]
    da = np.linalg.norm(np.diff(a, axis=0), axis=1)        # from x[i..i+3]: a step at t[i+2]
    step = np.diff(t) == T_NS
    consecutive = step[:-2] & step[1:-1] & step[2:]        # those four samples one tick apart
    tick = t[2:-1]
    usable = consecutive & (tick >= from_ns) & (tick < to_ns)
    if usable.sum() < 20:
        return [], gaps
    median = np.median(da[usable])
    order = np.argsort(np.where(usable, da, -1.0))[::-1]
    return [(int(tick[i]), float(da[i] / median)) for i in order[:int(usable.sum())]], gaps


def _first_after(monitor, held_ns: int) -> str:
    """When the first ground truth after ``held_ns`` came, and how many came in all."""
    later = sorted(st for _, st, _ in monitor.data['ground_truth'] if st > held_ns)
    first = f'{(later[0] - held_ns) * 1e-6:+.1f} ms' if later else 'none'
    return f'{first}, {len(later)} in all'


def test_given_the_controller_killed_then_the_watchdog_cuts_the_torque_and_a_new_controller_takes_over(
        rig, monitor):
    # every tick's ground truth: torque_steps finds the tick at which the torque was cut
    graph = rig('constant', params={'plant': {'ground_truth_period_s': 0.0}})
    mon = monitor()
    graph.start()
    assert graph.wait_running(mon, 30.0), graph.not_running(mon)
    mon.run(3.0)
    for kill in range(1, KILLS + 1):
        before = mon.status('plant', 'torque')
        assert before['watchdog'] == 'active', before
        skipped_before = num(mon.status('plant', 'loop'), 'skipped_ticks')
        timeout_ms = num(before, 'watchdog_timeout_s') * 1e3

        t_kill = graph.kill('controller')
        mon.run(0.4)
        # 6 s: after a plant stall at the kill the trip's status came up to 3.1 s after it
        tripped = mon.wait_status('plant', 'torque', lambda v: v['watchdog'] == 'tripped', 6.0,
                                  after_ns=t_kill)
        assert tripped is not None, graph.logs()
        # the command the plant held: its own report, against the newest the monitor received
        held = int(num(tripped.values, 'last_command_stamp_ns'))
        after = mon.wait_status('plant', 'loop', timeout_s=3.0, after_ns=tripped.rx_ns - 1)
        skipped = num(after.values if after else None, 'skipped_ticks') - skipped_before
        if skipped > 0 and kill < KILLS:
            # the plant stepped ticks without publishing (a stall over max_catchup_s) around
            # the kill: the cut may have happened unseen; the next controller is killed instead
            print(f'the plant stalled at the kill (see the module doc): {skipped:.0f} ticks '
                  f'stepped without publishing, the first ground truth after the held command '
                  f'{_first_after(mon, held)}; killing the next controller', flush=True)
            t_restart = time.time_ns()
            graph.restart('controller', mon)
            assert graph.wait_running(mon, 60.0, after_ns=t_restart), \
                graph.not_running(mon, t_restart)
            mon.run(3.0)
            continue
        break
    seen = max(st for _, st, _ in mon.data['torques'])
    steps, gaps = torque_steps(mon, held, held + int(100e6))
    if not steps:       # a plant that stopped publishing after the kill (a middleware stall)?
        pytest.fail(f'too little ground truth after the held command; gaps {gaps}; the first '
                    f'after it: {_first_after(mon, held)}; the plant skipped {skipped:.0f} '
                    f'ticks; {graph.logs()}')
    cut, prominence = steps[0]
    reaction_ms = (cut - held) * 1e-6
    seen_ms = lambda ns: f'{(ns - held) * 1e-6:+.2f}'
    context = (f'held command {(seen - held) * 1e-6:.2f} ms before the newest the monitor saw, '
               f'{(t_kill - held) * 1e-6:.2f} ms before the kill; largest steps (ms after the '
               f'held command, prominence): {[(seen_ms(st), round(p)) for st, p in steps[:4]]}; '
               f'ground-truth gaps: {[(seen_ms(a), seen_ms(b)) for a, b in gaps[:6]]}; '
               f'kill {kill} of at most {KILLS}')
    print(f'watchdog: torque cut {reaction_ms:.2f} ms after the held command '
          f'(prominence {prominence:.0f}x); {context}')
    assert prominence > 20, context
    # the hold lasts the timeout from the command's arrival and the cut lands on the next tick:
    # never before the timeout; after it by the command's transit (~0.3 ms on a quiet host,
    # 3.2 ms once at load average 4), so the upper bound only catches a watchdog that is broken
    assert timeout_ms - 1.0 <= reaction_ms <= 2.0 * timeout_ms, (reaction_ms, context)

    assert tripped.level == 1 and 'watchdog' in tripped.message, tripped
    assert [num(tripped.values, f'tau{i}_nm') for i in (1, 2, 3)] == [0.0, 0.0, 0.0]
    # this kill tripped it (a host that starves the loop also trips it on late commands)
    assert num(tripped.values, 'watchdog_trips') >= num(before, 'watchdog_trips') + 1
    assert num(tripped.values, 'command_age_s') > timeout_ms * 1e-3

    t_restart = time.time_ns()
    starts = graph.restart('controller', mon)
    assert graph.wait_running(mon, 60.0, after_ns=t_restart), graph.not_running(mon, t_restart)
    released = mon.wait_status('plant', 'torque', lambda v: v['watchdog'] == 'active'
                               and num(v, 'commands_hz') > 1000, 5.0)
    assert released is not None and released.level == 0, graph.logs()
    assert num(released.values, 'watchdog_trips') == num(tripped.values, 'watchdog_trips')
    running_s = (time.time_ns() - t_restart) * 1e-9
    ok, took_s, error = _converges(mon, t_restart, 20.0)
    print(f'controller restarted ({starts} start(s) {graph.deaf_restarts}): running after '
          f'{running_s:.1f} s, error below {CONVERGED_PX} px after {took_s:.1f} s ({error:.2f} px)')
    assert ok, (took_s, error, graph.logs())
    assert all(graph.alive().values()), graph.logs()


def test_given_the_tracker_killed_then_the_controller_damps_and_a_new_tracker_brings_it_back(
        rig, monitor):
    graph = rig('constant')
    mon = monitor()
    graph.start()
    assert graph.wait_running(mon, 30.0), graph.not_running(mon)
    mon.run(3.0)
    control = mon.status('controller', 'control')
    # entering damping is counted from every mode it may come from: a controller the host
    # starves may fault (stale encoders) at the kill and damp from there (a loaded CI run)
    into_damping = [k for k in control if k.startswith('transitions_') and k.endswith('_to_damping')]
    assert 'transitions_running_to_damping' in into_damping, sorted(control)
    to_damping = sum(num(control, k) for k in into_damping)

    t_kill = graph.kill('tracker')
    mon.run(0.3)
    last_vision = max(rx for rx, _, _ in mon.data['vision'])
    tau = sorted((st, float(np.linalg.norm(v))) for _, st, v in mon.data['torques']
                 if st > t_kill - int(300e6))
    running = np.median([n for st, n in tau if st < t_kill - int(50e6)])
    assert running > 0.01, running            # eq. 44 balancing the load: tens of mN m
    # damping entered: the start of the last run of small torques (a controller the host
    # starves may fault for a while before, zero torque too, and then run on its last vision
    # sample until that times out: a loaded CI run)
    large = [st for st, n in tau if n >= 0.1 * running]
    small = [(st, n) for st, n in tau if st > max(large[-1], last_vision)] if large else []
    assert len(small) > 100, tau[-5:]                          # and it stays there
    entry = small[0][0]
    print(f'damping: entered {(entry - t_kill) * 1e-6:.1f} ms after the kill, '
          f'{(entry - last_vision) * 1e-6:.1f} ms after the last vision sample; |tau| '
          f'{running * 1e3:.1f} -> {max(n for _, n in small) * 1e3:.3f} mN m, held for '
          f'{(small[-1][0] - entry) * 1e-6:.0f} ms')
    assert (entry - t_kill) * 1e-6 <= 50.0

    damping = mon.wait_status('controller', 'control', lambda v: v['mode'] == 'damping', 3.0,
                              after_ns=t_kill)
    assert damping is not None, graph.logs()
    assert damping.level == 1 and 'damping' in damping.message
    assert sum(num(damping.values, k) for k in into_damping) >= to_damping + 1, damping.values
    assert num(damping.values, 'vision_age_ms') > 15.0
    # damping still commands the drive: the plant's watchdog holds
    held = mon.wait_status('plant', 'torque', timeout_s=3.0, after_ns=t_kill + int(300e6))
    assert held is not None and held.values['watchdog'] == 'active', held

    t_restart = time.time_ns()
    starts = graph.restart('tracker', mon)
    back = mon.wait_status('controller', 'control', lambda v: v['mode'] == 'running', 60.0,
                           after_ns=t_restart)
    assert back is not None, graph.not_running(mon, t_restart)
    assert num(back.values, 'transitions_damping_to_running') >= 1
    ok, took_s, error = _converges(mon, t_restart, 20.0)
    print(f'tracker restarted ({starts} start(s) {graph.deaf_restarts}): running after '
          f'{(back.rx_ns - t_restart) * 1e-9:.1f} s, error below {CONVERGED_PX} px after '
          f'{took_s:.1f} s ({error:.2f} px)')
    assert ok, (took_s, error, graph.logs())
    assert all(graph.alive().values()), graph.logs()


def _progress_lines(stdout: str) -> list[tuple[float, dict[str, int]]]:
    """``pprobot record --progress`` lines: ``(elapsed s, {topic: messages written})``."""
    out: list[tuple[float, dict[str, int]]] = []
    for line in stdout.splitlines():
        head = re.match(r'record:\s+([0-9.]+) s\s+\d+ messages', line)
        if head:
            out.append((float(head.group(1)), {}))
        elif out and (row := re.match(r'\s+(/\S+)\s+(\d+)\s', line)):
            out[-1][1][row.group(1)] = int(row.group(2))
    return out


def test_given_the_recorder_of_the_running_rig_killed_then_the_bag_reads_up_to_a_second_before(
        rig, monitor, node_procs, tmp_path):
    from pprobot_interfaces.contract import TOPICS
    from pprobot_tools.bagfile import STATE_RECORDING, bag_state, open_reader

    bag = tmp_path / 'bag'
    recorder = node_procs([VENV_BIN / 'pprobot', 'record', bag, '--progress', '1'],
                          name='recorder')
    mon = monitor()
    assert mon.until(lambda: 'topics subscribed' in node_procs.log(recorder, 'stdout')
                     or recorder.poll() is not None, 20.0), node_procs.log(recorder)
    graph = rig('constant')
    graph.start()
    assert graph.wait_running(mon, 30.0), graph.not_running(mon)
    # discovery between the recorder and each node can lag under load: count from the moment
    # the recorder receives every stream
    fast = [spec.full_name for spec in TOPICS.values() if (spec.rate_hz or 0.0) >= 100.0]
    assert mon.until(lambda: all(f'first message on {t}' in node_procs.log(recorder, 'stdout')
                                 for t in fast), 20.0), node_procs.log(recorder, 'stdout')
    mon.run(3.0)
    t_kill = time.time_ns()
    os.killpg(recorder.pid, signal.SIGKILL)
    assert recorder.wait(timeout=10) == -signal.SIGKILL
    t_after = time.time_ns()
    mon.run(1.0)
    # the rig lives on: every node lives, the controller still reports and its torques still
    # flow (its mode is printed, not asserted: in real time a host that starves the tracker
    # makes it damp, recorder or not; once 172 ms without a pixel on a slow host).  Beside two
    # busy loops the controller once sent nothing for over 1 s after the kill and then took a
    # joint state 1.000 s old (a loaded CI run; not caught in the act: plausibly its loop thread
    # blocked in Fast DDS's shared-memory port check, which waits up to healthy_check_timeout_ms,
    # 1 s), and a kill loop saw torque gaps of 5.5-138 ms; so up to 2 s more are allowed, and
    # the gap is printed
    mon.until(lambda: mon.status('controller', 'control', t_after) is not None
              and mon.count('torques', t_after) > 0, 2.0)
    control = mon.status('controller', 'control', t_after)
    assert control is not None, graph.logs()
    torques = sorted(rx for rx, _, _ in mon.data['torques'] if rx > t_kill - int(100e6))
    gap_ms = float(max(np.diff(torques), default=0)) * 1e-6
    torques_after = mon.count('torques', t_after)
    waited_s = (time.time_ns() - t_after) * 1e-9
    print(f"recorder killed: {torques_after} torques in the next {waited_s:.1f} s, the longest "
          f"gap {gap_ms:.1f} ms, mode {control['mode']}")
    assert torques_after > 0
    assert all(graph.alive().values()), graph.logs()

    assert bag_state(bag) == STATE_RECORDING              # never closed
    reader = open_reader(bag)
    try:
        received: dict[str, list[int]] = {}
        for conn, timestamp, _ in reader.messages():
            received.setdefault(conn.topic, []).append(timestamp)
    finally:
        reader.close()
    expected = {spec.full_name for spec in TOPICS.values()}
    assert set(received) == expected, (sorted(received), sorted(expected))
    summary = {}
    for topic in fast:
        t = np.sort(np.array(received[topic], dtype=np.int64))
        summary[topic] = {'lag_s': round(float(t_kill - t[-1]) * 1e-9, 2), 'messages': len(t),
                          'largest_gap_ms': round(float(np.diff(t).max()) * 1e-6, 1)}
    print(f'recorder killed: per fast topic {summary}')
    # what the recorder had written by a progress line is in the bag once a checkpoint (every
    # 0.5 s of its loop, checked before the progress in each pass) has run: certainly by a
    # progress line at least 0.6 s later (the lines' elapsed time has 0.1 s steps).  How long
    # before the kill that was is the host's: the lag is printed, not asserted (1.76 s on a slow
    # host, the recorder behind two SCHED_FIFO loops; 0.5-1.0 s on a quiet one)
    progress = _progress_lines(node_procs.log(recorder, 'stdout'))
    assert progress, node_procs.log(recorder, 'stdout')
    last_s = progress[-1][0]
    written_s, written = max((p for p in progress if p[0] <= last_s - 0.6), default=(None, {}),
                             key=lambda p: p[0])
    print(f'recorder killed: its last progress line at {last_s} s, the one {written_s} s in the '
          f'bag: {written}')
    assert written_s is not None, progress
    for topic, count in written.items():
        assert len(received.get(topic, ())) >= count, (topic, count, len(received.get(topic, ())))
    for topic, s in summary.items():
        assert s['messages'] > 300, (topic, s)
    span_s = (max(received['/pprobot/joint_states']) - min(received['/pprobot/joint_states'])) * 1e-9
    print(f"recorder killed: joint_states {len(received['/pprobot/joint_states']) / span_s:.0f} "
          'a second in the bag')

    # the rig has done its part: stopped, so that the report (without its pictures: the metrics
    # of a bag never closed are the point) does not compete with two SCHED_FIFO loops (it took
    # over 120 s beside them on a slow host, 39 s alone with the pictures)
    for proc in graph.procs.values():
        node_procs.stop(proc)
    out = tmp_path / 'report'
    report = subprocess.run([str(VENV_BIN / 'pprobot'), 'report', str(bag), '--out', str(out),
                             '--warmup', '0', '--no-pictures'], capture_output=True, text=True,
                            timeout=120)
    assert report.returncode == 0, report.stderr[-2000:]
    metrics = json.loads((out / 'metrics.json').read_text())
    assert math.isfinite(metrics['rms_error_px']), metrics
