"""``pprobot study gains``: the simulated stable region of the paper's rig against Proposition 2.

Two maps, each with the rig's joint viscous friction and without it
(``friction.active_viscous_nms`` = 0, the rest of the rig unchanged):

- over (K_P, K_D), both diagonal elements equal, K_I the paper's; log-spaced grids;
- over K_I = s x the paper's K_I, K_P and K_D the paper's.

Every point is one run of the paper's experiment (square waves, seed of the file) in the
ensemble engine; ``stable`` is the ensemble's flag (no mechanical stop, no near-singular S, image
error below 200 px) and the accuracy is ``steady_state_error_px``.  Each point also gets
:func:`~pprobot_model.stability.check_gains` (eq. 47 and 48, with the workspace bounds computed
once): where both hold, Proposition 2 guarantees stability.

Writes ``DIR/gains.csv``, ``DIR/gains_kp_kd.png``, ``DIR/gains_ki.png`` and ``DIR/summary.json``.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from pprobot_model.experiment import load_experiment
from pprobot_model.stability import check_gains, workspace_bounds

from .figures import preload, subplots
from .overrides import apply_overrides, overrides_from_text
from .sweep import SweepPlan, run_sweep

__all__ = ['add_arguments', 'cmd_study_gains', 'gain_points']

_FRICTIONS = ('with joint viscous friction', 'without joint viscous friction')


def gain_points(quick: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K_P [N/px], K_D [N s/m] grids and the K_I scale factors [-] of the study."""
    # K_D up to 100 N s/m: eq. 47 asks for more than lambda_max(M) + k_C2 (about 28 N s/m for the paper's rig)
    n = 7 if quick else 13
    kp = np.geomspace(0.02, 2.0, n)
    kd = np.geomspace(0.001, 100.0, n)
    ki_scale = np.array([0.0, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0] if quick else
                        [0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0])
    return kp, kd, ki_scale


def add_arguments(ap, default_config: str) -> None:
    ap.add_argument('--config', default=default_config, help='experiment parameter file (the paper\'s)')
    ap.add_argument('--config-dir', default=None)
    ap.add_argument('--set', action='append', default=[], metavar='NODE:NAME=VALUE',
                    help='override a parameter of the base experiment, as pprobot sweep --set')
    ap.add_argument('--out', required=True, help='output folder')
    ap.add_argument('--quick', action='store_true', help='7 x 7 (K_P, K_D) grid, 7 K_I values, 7.5 s runs')
    ap.add_argument('--duration', type=float, default=None, help='simulated time per run [s] (default 10, quick 7.5)')
    ap.add_argument('--workers', type=int, default=os.cpu_count() or 1)


def cmd_study_gains(a) -> int:
    t0 = time.perf_counter()
    base = apply_overrides(load_experiment(a.config, a.config_dir), overrides_from_text(a.set))
    duration = a.duration if a.duration is not None else (7.5 if a.quick else 10.0)
    if not duration > base.warmup_s:
        raise ValueError(f'--duration must exceed the warm-up {base.warmup_s:g} s, got {duration:g}')
    kp, kd, ki_scale = gain_points(a.quick)
    c0 = base.controller
    rigs = (base.rig, base.rig.replace(friction__active_viscous_nms=0.0))
    setups, meta = [], []
    for fi, rig in enumerate(rigs):
        for p in kp:
            for d in kd:
                cfg = c0.replace(gains__kp=[float(p)] * 2, gains__kd=[float(d)] * 2)
                setups.append(base.replace(rig=rig, controller=cfg, duration_s=duration))
                meta.append(dict(map='kp_kd', friction=_FRICTIONS[fi], kp=float(p), kd=float(d), ki_scale=1.0))
        for s in ki_scale:
            cfg = c0.replace(gains__ki=[float(s) * k for k in c0.ki])
            setups.append(base.replace(rig=rig, controller=cfg, duration_s=duration))
            meta.append(dict(map='ki', friction=_FRICTIONS[fi], kp=c0.kp[0], kd=c0.kd[0], ki_scale=float(s)))
    plan = SweepPlan(tuple(setups), tuple(meta), (), duration)
    rows, engine = run_sweep(plan, workers=a.workers, while_waiting=preload)
    bounds = workspace_bounds(base.rig)              # M and k_C1 do not depend on the friction
    for m, s, r in zip(meta, setups, rows):
        g = check_gains(s.rig, s.controller, bounds)
        m.update(eq47=g.cond47_holds, eq48=g.cond48_holds, guaranteed=g.cond47_holds and g.cond48_holds)
        r.update(m)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = ['map', 'friction', 'kp', 'kd', 'ki_scale', 'stable', 'reason', 'steady_state_error_px', 'rms_error_px',
            'overshoot_px', 'peak_torque_nm', 'eq47', 'eq48', 'guaranteed']
    with open(out / 'gains.csv', 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow(['' if r.get(c) is None else r.get(c) for c in cols])
    _plot_kp_kd(out / 'gains_kp_kd.png', rows, kp, kd, c0)
    _plot_ki(out / 'gains_ki.png', rows, ki_scale, c0)
    summary = {'runs': len(rows), 'duration_s': duration, 'wall_s': time.perf_counter() - t0, **engine,
               'lambda_max_M_kg': bounds.lambda_max_M}
    for f in _FRICTIONS:
        sel = [r for r in rows if r['friction'] == f and r['map'] == 'kp_kd']
        summary[f] = {'kp_kd_stable': sum(r['stable'] for r in sel), 'kp_kd_points': len(sel),
                      'kp_kd_guaranteed': sum(r['guaranteed'] for r in sel),
                      'guaranteed_but_unstable': sum(r['guaranteed'] and not r['stable'] for r in sel)}
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'study gains: {len(rows)} runs x {duration:g} s in {summary["wall_s"]:.0f} s')
    for f in _FRICTIONS:
        s = summary[f]
        print(f'  {f}: {s["kp_kd_stable"]}/{s["kp_kd_points"]} (K_P, K_D) points stable in simulation, '
              f'{s["kp_kd_guaranteed"]} guaranteed by Proposition 2')
    for p in ('gains.csv', 'gains_kp_kd.png', 'gains_ki.png', 'summary.json'):
        print(f'  {out / p}')
    return 0


def _plot_kp_kd(path: Path, rows, kp, kd, c0) -> None:
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle
    fig, axes = subplots(1, 2, figsize=(12, 5), sharey=True)
    vals = [r['steady_state_error_px'] for r in rows if r['map'] == 'kp_kd' and r['stable']
            and r['steady_state_error_px'] is not None]
    norm = LogNorm(vmin=max(min(vals), 1e-2), vmax=max(max(vals), 1.0)) if vals else None
    im = None
    for ax, f in zip(axes, _FRICTIONS):
        sel = {(r['kp'], r['kd']): r for r in rows if r['friction'] == f and r['map'] == 'kp_kd'}
        Z = np.array([[_sse(sel[(p, d)]) for p in kp] for d in kd])
        G = np.array([[sel[(p, d)]['guaranteed'] for p in kp] for d in kd], dtype=float)
        im = ax.pcolormesh(_edges(kp), _edges(kd), Z, norm=norm, cmap='viridis', shading='flat')
        bad = [(p, d) for (p, d), r in sel.items() if not r['stable']]
        if bad:
            ax.plot(*zip(*bad), 'x', color='C3', ms=9, mew=2, label='unstable (flagged)')
        ex, ey = _edges(kp), _edges(kd)
        for j, i in zip(*np.nonzero(G)):
            ax.add_patch(Rectangle((ex[i], ey[j]), ex[i + 1] - ex[i], ey[j + 1] - ey[j], fill=False,
                                   hatch='//', edgecolor='w', lw=1.0))
        ax.plot([], [], color='w', lw=0, label='hatched: Proposition 2 holds' if G.any()
                else 'Proposition 2 holds nowhere on this grid')
        ax.plot(c0.kp[0], c0.kd[0], '*', color='orange', ms=14, label='paper\'s gains')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xlabel('K_P [N/px] (both axes)')
        ax.set_title(f'{f}, K_I = paper\'s')
        ax.legend(fontsize=7, loc='upper center', bbox_to_anchor=(0.5, -0.13), ncol=2)
    axes[0].set_ylabel('K_D [N s/m] (both axes)')
    if im is not None:
        fig.colorbar(im, ax=axes, label='steady_state_error_px (stable runs)')
    fig.suptitle('Simulated stability and accuracy over (K_P, K_D), with Proposition 2 (eq. 47-48)')
    fig.savefig(path, dpi=110, bbox_inches='tight')


def _plot_ki(path: Path, rows, ki_scale, c0) -> None:
    fig, ax = subplots(figsize=(7, 4.5))
    for i, f in enumerate(_FRICTIONS):
        sel = {r['ki_scale']: r for r in rows if r['friction'] == f and r['map'] == 'ki'}
        y = [_sse(sel[s]) for s in ki_scale]
        ax.plot(ki_scale, y, 'o-', color=f'C{i}', label=f)
        bad = [s for s in ki_scale if not sel[s]['stable']]
        if bad:
            ax.plot(bad, [0.05] * len(bad), 'x', color=f'C{i}', ms=10, mew=2, label=f'{f}: unstable')
        g = [s for s in ki_scale if sel[s]['guaranteed']]
        if g:
            ax.axvspan(min(g), max(g), color='0.85', zorder=0, label='Proposition 2 holds' if i == 0 else None)
    ax.set_yscale('log')
    ax.set_xlabel(f'K_I / paper\'s K_I (paper: {list(c0.ki)} N/(px s)), K_P, K_D the paper\'s')
    ax.set_ylabel('steady_state_error_px')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title('Integral gain: accuracy and stability')
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _sse(r) -> float:
    v = r.get('steady_state_error_px')
    return math.nan if (v is None or not r['stable']) else float(v)


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges around log-spaced values (a factor 1.5 either side of a single value)."""
    lv = np.log(v)
    if len(lv) == 1:
        return np.exp(lv[0] + np.log(1.5) * np.array([-1.0, 1.0]))
    mid = 0.5 * (lv[1:] + lv[:-1])
    return np.exp(np.concatenate([[lv[0] - (mid[0] - lv[0])], mid, [lv[-1] + (lv[-1] - mid[-1])]]))
