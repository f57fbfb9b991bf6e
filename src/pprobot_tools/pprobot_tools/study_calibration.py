"""``pprobot study calibration``: what a wrong belief of the rig costs each law.

The paper claims the visual PID (eq. 44) needs no camera calibration and no forward kinematics,
where a joint-level PID needs a calibrated model.  For each law (``visual_pid``, ``joint_pid``)
the study gives the controller a belief that differs from the rig (the truth, unchanged) in one
of :data:`KINDS`, through the controller's own section (``controller:`` overrides, as
``pprobot sweep --set`` does), and runs, in the ensemble engine:

- the paper's experiment (``config/experiments/paper.yaml``, 16 px square waves): its
  ``steady_state_error_px`` (the worst scored segment's mean error over its last 0.5 s);
- a constant set-point (``config/experiments/constant.yaml``) held until settled: its mean error
  over the last 0.5 s is ``final_error_px``, and the internal torque then (the part of the
  mean joint torque over the last 0.5 s along the null space of the true ``S^T``, which moves
  nothing: :func:`pprobot_model.joint_law.internal_torque_nm`).

``peak_torque_nm`` is the larger of the two runs' peaks and ``stable`` true when neither was
flagged (mechanical stop, near-singular S, image error above 200 px).  The values of
``error_value``: metres for the link length, the base joint and the camera offset, a relative
error for the camera scale (belief = truth x (1 + e)) and radians for the camera rotation.

Writes ``DIR/calibration.csv`` (columns :data:`COLUMNS`), ``DIR/calibration.png`` (errors
against the calibration error, one panel per kind, both laws; internal torques below) and
``DIR/summary.json`` (internal torques, where beta breaks the visual PID, wall time).
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pprobot_model.experiment import ExperimentSetup, load_experiment
from pprobot_model.joint_law import LAWS, internal_torque_nm

from .figures import preload, subplots
from .overrides import apply_overrides, overrides_from_text, parse_name
from .sweep import SweepPlan, run_sweep

__all__ = ['Kind', 'KINDS', 'COLUMNS', 'error_grid', 'believe', 'add_arguments', 'cmd_study_calibration']

COLUMNS = ('law', 'error_kind', 'error_value', 'steady_state_error_px', 'final_error_px', 'peak_torque_nm',
           'stable')
"""Columns of calibration.csv."""


@dataclass(frozen=True)
class Kind:
    """One kind of calibration error: the controller parameter it changes and how."""

    name: str
    parameter: str            # controller:NAME or controller:NAME[i]
    relative: bool            # belief = truth x (1 + e) instead of truth + e
    unit: str                 # of error_value
    axis_scale: float         # error_value x axis_scale on the figure's axis
    axis_label: str


KINDS = (
    Kind('proximal_length', 'controller:belief.proximal_length_offset_m[0]', False, 'm', 1e3,
         'believed a_1 - true a_1 [mm]'),
    Kind('base_position', 'controller:belief.base_offset_m[0]', False, 'm', 1e3,
         'believed A_1 - true A_1, along x [mm]'),
    Kind('camera_scale', 'controller:camera.scale_px_per_m', True, '-', 1e2,
         'believed eta*h / true eta*h - 1 [%]'),
    Kind('camera_offset', 'controller:camera.optical_axis_m[0]', False, 'm', 1e3,
         'believed O - true O, along x [mm]'),
    Kind('camera_rotation', 'controller:camera.rotation_rad', False, 'rad', 180.0 / math.pi,
         'believed beta - true beta [deg]'),
)
"""The five kinds: one proximal link, one base joint, the camera's scale, offset and rotation."""


def error_grid(quick: bool) -> dict[str, tuple[float, ...]]:
    """Calibration errors per kind, in the kind's unit (0 included: the exact belief).

    Millimetres, a few per cent, a few degrees: what a lab plausibly gets wrong; the rotation
    goes on until the visual PID loses the square waves (between 0.8 and 0.9 rad on the
    paper's rig).
    """
    if quick:
        mm = (0.0, 0.003)
        return {'proximal_length': mm, 'base_position': mm, 'camera_scale': (0.0, 0.05),
                'camera_offset': mm, 'camera_rotation': (0.0, 0.05, 0.95)}
    mm = (-0.005, -0.003, -0.002, -0.001, 0.0, 0.001, 0.002, 0.003, 0.005)
    return {'proximal_length': mm, 'base_position': mm,
            'camera_scale': (-0.1, -0.05, -0.03, -0.01, 0.0, 0.01, 0.03, 0.05, 0.1),
            'camera_offset': mm,
            'camera_rotation': (-0.1, -0.05, -0.02, 0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8,
                                0.85, 0.9, 1.0, 1.2)}


def believe(setup: ExperimentSetup, law: str, kind: Kind, error: float) -> ExperimentSetup:
    """``setup`` whose controller runs ``law`` with a belief wrong by ``error`` in ``kind``
    (the truth, ``setup.rig``, unchanged)."""
    p = parse_name(kind.parameter)
    current = setup.controller.to_params()[p.name]
    truth = current if p.index is None else current[p.index]
    value = truth * (1.0 + error) if kind.relative else truth + error
    s = apply_overrides(setup, overrides_from_text([f'controller:law={law}']))
    return apply_overrides(s, [(p, value)])


def add_arguments(ap, config_dir: Path) -> None:
    ap.add_argument('--paper', default=str(config_dir / 'experiments' / 'paper.yaml'),
                    help='experiment with the square waves (steady_state_error_px)')
    ap.add_argument('--constant', default=str(config_dir / 'experiments' / 'constant.yaml'),
                    help='experiment with a constant set-point held until settled (final_error_px)')
    ap.add_argument('--config-dir', default=None)
    ap.add_argument('--set', action='append', default=[], metavar='NODE:NAME=VALUE',
                    help='override a parameter of both experiments, as pprobot sweep --set')
    ap.add_argument('--out', required=True, help='output folder')
    ap.add_argument('--quick', action='store_true',
                    help='2-3 values per kind, 7.5 s square waves, 8 s constant hold (for CI)')
    ap.add_argument('--workers', type=int, default=os.cpu_count() or 1)


def _plan(base: ExperimentSetup, grid: dict, duration_s: float):
    """Unique runs (the exact belief once per law) and, per (law, kind, error), its run index."""
    setups, keys, index = [], {}, {}
    for law in LAWS:
        for kind in KINDS:
            for e in grid[kind.name]:
                key = (law, 'exact') if e == 0.0 else (law, kind.name, e)
                if key not in keys:
                    keys[key] = len(setups)
                    setups.append(believe(base, law, kind, e).replace(duration_s=duration_s))
                index[(law, kind.name, e)] = keys[key]
    return SweepPlan(tuple(setups), tuple({} for _ in setups), (), duration_s), index


def cmd_study_calibration(a) -> int:
    t0 = time.perf_counter()
    sets = overrides_from_text(a.set)
    paper = apply_overrides(load_experiment(a.paper, a.config_dir), sets)
    constant = apply_overrides(load_experiment(a.constant, a.config_dir), sets)
    grid = error_grid(a.quick)
    d_paper = 7.5 if a.quick else paper.duration_s
    d_constant = 8.0 if a.quick else constant.duration_s
    if not d_paper > paper.warmup_s + 1.25:
        raise ValueError(f'the paper experiment must last longer than its warm-up + one segment, got {d_paper:g} s')
    plan_p, idx_p = _plan(paper, grid, d_paper)
    plan_c, idx_c = _plan(constant, grid, d_constant)
    rows_p, engine = run_sweep(plan_p, workers=a.workers, while_waiting=preload)
    rows_c, _ = run_sweep(plan_c, workers=a.workers)
    rows, internal = [], []
    for law in LAWS:
        for kind in KINDS:
            for e in grid[kind.name]:
                rp, rc = rows_p[idx_p[(law, kind.name, e)]], rows_c[idx_c[(law, kind.name, e)]]
                peaks = [r['peak_torque_nm'] for r in (rp, rc) if r.get('peak_torque_nm') is not None]
                rows.append({'law': law, 'error_kind': kind.name, 'error_value': e,
                             'steady_state_error_px': rp['steady_state_error_px'] if rp['stable'] else None,
                             'final_error_px': rc['steady_state_error_px'] if rc['stable'] else None,
                             'peak_torque_nm': max(peaks) if peaks else None,
                             'stable': bool(rp['stable'] and rc['stable'])})
                tint = (internal_torque_nm(constant.rig, rc['final_X_m'], rc['tail_tau_nm'])
                        if rc['tail_tau_nm'] is not None else None)
                internal.append({'law': law, 'error_kind': kind.name, 'error_value': e,
                                 'internal_torque_nm': tint,
                                 'tail_torque_nm': rc['tail_tau_nm']})
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / 'calibration.csv', 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow(['' if r[c] is None else r[c] for c in COLUMNS])
    _plot(out / 'calibration.png', rows, internal, grid)
    breaks = [r['error_value'] for r in rows if r['law'] == 'visual_pid' and r['error_kind'] == 'camera_rotation'
              and not r['stable']]
    kept = [r['error_value'] for r in rows if r['law'] == 'visual_pid' and r['error_kind'] == 'camera_rotation'
            and r['stable']]
    summary = {'runs': len(plan_p.setups) + len(plan_c.setups), 'quick': bool(a.quick),
               'paper_duration_s': d_paper, 'constant_duration_s': d_constant,
               'wall_s': time.perf_counter() - t0, **engine,
               'load_average': list(os.getloadavg()),
               'visual_pid_rotation_stable_up_to_rad': max(kept) if kept else None,
               'visual_pid_rotation_unstable_from_rad': min((b for b in breaks if b > 0), default=None),
               'internal_torque': internal}
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'study calibration: {summary["runs"]} runs in {summary["wall_s"]:.0f} s')
    for law in LAWS:
        for kind in KINDS:
            sel = [r for r in rows if r['law'] == law and r['error_kind'] == kind.name]
            worst = max(sel, key=lambda r: abs(r['error_value']))
            print(f'  {law:10s} {kind.name:16s} at {worst["error_value"]:+g} {kind.unit}: '
                  f'steady-state {_fmt(worst["steady_state_error_px"])} px, final {_fmt(worst["final_error_px"])} px, '
                  f'peak {_fmt(worst["peak_torque_nm"])} N m, stable {worst["stable"]}')
    for p in ('calibration.csv', 'calibration.png', 'summary.json'):
        print(f'  {out / p}')
    return 0


def _fmt(v) -> str:
    return 'n/a' if v is None else f'{v:.3g}'


def _plot(path: Path, rows, internal, grid) -> None:
    fig, axes = subplots(2, len(KINDS), figsize=(4.0 * len(KINDS), 7.5), sharey='row')
    styles = {'visual_pid': ('C0', 'o'), 'joint_pid': ('C3', 's')}
    for j, kind in enumerate(KINDS):
        ax, axi = axes[0, j], axes[1, j]
        for law in LAWS:
            color, marker = styles[law]
            sel = [r for r in rows if r['law'] == law and r['error_kind'] == kind.name]
            x = np.array([r['error_value'] * kind.axis_scale for r in sel])
            for key, ls, what in (('steady_state_error_px', '-', 'square waves'),
                                  ('final_error_px', '--', 'constant, settled')):
                y = np.array([np.nan if r[key] is None else r[key] for r in sel], dtype=float)
                ax.plot(x, np.maximum(y, 1e-3), ls, color=color, marker=marker, ms=4, label=f'{law}: {what}')
            bad = [xv for xv, r in zip(x, sel) if not r['stable']]
            if bad:
                ax.plot(bad, [30.0] * len(bad), 'x', color=color, ms=9, mew=2, label=f'{law}: unstable')
            ii = [r for r in internal if r['law'] == law and r['error_kind'] == kind.name]
            yi = np.array([np.nan if r['internal_torque_nm'] is None else r['internal_torque_nm'] for r in ii])
            axi.plot(x, yi, '-', color=color, marker=marker, ms=4, label=law)
        ax.set_yscale('log')
        ax.set_title(kind.name)
        ax.grid(alpha=0.3, which='both')
        axi.set_xlabel(kind.axis_label)
        axi.grid(alpha=0.3)
    axes[0, 0].set_ylabel('image error [px] (log)')
    axes[1, 0].set_ylabel('internal joint torque, settled [N m]')
    axes[0, 0].legend(fontsize=7, loc='upper left')
    axes[1, 0].legend(fontsize=7)
    fig.suptitle('Belief vs truth: image error of each law against the calibration error of its belief '
                 '(truth: the paper\'s rig)')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
