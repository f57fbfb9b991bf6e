"""Figures written to files: matplotlib's object API on the Agg canvas, without pyplot.

``pyplot`` keeps a registry of open figures and picks a GUI backend; importing it costs about
0.4 s more than the figure and the Agg canvas alone (1.2 s against 0.8 s on the project's
machine), which a short command such as ``pprobot sweep`` pays on every run.  A figure made here
draws and saves through Agg (``fig.canvas.draw()``, ``buffer_rgba()``, ``savefig``) and is freed
with its last reference: nothing to close.
"""
from __future__ import annotations

__all__ = ['figure', 'subplots', 'preload']


def figure(figsize: tuple[float, float] | None = None, dpi: float | None = None):
    """A new :class:`matplotlib.figure.Figure` on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def subplots(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float] | None = None,
             dpi: float | None = None, **kwargs):
    """A new figure and its axes, as ``pyplot.subplots(nrows, ncols, figsize=..., dpi=...,
    **kwargs)`` returns them (``sharex``, ``sharey``, ``squeeze``, ``gridspec_kw`` ...)."""
    fig = figure(figsize, dpi)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def preload() -> None:
    """Import what :func:`figure` needs (about 0.8 s), e.g. in a thread while worker processes
    compute; an import error is left for the first real use to report."""
    try:
        figure()
    except ImportError:
        pass
