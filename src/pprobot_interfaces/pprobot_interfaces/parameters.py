"""Declaring, reading and guarding node parameters from :class:`pprobot_model.params.ParamSpec`.

One mechanism for every node: the specs (name, kind, unit, range) come from the ROS-free core;
:func:`declare_and_read` declares each one with a descriptor (description with unit, range in
``additional_constraints``), reads the values given by the parameter files and validates them,
raising :class:`~pprobot_model.params.ParameterError` (whose message starts with the parameter's
name) so the node's ``main`` can print it and exit non-zero.  :class:`ParameterGuard` validates
runtime changes the same way and hands the node a freshly built configuration, or refuses the
change with the reason.  :func:`check_node_arguments`, the first call of every node's ``main``,
refuses a parameter file holding a name no node of the graph declares (the graph-wide registry,
:mod:`pprobot_model.registry`): ROS would silently ignore it.
"""
from __future__ import annotations

import sys
from typing import Any, Callable, Iterable, Mapping, Sequence

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node

from pprobot_model.params import ParameterError, ParamSpec
from pprobot_model.registry import check_ros_args

__all__ = ['declare_and_read', 'ParameterGuard', 'descriptor_of', 'check_node_arguments']

_TYPES = {
    'float': ParameterType.PARAMETER_DOUBLE,
    'int': ParameterType.PARAMETER_INTEGER,
    'bool': ParameterType.PARAMETER_BOOL,
    'str': ParameterType.PARAMETER_STRING,
    'float[]': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'int[]': ParameterType.PARAMETER_INTEGER_ARRAY,
}


def descriptor_of(spec: ParamSpec, read_only: bool = False) -> ParameterDescriptor:
    """ParameterDescriptor of a spec: description with unit, range and length as constraints."""
    constraints = []
    if spec.low is not None or spec.high is not None:
        constraints.append(f'each value in {spec.range_text()}')
    if spec.length is not None:
        constraints.append(f'exactly {spec.length} values')
    if spec.choices is not None:
        constraints.append(f'one of {list(spec.choices)}')
    # dynamic typing: an integer written where a float is expected (1 for 1.0) is accepted and
    # converted by the spec; everything else is checked by ParamSpec.validate with a clear message
    return ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind], description=spec.description,
                               additional_constraints='; '.join(constraints), read_only=read_only,
                               dynamic_typing=True)


def check_node_arguments(node_name: str, args: Sequence[str] | None = None) -> int:
    """Check a node's ``--params-file`` and ``-p`` arguments against the graph-wide registry.

    ``args`` is what the node's ``main`` gives ``rclpy.init`` (``sys.argv`` when None).  Returns
    0 when every name is declared by a node the section reaches
    (:func:`pprobot_model.registry.check_ros_args`); otherwise prints one line per problem,
    ``<node_name>: <file>: section <key>: unknown parameter '<name>' (...); nearest: <names>``,
    on stderr and returns 2, the exit code of a bad parameter.  Call it first in ``main``,
    before ``rclpy.init`` (a file that does not parse is left to rcl's own message).
    """
    problems = check_ros_args(sys.argv if args is None else args)
    for problem in problems:
        print(f'{node_name}: {problem}', file=sys.stderr)
    return 2 if problems else 0


def _value(param) -> Any:
    value = param.value
    if hasattr(value, 'tolist'):
        value = value.tolist()
    return value


def declare_and_read(node: Node, specs: Iterable[ParamSpec],
                     defaults: Mapping[str, Any] | None = None,
                     read_only: Iterable[str] = ()) -> dict[str, Any]:
    """Declare every spec on ``node`` and return the validated ``{name: value}``.

    ``defaults`` gives values for parameters a file may omit; a parameter with neither a default
    nor a value in the files is an error.  Raises ParameterError naming the first bad parameter.
    """
    defaults = dict(defaults or {})
    read_only = set(read_only)
    out = {}
    for spec in specs:
        desc = descriptor_of(spec, read_only=spec.name in read_only)
        param = node.declare_parameter(spec.name, defaults.get(spec.name), desc)
        value = _value(param)
        if value is None:
            raise ParameterError(spec.name, 'missing: no value in the parameter files and no default')
        out[spec.name] = spec.validate(value)
    return out


class ParameterGuard:
    """Validates runtime parameter changes and rebuilds the node's configuration atomically.

    Parameters
    ----------
    node : Node
    specs : iterable of ParamSpec
        The node's declared parameters.
    values : dict
        The current validated values (from :func:`declare_and_read`).
    build : callable(dict) -> object
        Builds the node's configuration from a full set of values; raises ValueError (or
        ParameterError) to refuse.  Called once per accepted change.
    apply : callable(object) -> None
        Receives the new configuration (the node stores it; the loop picks it up between ticks).
    """

    def __init__(self, node: Node, specs: Iterable[ParamSpec], values: Mapping[str, Any],
                 build: Callable[[dict], Any], apply: Callable[[Any], None]):
        self._specs = {s.name: s for s in specs}
        self._values = dict(values)
        self._build = build
        self._apply = apply
        self.refused = 0
        node.add_on_set_parameters_callback(self._on_set)

    @property
    def values(self) -> dict[str, Any]:
        return dict(self._values)

    def _on_set(self, params) -> SetParametersResult:
        candidate = dict(self._values)
        try:
            for p in params:
                spec = self._specs.get(p.name)
                if spec is None:
                    raise ParameterError(p.name, 'not a parameter of this node')
                candidate[p.name] = spec.validate(_value(p))
            config = self._build(candidate)
        except (ParameterError, ValueError) as exc:
            self.refused += 1
            return SetParametersResult(successful=False, reason=str(exc))
        self._values = candidate
        self._apply(config)
        return SetParametersResult(successful=True)
