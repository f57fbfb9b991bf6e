"""The graph-wide parameter registry: every parameter every node of the graph declares.

ROS 2 ignores a parameter-file entry that no node declares, so a misspelt name
(``geometry.lnk_length_m``, ``gains.kpp``) would silently leave the documented value in force.
This module knows, without ROS, the full list of :class:`~pprobot_model.params.ParamSpec` each
node declares (:func:`node_params`) and checks parameter files against them
(:func:`check_params_files`); every node runs the check on its own ``--params-file`` arguments
at start (:func:`check_ros_args`, through
:func:`pprobot_interfaces.parameters.check_node_arguments`, exit code 2) and the offline tools
on the files they read (:func:`refuse_unknown`, from
:func:`~pprobot_model.experiment.load_experiment`), so the graph and ``pprobot experiment``
refuse the same names with the same message, one line per problem::

    config/rig.yaml: section /**: unknown parameter 'geometry.lnk_length_m' (no node of the graph declares it); nearest: geometry.link_length_m

The rules, per section of a file (the section's key reaches nodes by rcl's rule,
:func:`~pprobot_model.params.node_key_matches`, in the namespace ``/pprobot``):

- a name must be declared by at least one node the section reaches: in ``/**`` by any node of
  the graph, in ``/**/controller`` by the controller itself (a reference parameter there is
  refused, naming the node that does declare it);
- a section that reaches no node of the graph is refused, naming the nearest node keys (a
  typo in the key ignores the whole section; the parameters of nodes outside the graph belong
  in files of their own);
- the parameters rclpy declares on every node (``use_sim_time``,
  ``start_type_description_service``, ``qos_overrides.*``) are accepted everywhere.

``-p name:=value`` arguments are checked like a ``/**`` section (``run_graph.sh`` gives the same
arguments to every node).  The nodes of the registry are those of the graph (plant, tracker,
controller, reference, robot_markers; recorder and player declare nothing) plus the offline
``experiment`` (its section sits in the experiment files the nodes are given too).  A node's
list is all there is: the node declares exactly :func:`node_params` (a test checks it), so a
spec added to the list is declared by the node and legal in the files at once.  The node-only
specs that no ROS-free configuration reads (loop, diagnostics, executor) are defined here.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Sequence

from .params import ParameterError, ParamSpec, iter_sections, node_key_matches, read_params_tree

__all__ = ['NAMESPACE', 'MARKERS_NODE', 'RECORDER_NODE', 'PLAYER_NODE', 'TRACKER_EXECUTORS',
           'ROS_BUILTIN_NAMES', 'LOOP_PRIORITY_PARAMS', 'CONTROLLER_NODE_OWN', 'REFERENCE_NODE_OWN', 'TRACKER_NODE_OWN',
           'MARKERS_NODE_OWN', 'graph_nodes', 'controller_rig_rest', 'node_params', 'declared_names', 'is_builtin',
           'section_nodes', 'Problem', 'UnknownParameterError', 'check_section',
           'check_params_files', 'refuse_unknown', 'RosArguments', 'ros_arguments',
           'check_ros_args']

NAMESPACE = '/pprobot'
"""Namespace of every node of the graph (``pprobot_interfaces.contract.NAMESPACE``)."""
MARKERS_NODE = 'robot_markers'
RECORDER_NODE = 'recorder'
PLAYER_NODE = 'player'
TRACKER_EXECUTORS = ('events', 'single_threaded')
"""Values of the tracker node's ``executor`` parameter."""

ROS_BUILTIN_NAMES = ('use_sim_time', 'start_type_description_service')
"""Parameters rclpy declares on every node (plus ``qos_overrides.*``): legal in every section."""
_ROS_BUILTIN_PREFIXES = ('qos_overrides.',)

_P = ParamSpec
_DIAGNOSTICS = _P('diagnostics_period_s', 'float', '/diagnostics publication period [s]',
                  0.0, 3600.0, True)
LOOP_PRIORITY_PARAMS: tuple[ParamSpec, ...] = (
    _P('realtime_priority', 'int',
       'SCHED_FIFO priority of the loop thread, 0 = normal scheduling (needs CAP_SYS_NICE) [-]',
       0, 99),
    _P('middleware_priority', 'int',
       'SCHED_FIFO priority of the node\'s Fast DDS threads (dds.*) while the loop runs at '
       'realtime_priority, at most realtime_priority, 0 = normal scheduling [-]', 0, 99),
    _P('cpu_affinity', 'int',
       'the CPU every thread of the node runs on while its loop runs in real time (plant and '
       'controller on different ones: their SCHED_FIFO loops never share a core), -1 = any [-]',
       -1, 1023),
)
"""The scheduling of a 2 kHz loop node (plant, controller): its loop thread and its middleware
threads, and the CPU they run on."""


def check_loop_priorities(realtime_priority: int, middleware_priority: int) -> None:
    """Raise :class:`ParameterError` (naming ``middleware_priority``) when the middleware threads
    would run above their SCHED_FIFO loop: they would then preempt it at every sample.  At the
    loop's priority or under it they run only while the loop waits, which is what they are for
    (a loop at 0 leaves them at normal scheduling whatever the value)."""
    if 0 < realtime_priority < middleware_priority:
        raise ParameterError(
            'middleware_priority', f'{middleware_priority} is above realtime_priority '
            f'{realtime_priority}: the Fast DDS threads would preempt their loop; use at most '
            f'{realtime_priority} (0 = normal scheduling)')


CONTROLLER_NODE_OWN: tuple[ParamSpec, ...] = (
    _DIAGNOSTICS,
    _P('reject_warn_throttle_s', 'float',
       'smallest interval between two warnings about rejected messages of one reason [s]',
       0.0, 3600.0),
    _P('busy_wait_s', 'float',
       'last part of the wait for each tick deadline spent spinning instead of sleeping [s]',
       0.0, 0.0004),
    *LOOP_PRIORITY_PARAMS,
    _P('check_gains_at_start', 'bool',
       'evaluate and log Proposition 2 (eq. 47-48) before the loop starts (a workspace scan) [-]'),
    _P('lockstep', 'bool',
       'lockstep simulated time: compute each tick when its inputs have arrived, paced by '
       'the plant, instead of on wall-clock deadlines [-]'),
)
"""The controller node's own parameters (after the law's, the mode machine's and the timing)."""

REFERENCE_NODE_OWN: tuple[ParamSpec, ...] = (
    _DIAGNOSTICS,
    _P('lockstep', 'bool',
       'lockstep simulated time: publish each set-point one segment ahead, stamped with '
       'the simulated instant it takes effect (needs use_sim_time) [-]'),
    _P('start_on_first_command', 'bool',
       'true: the time origin is the first motor_torques received (the closed loop\'s '
       'start); false: the node\'s start [-]'),
)
"""The reference node's own parameters (after the reference's)."""

TRACKER_NODE_OWN: tuple[ParamSpec, ...] = (
    _DIAGNOSTICS,
    _P('warn_throttle_s', 'float',
       'smallest interval between two warnings of the same kind [s]', 0.0, 3600.0),
    _P('executor', 'str',
       'executor spinning the node: events (rclpy.experimental.EventsExecutor) or '
       'single_threaded (SingleThreadedExecutor) [-]', choices=TRACKER_EXECUTORS),
    _P('lockstep', 'bool',
       'lockstep simulated time: answer every frame, a lost one with NaN [-]'),
)
"""The tracker node's own parameters (after the tracker's)."""

MARKERS_NODE_OWN: tuple[ParamSpec, ...] = (
    _P('publish_rate_hz', 'float', 'MarkerArray publication rate [Hz]', 0.0, 200.0, True),
    _P('camera_height_m', 'float',
       'height of the drawn camera above the robot plane (drawing only) [m]', 0.0, 10.0, True),
    _P('joint_source', 'str', 'joint states drawn: absolute (theta, alpha at 66.7 Hz) or '
       'incremental (theta at 2 kHz, alpha from eq. 10) [-]',
       choices=('absolute', 'incremental')),
    _DIAGNOSTICS,
)
"""The robot_markers node's own parameters (after the rig's)."""


@lru_cache(maxsize=1)
def _registry() -> dict[str, tuple[ParamSpec, ...]]:
    # imported here: the modules below import this one (and the tracker's specs are in the
    # vision package, which depends on the model)
    from pprobot_vision.tracker_params import TRACKER_PARAMS

    from .control_law import CONTROLLER_NODE
    from .controller_core import CONFIG_PARAMS
    from .experiment import EXPERIMENT_NODE, EXPERIMENT_PARAMS, TRACKER_NODE
    from .reference import REFERENCE_NODE, REFERENCE_PARAMS
    from .rig import RIG_NODE, RIG_PARAMS
    from .plant_config import PLANT_PARAMS

    nodes = {
        RIG_NODE: RIG_PARAMS + PLANT_PARAMS,
        TRACKER_NODE: TRACKER_PARAMS + TRACKER_NODE_OWN,
        CONTROLLER_NODE: CONFIG_PARAMS + CONTROLLER_NODE_OWN + controller_rig_rest(),
        REFERENCE_NODE: REFERENCE_PARAMS + REFERENCE_NODE_OWN,
        MARKERS_NODE: RIG_PARAMS + MARKERS_NODE_OWN,
        RECORDER_NODE: (),
        PLAYER_NODE: (),
        EXPERIMENT_NODE: EXPERIMENT_PARAMS,
    }
    for node, specs in nodes.items():
        names = [s.name for s in specs]
        if len(names) != len(set(names)):
            raise AssertionError(f'{node} declares {sorted(n for n in names if names.count(n) > 1)} twice')
    return nodes


def graph_nodes() -> tuple[str, ...]:
    """Names of the nodes of the registry (in ``/pprobot``), the offline ``experiment`` last."""
    return tuple(_registry())


def controller_rig_rest() -> tuple[ParamSpec, ...]:
    """The rig's specs the controller declares but its law does not use (masses, friction ...):
    read-only on the node, its belief of the rest of the rig for Proposition 2."""
    from .controller_core import CONFIG_PARAMS
    from .rig import RIG_PARAMS
    used = {s.name for s in CONFIG_PARAMS}
    return tuple(s for s in RIG_PARAMS if s.name not in used)


def node_params(node: str) -> tuple[ParamSpec, ...]:
    """Every spec ``node`` declares, in declaration order; KeyError for a node not in the graph."""
    return _registry()[node]


@lru_cache(maxsize=None)
def declared_names(node: str | None = None) -> frozenset[str]:
    """Names ``node`` declares; with no node, the names any node of the graph declares."""
    if node is None:
        return frozenset(s.name for specs in _registry().values() for s in specs)
    return frozenset(s.name for s in node_params(node))


def is_builtin(name: str) -> bool:
    """True for a parameter rclpy declares on every node (``use_sim_time``, ``qos_overrides.*`` ...)."""
    return name in ROS_BUILTIN_NAMES or name.startswith(_ROS_BUILTIN_PREFIXES)


def section_nodes(key: str, namespace: str = NAMESPACE) -> tuple[str, ...]:
    """The nodes of the graph a section key reaches (rcl's rule, in ``namespace``)."""
    ns = namespace.rstrip('/')
    return tuple(n for n in graph_nodes() if node_key_matches(key, f'{ns}/{n}'))


@dataclass(frozen=True)
class Problem:
    """One refused entry of a parameter file: where (file, section), which name, why."""

    file: str
    section: str
    name: str | None
    text: str

    def __str__(self) -> str:
        where = f'{self.file}: section {self.section}' if self.file else self.section
        return f'{where}: {self.text}'


class UnknownParameterError(ParameterError):
    """Parameter files hold names no node of the graph would declare.

    ``problems`` lists every one (:class:`Problem`); the message has one line per problem,
    ``<file>: section <key>: unknown parameter '<name>' (...); nearest: <names>``.  ``name`` is
    the first unknown name (or section key).
    """

    def __init__(self, problems: Sequence[Problem]):
        self.problems = tuple(problems)
        first = self.problems[0]
        ValueError.__init__(self, '\n'.join(str(p) for p in self.problems))
        self.name = first.name or first.section


def _nearest(word: str, candidates: Iterable[str]) -> list[str]:
    """The candidates closest to ``word`` (difflib), best first: those within 0.1 of the best
    ratio, at most three; the names of the same group when none is close."""
    candidates = sorted(set(candidates))
    close = difflib.get_close_matches(word, candidates, n=3, cutoff=0.6)
    if close:
        ratio = lambda c: difflib.SequenceMatcher(None, word, c).ratio()  # noqa: E731
        best = ratio(close[0])
        return [c for c in close if ratio(c) >= best - 0.1]
    if '.' in word:                 # same group, e.g. gains.* for gains.proportional
        group = word.split('.', 1)[0] + '.'
        return [c for c in candidates if c.startswith(group)][:3]
    return []


def _nearest_text(close: Sequence[str]) -> str:
    return f'; nearest: {", ".join(close)}' if close else '; no declared name is close'


def _node_list(nodes: Sequence[str]) -> str:
    text = ', '.join(f'the {n}' for n in nodes)
    return ' or '.join(text.rsplit(', ', 1)) if len(nodes) > 1 else text


def check_section(key: str, names: Iterable[str], file: str = '',
                  namespace: str = NAMESPACE, section: str | None = None) -> list[Problem]:
    """Problems of one section: ``names`` (flat, dotted) under the node key ``key``.

    ``section`` is how the key is written in messages (default: ``key``).
    """
    section = key if section is None else section
    names = list(names)
    targets = section_nodes(key, namespace)
    if not targets:
        ns = namespace.rstrip('/')
        keys = [f'/**/{n}' for n in graph_nodes()] + [f'{ns}/{n}' for n in graph_nodes()] + ['/**']
        hint = ''
        if not str(key).startswith('/'):
            hint = f'; a key without a leading slash is absolute: {key} is /{key}, outside {ns}'
        return [Problem(file, section, str(key),
                        f'reaches no node of the graph (nodes in {ns}: {", ".join(graph_nodes())}'
                        f'{hint}){_nearest_text(_nearest(str(key), keys))}')]
    everyone = set(targets) >= set(graph_nodes()) - {RECORDER_NODE, PLAYER_NODE}
    known = frozenset().union(*(declared_names(n) for n in targets))
    problems = []
    for name in names:
        if name in known or is_builtin(name):
            continue
        if everyone:
            why = 'no node of the graph declares it'
        else:
            why = f'not declared by {_node_list(targets)}'
            elsewhere = [n for n in graph_nodes() if n not in targets and name in declared_names(n)]
            if elsewhere:
                why += f'; declared by {_node_list(elsewhere)}'
        problems.append(Problem(file, section, name, f'unknown parameter {name!r} ({why})'
                                f'{_nearest_text(_nearest(name, known))}'))
    return problems


def check_params_files(paths: Iterable[str | Path], namespace: str = NAMESPACE) -> list[Problem]:
    """Every problem of the given parameter files, in file and section order.

    Raises ParameterError naming the file for a file that cannot be read or parsed.  A file's
    result is kept while its size and modification time stay the same (``Rig.default()`` checks
    the packaged rig.yaml at every call).
    """
    problems: list[Problem] = []
    for path in paths:
        try:
            st = Path(path).stat()
        except OSError:
            read_params_tree(path)      # raises the ParameterError naming the file
            raise
        problems += _check_file(str(path), namespace, (st.st_mtime_ns, st.st_size))
    return problems


@lru_cache(maxsize=256)
def _check_file(path: str, namespace: str, stamp) -> tuple[Problem, ...]:
    problems: list[Problem] = []
    for key, params in iter_sections(read_params_tree(path), path):
        problems += check_section(key, params, path, namespace)
    return tuple(problems)


def refuse_unknown(paths: Iterable[str | Path], namespace: str = NAMESPACE) -> None:
    """Raise :class:`UnknownParameterError` if the files hold a name no node would read."""
    problems = check_params_files(paths, namespace)
    if problems:
        raise UnknownParameterError(problems)


# --- the node's command line ------------------------------------------------------------------
_FLAGS_WITH_VALUE = frozenset(('-r', '--remap', '-e', '--enclave', '--log-level',
                               '--log-config-file', '--log-file-name'))


@dataclass(frozen=True)
class RosArguments:
    """What :func:`ros_arguments` found in a command line's ``--ros-args`` blocks."""

    params_files: tuple[str, ...] = ()
    params: tuple[tuple[str, str], ...] = ()
    """``(node key, name)`` of every ``-p [node:]name:=value`` (node key ``/**`` without one)."""
    namespace: str = NAMESPACE
    """``-r __ns:=...`` if given, else ``/pprobot``."""


def ros_arguments(argv: Sequence[str]) -> RosArguments:
    """The ``--params-file``, ``-p`` and ``__ns`` remap arguments of a node's command line.

    Reads every ``--ros-args ... [--]`` block as rcl does; other arguments are ignored (rcl
    itself reports malformed ones when the node starts).
    """
    files, params, namespace = [], [], NAMESPACE
    ros = False
    args = [str(a) for a in argv]
    i = 0
    while i < len(args):
        a = args[i]
        if a == '--ros-args':
            ros = True
        elif a == '--':
            ros = False
        elif ros and i + 1 < len(args):
            value = args[i + 1]
            if a == '--params-file':
                files.append(value)
                i += 1
            elif a in ('-p', '--param'):
                rule = value.split(':=', 1)[0]
                node, _, name = rule.rpartition(':')
                params.append((node or '/**', name))
                i += 1
            elif a in _FLAGS_WITH_VALUE:
                if a in ('-r', '--remap') and value.startswith('__ns:='):
                    namespace = value.split(':=', 1)[1] or NAMESPACE
                i += 1
        i += 1
    return RosArguments(tuple(files), tuple(params), namespace)


def check_ros_args(argv: Sequence[str]) -> list[Problem]:
    """Problems of a node's command line: its ``--params-file`` files, then its ``-p`` names.

    A file that cannot be read or parsed is skipped: rcl refuses it when the node starts, with
    its own message.
    """
    found = ros_arguments(argv)
    problems: list[Problem] = []
    for path in found.params_files:
        try:
            problems += check_params_files([path], found.namespace)
        except ParameterError:
            continue
    by_key: dict[str, list[str]] = {}
    for key, name in found.params:
        by_key.setdefault(key, []).append(name)
    for key, names in by_key.items():
        problems += check_section(key, names, '', found.namespace,
                                  section='--ros-args -p' if key == '/**' else f'--ros-args -p {key}:')
    return problems

