"""Figures in the style of the paper: Fig. 12 (desired and measured x_i, y_i against time) and
Fig. 13 (image position errors), plus torques.  Uses matplotlib's Agg backend (no screen)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import subplots

__all__ = ['plot_positions', 'plot_errors', 'plot_torques']


def plot_positions(path: Path, t_ref, ref_px, t_meas, meas_px, title: str = '') -> Path:
    """Fig. 12 style: x_i* and x_i (top), y_i* and y_i (bottom) [px] against time [s]."""
    fig, axes = subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for j, (ax, name) in enumerate(zip(axes, ('x', 'y'))):
        ax.step(t_ref, np.asarray(ref_px)[:, j], where='post', color='k', lw=1.0, ls='--',
                label=f'{name}$_i^*$ desired')
        ax.plot(t_meas, np.asarray(meas_px)[:, j], color='C0', lw=1.0, label=f'{name}$_i$ measured')
        ax.set_ylabel(f'{name}$_i$ [pixels]')
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time [s]')
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_errors(path: Path, t, err_px, title: str = '') -> Path:
    """Fig. 13 style: image position errors x~_i and y~_i [px] against time [s]."""
    fig, axes = subplots(2, 1, figsize=(8, 5.5), sharex=True)
    err_px = np.asarray(err_px)
    for j, (ax, name) in enumerate(zip(axes, ('x', 'y'))):
        ax.plot(t, err_px[:, j], color='C3', lw=1.0)
        ax.axhline(0.0, color='k', lw=0.6)
        ax.set_ylabel(f'$\\tilde{{{name}}}_i$ [pixels]')
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel('time [s]')
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_torques(path: Path, t, tau_nm, title: str = '') -> Path:
    """Active joint torques tau_1..3 [N m] against time [s]."""
    fig, ax = subplots(figsize=(8, 3.2))
    tau_nm = np.asarray(tau_nm)
    for j in range(tau_nm.shape[1]):
        ax.plot(t, tau_nm[:, j], lw=0.8, label=f'$\\tau_{j + 1}$')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('torque [N m]')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper right', fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
