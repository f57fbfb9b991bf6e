"""Every benchmark script starts: ``--help`` exits 0 and describes it (a benchmark is not run in
CI, so a crash in its argument parsing would otherwise go unnoticed until someone needs it),
and the platform floor bench prints its JSON on a short run."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / 'bench'
SCRIPTS = sorted(p for p in BENCH.glob('*.py') if p.name != 'benchproc.py')


def test_the_bench_folder_has_the_scripts_the_readme_lists():
    readme = (BENCH / 'README.md').read_text()
    assert SCRIPTS
    for script in SCRIPTS:
        assert f'`{script.name}`' in readme, f'{script.name} is not in bench/README.md'


@pytest.mark.parametrize('script', SCRIPTS, ids=lambda p: p.name)
def test_help_exits_0(script):
    proc = subprocess.run([sys.executable, str(script), '--help'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'usage:' in proc.stdout


def test_platform_prints_the_floor_of_an_empty_loop():
    proc = subprocess.run([sys.executable, str(BENCH / 'floor.py'), '--duration', '0.5',
                           '--priority', '0'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for mode in ('sleep', 'spin'):
        m = out[mode]
        assert 0 < m['ticks'] <= 1001        # 0.5 s of 0.5 ms ticks at most (late ones are skipped)
        assert 0 <= m['lateness_us']['p50'] <= m['lateness_us']['p99'] <= m['lateness_us']['max']
        assert len(m['worst_gaps']) == min(m['periods_gt_1ms'], 5)
        assert m['steal_percent'] >= 0
    assert out['spin']['spin_us'] == 100.0 and out['sleep']['spin_us'] == 0.0


@pytest.mark.node  # a graph's middleware, one process per node
def test_graph_io_runs_every_part_of_the_graphs_middleware_in_its_own_process():
    proc = subprocess.run([sys.executable, str(BENCH / 'floor.py'), '--duration', '1',
                           '--mode', 'sleep', '--priority', '0', '--graph-io'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    g = json.loads(proc.stdout)['graph_io']
    # the controller and the recorder read every plant stream, the tracker the images too
    assert g['readers'] == {'joint_states': 2, 'ground_truth': 1, 'joint_states_absolute': 2,
                            'camera_image': 2}
    assert set(g['cpu_percent']) == {'plant', 'controller', 'tracker', 'recorder'}
    assert all(v > 0 for v in g['cpu_percent'].values()), g['cpu_percent']
    assert g['cores_with_recorder'] == round(sum(g['cpu_percent'].values()) / 100.0, 3)
    assert g['commands_taken_hz'] > 0 and g['plant_loop']['ticks'] > 0
    # the tracker's part answers the images (stamped as the plant stamps them): one with a bad
    # stamp ended it at the first image.  How many it answers is a measurement (a loaded CI
    # host answered 154 of 180), not this test's business.
    assert g['images_published'] > 0 and g['images_answered'] > 0, g


def _bench_module(name):
    import importlib
    sys.path.insert(0, str(BENCH))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(BENCH))


def test_given_an_empty_loop_without_overruns_then_the_target_is_judged_at_its_resolution():
    graph = _bench_module('graph')
    loop = {'overruns_per_1e5_ticks': 2.5, 'period_deviation_us': {'p99': 40.0}}
    floor = {'overruns_per_1e5_ticks': 0.0, 'period_deviation_p99_us': 30.0, 'ticks': 40_000}
    v = graph.versus_platform(loop, {'with_recorder': 90.0}, floor)['overruns_vs_empty_loop']
    # no overrun in 40 000 ticks: a rate under 2.5 per 10^5; one controller overrun in as many
    # ticks is within 1.5 x that, two are not
    assert (v['value'], v['resolution_per_1e5'], v['holds']) == (None, 2.5, True)
    loop['overruns_per_1e5_ticks'] = 5.0
    assert graph.versus_platform(loop, {'with_recorder': 90.0}, floor)[
        'overruns_vs_empty_loop']['holds'] is False
    # an empty loop that did overrun is judged by its rate: 1.5 x 10 per 10^5
    floor['overruns_per_1e5_ticks'] = 10.0
    for controller, holds in ((15.0, True), (15.1, False)):
        loop['overruns_per_1e5_ticks'] = controller
        v = graph.versus_platform(loop, {'with_recorder': 90.0}, floor)['overruns_vs_empty_loop']
        assert v['holds'] is holds and v['value'] == round(controller / 10.0, 2)
    # without its tick count (the loop run beside the graph) the rate alone
    del floor['ticks']
    floor['overruns_per_1e5_ticks'] = 0.0
    loop['overruns_per_1e5_ticks'] = 2.5
    assert graph.versus_platform(loop, {'with_recorder': 90.0}, floor)[
        'overruns_vs_empty_loop']['holds'] is False


def test_the_machine_figures_carry_its_speed_before_and_after():
    benchproc = _bench_module('benchproc')
    machine = benchproc.Machine()
    figures = machine.finish()
    for key in ('speed_before', 'speed_after'):
        assert set(figures[key]) == {'python_loop_ms', 'clock_read_ns', 'syscall_ns'}
        assert all(v > 0 for v in figures[key].values()), figures[key]


def test_given_alternate_windows_then_the_pairs_cancel_a_drift_of_the_host():
    param_ab = _bench_module('param_ab')
    # B costs 5 points less than A in the plant, the host slows by 1 point a window throughout
    windows = [(i % 2, {'plant': 50.0 + i - 5.0 * (i % 2), 'recorder': 20.0}) for i in range(8)]
    out = param_ab.summarize(windows)
    # side by side the drift leaks in (A: 50, 52, 54, 56; B: 46, 48, 50, 52) ...
    assert out['per_value'][0]['plant']['median'] == 53.0
    assert out['per_value'][1]['plant']['median'] == 49.0
    # ... each window against its two neighbours cancels it: B - A = -5 in each of the 6
    assert out['paired']['plant'] == {'median': -5.0, 'q25': -5.0, 'q75': -5.0, 'n': 6}
    assert out['paired']['total']['median'] == -5.0
    assert out['paired']['recorder']['median'] == 0.0
    assert out['paired']['total_share'] == round(-5.0 / 73.0, 4)
    # a window whose processes differ (one died) is in no comparison: 3 of the 6 are left
    windows[3] = (1, {'plant': 40.0})
    assert param_ab.summarize(windows)['paired']['plant']['n'] == 3


def test_param_ab_reads_values_as_the_parameter_files_do():
    param_ab = _bench_module('param_ab')
    assert [param_ab.parse_value(v) for v in ('0.005', '5', 'true', '0.0', 'zero_torque')] == \
        [0.005, 5, True, 0.0, 'zero_torque']
    assert type(param_ab.parse_value('0.0')) is float and type(param_ab.parse_value('0')) is int
    assert param_ab.parse_target('plant:cpu_affinity') == ('plant', 'cpu_affinity')
    for bad in ('plant', 'camera:x', 'plant:'):
        with pytest.raises(ValueError):
            param_ab.parse_target(bad)


def test_given_a_domain_in_use_then_each_bench_reports_it_as_its_json_error(monkeypatch, capsys):
    import os
    graph = _bench_module('graph')
    monkeypatch.setattr(os, 'environ', os.environ.copy())      # it sets local-host discovery
    monkeypatch.setattr(graph, 'domain_is_free', lambda domain: domain != 17)
    assert graph.claim_domain_or_report('soak', 18) == 18
    assert capsys.readouterr().out == ''
    assert graph.claim_domain_or_report('soak', 17) is None
    out = json.loads(capsys.readouterr().out)
    assert out == {'bench': 'soak', 'error': 'domain 17 is in use: pass another --domain-id'}


def test_given_udp_then_the_graph_bench_and_all_it_starts_use_the_udp_profile(monkeypatch):
    import os
    graph = _bench_module('graph')
    monkeypatch.setattr(os, 'environ', os.environ.copy())      # it sets the discovery
    monkeypatch.setattr(graph, 'domain_is_free', lambda domain: True)
    graph.claim_domain(18, udp=True)
    # LOCALHOST would make rmw_fastrtps add shared memory to the profile's one transport
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(graph.UDP_PROFILE)
    assert graph.UDP_PROFILE.is_file()
    graph.claim_domain(18)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_the_kill_loop_counts_the_kills_after_which_the_plant_skipped_ticks():
    kill_loop = _bench_module('kill_loop')
    rows = [{'trip_ms': 140.0, 'skipped_ticks': 0, 'stall_ms': 0.0, 'starts': 1},
            {'trip_ms': 3083.2, 'skipped_ticks': 2000, 'stall_ms': 1000.0, 'starts': 1},
            {'trip_ms': None, 'skipped_ticks': None, 'stall_ms': None, 'starts': 2},
            {'trip_ms': 220.0, 'skipped_ticks': 46, 'stall_ms': 23.0, 'starts': 1}]
    assert kill_loop.summarize(rows) == {
        'kills': 4, 'kills_with_skipped_ticks': 2, 'stall_ms': [23.0, 1000.0],
        'trip_not_seen': 1, 'trip_ms': {'p50': 220.0, 'max': 3083.2}, 'second_starts': 1}
    with pytest.raises(SystemExit) as exit_:
        kill_loop.main(['--kills', '0'])
    assert exit_.value.code == 2
