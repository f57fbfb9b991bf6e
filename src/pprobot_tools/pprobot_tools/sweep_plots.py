"""Plots of a sweep: a heatmap of two grid axes, a line per axis, a scatter of random samples.

The value shown is ``steady_state_error_px`` (mean over the seeds and the other axes); runs
flagged unstable are drawn as crosses (heatmap cells where any run is unstable) or red markers.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from .figures import subplots

__all__ = ['plot_sweep']

_METRIC = 'steady_state_error_px'


def _value(row: dict) -> float:
    v = row.get(_METRIC)
    return math.nan if v is None or not row.get('stable', False) else float(v)


def _grouped(plan, rows, labels: Sequence[str]):
    """{tuple of the labels' values: (mean metric over stable runs, any unstable)}."""
    acc: dict[tuple, list] = {}
    for meta, row in zip(plan.rows, rows):
        key = tuple(meta[lab] for lab in labels)
        acc.setdefault(key, []).append(row)
    out = {}
    for key, rs in acc.items():
        vals = [_value(r) for r in rs if r.get('stable')]
        vals = [v for v in vals if math.isfinite(v)]
        out[key] = (float(np.mean(vals)) if vals else math.nan, any(not r.get('stable') for r in rs))
    return out


def plot_sweep(out: Path, plan, rows: Sequence[dict]) -> list[Path]:
    """Write the sweep's PNGs into ``out``; returns their paths (none without swept axes)."""
    grid = [a for a in plan.axes if not a.random]
    rand = [a for a in plan.axes if a.random]
    if not plan.axes:
        return []
    paths = []
    for a in grid:
        lab = a.name.label
        g = _grouped(plan, rows, [lab])
        xs = list(a.values)
        ys = [g[(x,)][0] for x in xs]
        bad = [x for x in xs if g[(x,)][1]]
        fig, ax = subplots(figsize=(6, 4))
        ax.plot(xs, ys, 'o-', color='C0', label=f'{_METRIC} (stable runs, mean)')
        if bad:
            ax.plot(bad, [0.0] * len(bad), 'x', color='C3', ms=9, mew=2, label='unstable run(s)')
        ax.set_xlabel(lab)
        ax.set_ylabel(f'{_METRIC} [px]')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f'sweep over {lab}')
        fig.tight_layout()
        p = out / f'line_{_safe(lab)}.png'
        fig.savefig(p, dpi=110)
        paths.append(p)
    if len(grid) >= 2:
        ax_x, ax_y = grid[0], grid[1]
        g = _grouped(plan, rows, [ax_x.name.label, ax_y.name.label])
        Z = np.array([[g[(x, y)][0] for x in ax_x.values] for y in ax_y.values])
        U = np.array([[g[(x, y)][1] for x in ax_x.values] for y in ax_y.values])
        fig, ax = subplots(figsize=(6.5, 5))
        im = ax.imshow(Z, origin='lower', aspect='auto', cmap='viridis',
                       extent=_extent(ax_x.values) + _extent(ax_y.values))
        fig.colorbar(im, ax=ax, label=f'{_METRIC} [px]')
        yy, xx = np.nonzero(U)
        if len(yy):
            ax.plot(np.asarray(ax_x.values)[xx], np.asarray(ax_y.values)[yy], 'x', color='C3', ms=10, mew=2,
                    label='unstable')
            ax.legend(fontsize=8, loc='upper right')
        ax.set_xlabel(ax_x.name.label)
        ax.set_ylabel(ax_y.name.label)
        ax.set_title(f'{_METRIC}, mean over seeds' + (' and other axes' if len(grid) > 2 or rand else ''))
        fig.tight_layout()
        p = out / 'heatmap.png'
        fig.savefig(p, dpi=110)
        paths.append(p)
    if rand:
        ax_x = rand[0]
        ax_y = rand[1] if len(rand) > 1 else None
        xs = np.array([m[ax_x.name.label] for m in plan.rows])
        vals = np.array([_value(r) for r in rows])
        unstable = np.array([not r.get('stable') for r in rows])
        fig, ax = subplots(figsize=(6.5, 5))
        if ax_y is None:
            ax.plot(xs[~unstable], vals[~unstable], 'o', ms=4, color='C0', label='stable')
            ax.plot(xs[unstable], np.zeros(unstable.sum()), 'x', color='C3', label='unstable')
            ax.set_ylabel(f'{_METRIC} [px]')
        else:
            ys = np.array([m[ax_y.name.label] for m in plan.rows])
            sc = ax.scatter(xs[~unstable], ys[~unstable], c=vals[~unstable], s=18, cmap='viridis', label='stable')
            fig.colorbar(sc, ax=ax, label=f'{_METRIC} [px]')
            ax.plot(xs[unstable], ys[unstable], 'x', color='C3', label='unstable')
            ax.set_ylabel(ax_y.name.label)
        ax.set_xlabel(ax_x.name.label)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax.set_title('random samples')
        fig.tight_layout()
        p = out / 'scatter.png'
        fig.savefig(p, dpi=110)
        paths.append(p)
    return paths


def _extent(values) -> list[float]:
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return [v[0] - 0.5, v[0] + 0.5]
    h = 0.5 * (v[-1] - v[0]) / (len(v) - 1)
    return [v[0] - h, v[-1] + h]


def _safe(label: str) -> str:
    return ''.join(c if c.isalnum() or c in '._-' else '_' for c in label)
