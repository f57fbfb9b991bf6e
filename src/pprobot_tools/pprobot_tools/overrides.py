"""Parameter-file names on the command line: ``NODE:NAME=VALUE`` applied to an experiment.

``NODE`` is the node whose section of the parameter files holds ``NAME``:

- ``rig``: the ``/**`` section of ``config/rig.yaml``: the truth, the rig the plant simulates
  (``rig:camera.rotation_rad``).  As a ``/**`` section of an overlay file passed last would, it
  reaches every node, so the controller's belief of the same name (one of
  :data:`~pprobot_model.belief.BELIEF_RIG_NAMES`) follows it, unless the controller's own
  section sets that name (in the files or by a ``controller:`` override, in either order):
  rcl ranks a node's own section above ``/**``;
- ``controller``: ``/**/controller`` (``controller:gains.kp``); for a rig name the controller's
  belief only, the truth unchanged: ``controller:camera.rotation_rad=0.05`` is a calibration
  error of 0.05 rad, and so are the belief's per-leg corrections
  (``controller:belief.base_offset_m[0]=0.002``);
- ``reference``: ``/**/reference`` (``reference:amplitude_px``);
- ``experiment``: ``/**/experiment`` (``experiment:vision_noise_px``, ``experiment:seed``).

An array parameter takes one element with ``NAME[i]`` (``controller:gains.kp[1]``), or every
element at once with a scalar (``controller:gains.kp=0.3`` sets both).  Values are YAML
(``0.3``, ``[0.3, 0.2]``, ``tanh``).
"""
from __future__ import annotations

import dataclasses
import difflib
import re
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from pprobot_model.control_law import CONTROLLER_PARAMS, ControllerConfig
from pprobot_model.experiment import EXPERIMENT_PARAMS, ExperimentSetup
from pprobot_model.params import ParameterError, ParamSpec
from pprobot_model.reference import REFERENCE_PARAMS, ReferenceConfig
from pprobot_model.rig import RIG_PARAMS, Rig

__all__ = ['NODES', 'ParamName', 'parse_name', 'parse_assignment', 'parse_value', 'apply_overrides',
           'overrides_from_text', 'valid_names']

NODES: dict[str, tuple[ParamSpec, ...]] = {
    'rig': RIG_PARAMS, 'controller': CONTROLLER_PARAMS, 'reference': REFERENCE_PARAMS,
    'experiment': EXPERIMENT_PARAMS,
}
"""Node prefixes of ``NODE:NAME`` and the parameters each one owns."""

_NAME_RE = re.compile(r'^(?P<node>[a-z_]+):(?P<name>[A-Za-z0-9_.]+)(\[(?P<index>\d+)\])?$')


@dataclass(frozen=True)
class ParamName:
    """A validated ``NODE:NAME`` or ``NODE:NAME[i]``."""

    node: str
    name: str
    index: int | None
    spec: ParamSpec

    @property
    def label(self) -> str:
        """The name as written on the command line (and as a results.csv column)."""
        return f'{self.node}:{self.name}' + ('' if self.index is None else f'[{self.index}]')

    @property
    def is_int(self) -> bool:
        return self.spec.kind.startswith('int')


def valid_names() -> list[str]:
    """Every ``NODE:NAME`` accepted."""
    return [f'{node}:{s.name}' for node, specs in NODES.items() for s in specs]


def parse_name(text: str) -> ParamName:
    """``NODE:NAME[i]`` -> :class:`ParamName`; ParameterError naming the nearest valid names."""
    m = _NAME_RE.match(text.strip())
    if not m:
        raise ParameterError(text, f'expected NODE:NAME or NODE:NAME[i] with NODE one of {sorted(NODES)}')
    node, name, index = m['node'], m['name'], m['index']
    spec = next((s for s in NODES.get(node, ()) if s.name == name), None)
    if spec is None:
        close = difflib.get_close_matches(f'{node}:{name}', valid_names(), n=5, cutoff=0.5)
        hint = f'; nearest: {", ".join(close)}' if close else f'; NODE is one of {sorted(NODES)}'
        raise ParameterError(text, f'unknown parameter{hint}')
    if index is not None:
        if not spec.kind.endswith('[]'):
            raise ParameterError(text, f'{name} is not an array: no [index]')
        if spec.length is not None and int(index) >= spec.length:
            raise ParameterError(text, f'index {index} out of range: {name} has {spec.length} elements')
    return ParamName(node, name, None if index is None else int(index), spec)


def parse_value(text: str) -> Any:
    """A command-line value as YAML (numbers, lists, strings)."""
    import yaml
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'cannot read value {text!r}: {exc}') from None


def parse_assignment(text: str) -> tuple[ParamName, str]:
    """``NODE:NAME=REST`` -> (name, REST as text)."""
    if '=' not in text:
        raise ParameterError(text, 'expected NODE:NAME=VALUE')
    left, right = text.split('=', 1)
    return parse_name(left), right


def _element_value(p: ParamName, current: Any, value: Any) -> Any:
    """The whole parameter's new value when ``p`` (maybe one element) is set to ``value``."""
    if p.spec.kind.endswith('[]'):
        cur = list(current)
        if p.index is not None:
            cur[p.index] = value
            return cur
        if isinstance(value, (list, tuple)):
            return list(value)
        return [value] * len(cur)
    return value


def apply_overrides(setup: ExperimentSetup, overrides: Iterable[tuple[ParamName, Any]]) -> ExperimentSetup:
    """The setup with ``overrides`` applied, in order, as an overlay parameter file given last would.

    ``rig:`` sets the truth (and the belief of that name unless the controller's own section
    sets it), ``controller:`` the controller's configuration and belief only (module docstring).

    Every value is validated by its parameter's spec (ParameterError naming it).
    """
    overrides = list(overrides)
    if not overrides:
        return setup
    rig = dict(setup.rig.params)
    ctrl = setup.controller.to_params()
    own = set(setup.controller_section_names)
    ref = dataclasses.asdict(setup.reference)
    exp = {s.name: getattr(setup, s.name) for s in EXPERIMENT_PARAMS}
    ctrl_names = {s.name for s in CONTROLLER_PARAMS}
    for p, value in overrides:
        target = {'rig': rig, 'controller': ctrl, 'reference': ref, 'experiment': exp}[p.node]
        new = _element_value(p, target[p.name], value)
        p.spec.validate(new)
        target[p.name] = new
        if p.node == 'rig' and p.name in ctrl_names and p.name not in own:
            ctrl[p.name] = new                   # a /** entry reaches the controller too ...
        if p.node == 'controller':
            own.add(p.name)                      # ... unless its own section sets the name
    exp_v = {s.name: s.validate(exp[s.name]) for s in EXPERIMENT_PARAMS}
    return setup.replace(rig=Rig.from_params(rig), controller=ControllerConfig.from_params(ctrl),
                         reference=ReferenceConfig.from_params(ref), controller_section_names=frozenset(own),
                         **exp_v)


def overrides_from_text(assignments: Sequence[str]) -> list[tuple[ParamName, Any]]:
    """``--set`` arguments -> [(name, value)]."""
    out = []
    for a in assignments:
        p, v = parse_assignment(a)
        out.append((p, parse_value(v)))
    return out
