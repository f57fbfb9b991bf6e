"""Bad parameters for every node: at start (a parameter file) and at runtime (SetParameters).

- A bad value in a parameter file: the node refuses to start, exit code 2, and its stderr names
  the parameter (``<node>: <parameter>: <reason>``).  The bad files of one node start at once.
- A bad runtime change through ``/pprobot/<node>/set_parameters`` on the running rig: refused,
  the reason names the parameter, ``get_parameters`` still returns the old value, and the rig
  keeps running.  The rig runs in lockstep (the parameter path is the same in both modes): its
  controller stays ``running`` whatever the host does, where in real time a starved process
  may damp or fault for a while, as designed.
"""
from __future__ import annotations

import math

import pytest
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python

from faultlib import CONFIG, EXECUTABLES, PARAM_FILES, VENV_BIN, Graph, Monitor, num

pytestmark = pytest.mark.node

START_REFUSED = {
    'plant': [('camera_latency_s', 'camera_latency_s: 2.0'),
              ('realtime_priority', 'realtime_priority: 120'),
              ('timing.control_period_s', 'timing:\n      control_period_s: -0.0005'),
              ('busy_wait_s', 'busy_wait_s: "long"', 'alone')],
    'tracker': [('threshold_fraction', 'threshold_fraction: 1.5'),
                ('executor', 'executor: magic'),
                ('min_area_px', 'min_area_px: -4')],
    'controller': [('gains.ki', 'gains:\n      ki: [0.1]'),
                   ('limits.torque_limit_nm', 'limits:\n      torque_limit_nm: -1.0'),
                   ('busy_wait_s', 'busy_wait_s: 0.01'),
                   ('joint_state_timeout_s', 'joint_state_timeout_s: 0.0'),
                   # the loop lowered under its middleware threads' 45: they would preempt it
                   ('middleware_priority', 'realtime_priority: 40')],
    'reference': [('kind', 'kind: sawtooth'),
                  ('frequency_hz', 'frequency_hz: [0.2]'),
                  ('amplitude_px', 'amplitude_px: 16.0')],
}
"""Per node: (parameter, the bad ``ros__parameters`` entry[, 'alone']).

``'alone'``: the bad file replaces the node's own file (``plant.yaml``) instead of following it.
rcl merges parameter files silently keeping the first file's value when a later one gives the
same parameter another type (``busy_wait_s: 0.0`` then ``busy_wait_s: "long"`` starts with 0.0),
so a wrongly typed value reaches the node only when no earlier file sets the parameter."""


@pytest.mark.parametrize('node', list(START_REFUSED))
def test_given_a_bad_parameter_file_then_the_node_exits_2_naming_the_parameter(
        node, node_procs, tmp_path):
    procs = []
    for k, (name, entry, *alone) in enumerate(START_REFUSED[node]):
        bad = tmp_path / f'bad{k}.yaml'
        bad.write_text(f'/**/{node}:\n  ros__parameters:\n    {entry}\n')
        argv = [VENV_BIN / EXECUTABLES[node], '--ros-args']
        files = PARAM_FILES[node][:1] if alone else PARAM_FILES[node]
        for f in files:
            argv += ['--params-file', CONFIG / f]
        argv += ['--params-file', bad]
        procs.append((name, node_procs(argv, name=f'{node}-bad{k}')))
    for name, proc in procs:
        code = node_procs.wait(proc, 60)
        stderr = node_procs.log(proc, 'stderr')
        assert code == 2, (name, code, stderr[-2000:])
        assert f'{node}: {name}' in stderr, (name, stderr[-2000:])


RUNTIME_REFUSED = [
    ('plant', 'watchdog_timeout_s', -1.0),
    ('plant', 'camera_latency_s', 'soon'),
    ('plant', 'geometry.link_length_m', 0.16),
    ('plant', 'realtime_priority', 150),
    ('controller', 'middleware_priority', 100),
    ('plant', 'middleware_priority', 60),                 # above its loop's 50
    ('tracker', 'threshold_fraction', 1.5),
    ('tracker', 'executor', 'single_threaded'),
    ('tracker', 'min_area_px', 'four'),
    ('tracker', 'roi_half_size_px', -3),
    ('controller', 'gains.kp', [-0.1, 0.22]),
    ('controller', 'gains.ki', [0.1]),
    ('controller', 'timing.control_period_s', 0.001),
    ('controller', 'limits.torque_limit_nm', math.nan),
    ('reference', 'kind', 'sawtooth'),
    ('reference', 'frequency_hz', [0.2]),
    ('reference', 'centre_px', [math.nan, 64.0]),
    ('reference', 'diagnostics_period_s', 0.5),
]
"""(node, parameter, bad value): out of range, wrong type, wrong length, not finite, read-only,
above the loop it serves."""


class ParameterClient:
    """Calls ``/pprobot/<node>/{set,get}_parameters`` from the module's probe."""

    def __init__(self, probe):
        self.probe = probe
        self._clients = {}

    def _client(self, node: str, srv_type, service: str):
        key = (node, service)
        if key not in self._clients:
            client = self.probe.node.create_client(srv_type, f'/pprobot/{node}/{service}')
            assert client.wait_for_service(timeout_sec=10.0), f'no /pprobot/{node}/{service}'
            self._clients[key] = client
        return self._clients[key]

    def _call(self, client, request):
        future = client.call_async(request)
        assert self.probe.spin_until(future.done, 10.0), 'no reply'
        return future.result()

    def get(self, node: str, name: str):
        """The current value of ``name`` (Python)."""
        reply = self._call(self._client(node, GetParameters, 'get_parameters'),
                           GetParameters.Request(names=[name]))
        return parameter_value_to_python(reply.values[0])

    def set(self, node: str, name: str, value):
        """The SetParametersResult of setting ``name`` to ``value``."""
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self._call(self._client(node, SetParameters, 'set_parameters'), request).results[0]


@pytest.fixture(scope='module')
def running(module_node_procs, module_ros_env, module_ros_probe, tmp_path_factory):
    """The rig of the module, running in lockstep, its monitor and a parameter client."""
    graph = Graph(module_node_procs, module_ros_env, tmp_path_factory.mktemp('params'),
                  'constant', lockstep=True)
    monitor = Monitor(module_ros_probe('params_monitor'), ())
    graph.start()
    assert graph.wait_running(monitor, 30.0), graph.logs()
    return graph, monitor, ParameterClient(module_ros_probe('params_client'))


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) or hasattr(a, 'tolist'):
        return list(a) == list(b)
    return a == b


@pytest.mark.parametrize('node, name, value', RUNTIME_REFUSED,
                         ids=[f'{n}-{p}-{v!r}' for n, p, v in RUNTIME_REFUSED])
def test_given_a_bad_runtime_change_then_refused_naming_it_and_the_old_value_kept(
        running, node, name, value):
    graph, monitor, params = running
    old = params.get(node, name)
    refused_before = num(monitor.status('controller', 'control'), 'refused_parameter_changes')
    result = params.set(node, name, value)
    print(f'{node} {name} := {value!r}: successful={result.successful}, reason={result.reason!r}')
    assert not result.successful, result
    assert name in result.reason, result.reason
    assert _same(params.get(node, name), old)
    after = monitor.wait_status('controller', 'control', timeout_s=5.0)
    assert after is not None and after.values['mode'] == 'running', graph.logs()
    if node == 'controller' and 'read-only' not in result.reason:
        # the node's own refusals (rclpy refuses read-only ones before the node sees them); the
        # next status may still be one whose values were taken before the refusal (the
        # diagnostics are built in chunks over several ticks)
        after = monitor.wait_status(
            'controller', 'control',
            lambda v: num(v, 'refused_parameter_changes') >= refused_before + 1, timeout_s=5.0)
        assert after is not None and after.values['mode'] == 'running', graph.logs()
    assert all(graph.alive().values()), graph.logs()
