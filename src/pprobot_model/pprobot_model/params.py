"""Parameter schemas and ROS parameter-file loading, without ROS.

A parameter is described once by a :class:`ParamSpec` (name, kind, unit, range, description).
The same specs validate the values read by the offline tools and are turned into
``ParameterDescriptor`` objects by the nodes, so a bad value is refused with the same message
everywhere.  Values themselves live only in the YAML files under ``config/``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

__all__ = ['ParamSpec', 'ParameterError', 'validate_params', 'load_params_file',
           'merge_params_files', 'own_section_names', 'flatten', 'check_owned_groups',
           'node_key_matches', 'read_params_tree', 'iter_sections']


class ParameterError(ValueError):
    """A parameter value is missing, of the wrong kind or out of its range.

    The message starts with the parameter's full name, or with the file's path for a parameter
    file that cannot be read or holds names no node declares
    (:class:`pprobot_model.registry.UnknownParameterError`, one line per name).
    """

    def __init__(self, name: str, message: str):
        super().__init__(f'{name}: {message}')
        self.name = name


@dataclass(frozen=True)
class ParamSpec:
    """Description of one parameter.

    Parameters
    ----------
    name : str
        Dotted name, as in a ROS parameter file (``camera.scale_px_per_m``).
    kind : str
        ``'float'``, ``'int'``, ``'bool'``, ``'str'``, ``'float[]'`` or ``'int[]'``.
    description : str
        One line, ending with the unit in brackets, e.g. ``'link length [m]'``.
    low, high : float, optional
        Range of every element; ``low_open``/``high_open`` make the bound strict.
    length : int, optional
        Required length of an array parameter.
    choices : tuple, optional
        Allowed values (for ``str``, ``int`` or elements of ``int[]``).
    """

    name: str
    kind: str
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    length: int | None = None
    choices: tuple | None = None

    def range_text(self) -> str:
        lo = '(' if self.low_open else '['
        hi = ')' if self.high_open else ']'
        a = '-inf' if self.low is None else f'{self.low:g}'
        b = 'inf' if self.high is None else f'{self.high:g}'
        return f'{lo}{a}, {b}{hi}'

    def validate(self, value: Any) -> Any:
        """Return ``value`` converted to the spec's kind, or raise :class:`ParameterError`."""
        if hasattr(value, 'item') and getattr(value, 'shape', None) == ():
            value = value.item()          # numpy scalar -> Python scalar
        if self.kind.endswith('[]'):
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) and not hasattr(value, 'tolist'):
                raise ParameterError(self.name, f'expected a list, got {value!r}')
            items = list(value.tolist() if hasattr(value, 'tolist') else value)
            if self.length is not None and len(items) != self.length:
                raise ParameterError(self.name, f'expected {self.length} values, got {len(items)}')
            scalar = ParamSpec(self.name, self.kind[:-2], self.description, self.low, self.high,
                               self.low_open, self.high_open, None, self.choices)
            return tuple(scalar.validate(v) for v in items)
        if self.kind == 'bool':
            if not isinstance(value, bool):
                raise ParameterError(self.name, f'expected true or false, got {value!r}')
            return value
        if self.kind == 'str':
            if not isinstance(value, str):
                raise ParameterError(self.name, f'expected a string, got {value!r}')
            if self.choices is not None and value not in self.choices:
                raise ParameterError(self.name, f'{value!r} is not one of {list(self.choices)}')
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(self.name, f'expected a number, got {value!r}')
        if self.kind == 'int':
            if isinstance(value, float):
                if not value.is_integer():
                    raise ParameterError(self.name, f'expected an integer, got {value!r}')
                value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise ParameterError(self.name, f'must be finite, got {value!r}')
        if self.choices is not None and value not in self.choices:
            raise ParameterError(self.name, f'{value!r} is not one of {list(self.choices)}')
        bad_low = self.low is not None and (value <= self.low if self.low_open else value < self.low)
        bad_high = self.high is not None and (value >= self.high if self.high_open else value > self.high)
        if bad_low or bad_high:
            raise ParameterError(self.name, f'{value!r} is outside {self.range_text()} ({self.description})')
        return value


def validate_params(specs: Iterable[ParamSpec], values: Mapping[str, Any],
                    allow_unknown: bool = False) -> dict[str, Any]:
    """Validate a flat ``{name: value}`` mapping against ``specs``.

    Every spec must have a value; unknown names are refused unless ``allow_unknown``.
    Returns the converted values.
    """
    specs = list(specs)
    known = {s.name for s in specs}
    if not allow_unknown:
        for name in values:
            if name not in known:
                raise ParameterError(name, 'unknown parameter')
    out = {}
    for spec in specs:
        if spec.name not in values:
            raise ParameterError(spec.name, 'missing (no value in the parameter files)')
        out[spec.name] = spec.validate(values[spec.name])
    return out


def check_owned_groups(values: Mapping[str, Any], specs: Iterable[ParamSpec],
                       groups: Iterable[str]) -> None:
    """Refuse misspelt names: every name under one of ``groups`` (``'camera'`` owns
    ``camera.*``) must be one of ``specs``.

    For flat mappings given to a library call (``ControllerConfig.from_params``); parameter files
    are checked whole, section by section, by the graph-wide registry
    (:func:`pprobot_model.registry.refuse_unknown`).
    """
    import difflib

    known = {s.name for s in specs}
    prefixes = tuple(g + '.' for g in groups)
    for name in values:
        if name.startswith(prefixes) and name not in known:
            group = name.split('.', 1)[0]
            close = sorted(k for k in known if k.startswith(group + '.'))
            nearest = difflib.get_close_matches(name, close, n=1) or close
            raise ParameterError(name, f'unknown parameter; nearest: {", ".join(nearest)} '
                                       f'(the {group}.* parameters are {close})')


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Turn nested parameter dicts into dotted names, as ROS 2 does for parameter files."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def node_key_matches(key: str, fqn: str) -> bool:
    """rcl's rule for the node keys of a parameter file: does ``key`` reach the node ``fqn``?

    ``fqn`` is a fully qualified node name (``/pprobot/plant``).  The key's segments match the
    name's one by one; ``*`` matches one segment, ``**`` any number of them (none too), so
    ``/**`` reaches every node, ``/**/plant`` every node named ``plant`` and ``/pprobot/*``
    every node of ``/pprobot``.  A key without a leading slash is taken as absolute (``plant``
    means ``/plant``), as rcl does, so it does not reach ``/pprobot/plant``.
    """
    pattern = [p for p in str(key).strip('/').split('/') if p]
    name = [p for p in fqn.strip('/').split('/') if p]

    def match(i: int, j: int) -> bool:
        if i == len(pattern):
            return j == len(name)
        if pattern[i] == '**':
            return any(match(i + 1, k) for k in range(j, len(name) + 1))
        return j < len(name) and pattern[i] in ('*', name[j]) and match(i + 1, j + 1)

    return match(0, 0)


def _node_matches(pattern: str, node: str, namespace: str) -> bool:
    return node_key_matches(pattern, f'{namespace.rstrip("/")}/{node}')


def read_params_tree(path: str | Path) -> Mapping[str, Any]:
    """The YAML tree of a ROS 2 parameter file, or ParameterError naming the file."""
    import yaml  # local import: only the offline tools need it

    path = Path(path)
    try:
        # libyaml's parser where PyYAML has it (the same tree, ~10x faster than the Python one:
        # one experiment reads its files ~50 times, 0.26 s with the Python parser)
        tree = yaml.load(path.read_text(), Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(str(path), f'cannot read parameter file: {exc}') from exc
    if not isinstance(tree, Mapping):
        raise ParameterError(str(path), 'a parameter file maps node names to ros__parameters')
    return tree


def iter_sections(tree: Mapping[str, Any], path: str | Path = '',
                  prefix: str = '') -> Iterator[tuple[str, dict[str, Any]]]:
    """``(node key, flat parameters)`` of every section of a parameter file's tree, in file order.

    A section is a node key mapping to ``ros__parameters``; as rcl does, keys may nest
    (``pprobot: {controller: {ros__parameters: ...}}`` is the section ``pprobot/controller``).
    Raises ParameterError naming the file for a key that holds neither.
    """
    for key, section in tree.items():
        key = f'{prefix}/{key}' if prefix else str(key)
        if not isinstance(section, Mapping) or not section:
            raise ParameterError(f'{path}:{key}', 'section without ros__parameters')
        if 'ros__parameters' in section:
            params = section['ros__parameters'] or {}
            if not isinstance(params, Mapping):
                raise ParameterError(f'{path}:{key}', 'ros__parameters must map names to values')
            yield key, flatten(params)
        nested = {k: v for k, v in section.items() if k != 'ros__parameters'}
        if nested and not all(isinstance(v, Mapping) for v in nested.values()):
            raise ParameterError(f'{path}:{key}', 'section without ros__parameters')
        yield from iter_sections(nested, path, key)


def _read_sections(path: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """``[(node key, flat parameters)]`` of one parameter file, in file order (nested keys
    joined, as :func:`iter_sections` reads them)."""
    return list(iter_sections(read_params_tree(path), path))


def _merge_sections(files: Iterable[list[tuple[str, dict[str, Any]]]], node: str,
                    namespace: str) -> dict[str, Any]:
    # rcl's rule: the sections of every file are gathered per node key, the keys in the order
    # of their first appearance (a key seen again in a later file keeps its place, its values
    # updated), then the keys matching the node are applied in that order.  With config/rig.yaml
    # (whose key is /**) given first, a node's own section therefore ranks above any /** section,
    # whatever the file order; within one key later values win.
    keys: dict[str, dict[str, Any]] = {}
    for sections in files:
        for pattern, values in sections:
            keys.setdefault(pattern, {}).update(values)
    out: dict[str, Any] = {}
    for pattern, values in keys.items():
        if _node_matches(pattern, node, namespace):
            out.update(values)
    return out


def load_params_file(path: str | Path, node: str, namespace: str = '/pprobot') -> dict[str, Any]:
    """Flat parameters a ROS 2 parameter file gives to ``namespace/node``.

    Sections whose key matches the node (``/**``, ``/**/node``, ``node`` or the fully qualified
    name) are merged as rcl merges them: per key in the order of first appearance, later values
    of one key winning.
    """
    return _merge_sections([_read_sections(path)], node, namespace)


def merge_params_files(paths: Iterable[str | Path], node: str,
                       namespace: str = '/pprobot') -> dict[str, Any]:
    """Merge several parameter files for one node as repeated ``--params-file`` arguments do.

    rcl gathers the sections of all the files per node key (``/**``, ``/**/controller``, ...), in
    the order each key first appears, a later file updating the values of a key already seen;
    the matching keys then apply in that order.  So a later file wins for the names of one key,
    and a node's own section wins over a ``/**`` section that appeared first (config/rig.yaml's
    is first in every experiment) whatever file the ``/**`` values come from: the controller's
    ``/**/controller`` values (its belief) survive a ``/**`` overlay given last.
    """
    return _merge_sections([_read_sections(p) for p in paths], node, namespace)


def own_section_names(paths: Iterable[str | Path], node: str, namespace: str = '/pprobot') -> frozenset[str]:
    """Names the node's own sections set (keys matching it other than ``/**``): the values a
    later ``/**`` section does not override for it (see :func:`merge_params_files`)."""
    names: set[str] = set()
    for path in paths:
        for pattern, values in _read_sections(path):
            if pattern.strip() not in ('/**', '**') and _node_matches(pattern, node, namespace):
                names.update(values)
    return frozenset(names)
