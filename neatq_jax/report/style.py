"""Matplotlib set-up shared by every figure: sizes, colours, saving.

Figures are plain :class:`matplotlib.figure.Figure` objects saved through the Agg
canvas; pyplot is never imported, so a report opens no window, needs no display
and leaves the caller's matplotlib backend alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

DPI = 100
WIDE = (9.0, 3.6)  # time series
SQUARE = (6.4, 5.0)  # maps over the state space
# Thesis colours: stance leg red, swing leg green, torso blue (Fig 5.5).
STANCE, SWING, TORSO = "#d62728", "#2ca02c", "#1f77b4"
MIDPOINT, STRIKE = "#800000", "#ff7f0e"  # Fig 5.7: maroon mid-point, orange strikes
BEST, MEAN = "#1f77b4", "#ff7f0e"


def figure(size: tuple[float, float] = WIDE, rows: int = 1, cols: int = 1,
           **kwargs: Any) -> tuple[Any, Any]:
    """A new figure and its axes (as ``plt.subplots``) at the report's size;
    ``layout`` goes to the figure, the rest to ``Figure.subplots``."""
    fig = blank(size, layout=kwargs.pop("layout", None))
    return fig, fig.subplots(rows, cols, **kwargs)


def blank(size: tuple[float, float], layout: str | None = None) -> Figure:
    """A figure without axes, drawn by the Agg canvas."""
    fig = Figure(figsize=size, dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def cmap(name: str) -> Any:
    """A registered colormap."""
    return matplotlib.colormaps[name]


def mappable(norm: Any, colours: Any) -> Any:
    """A colour scale for a colorbar without an artist."""
    return matplotlib.cm.ScalarMappable(norm=norm, cmap=colours)


def save(fig: Any, out: Path, name: str) -> str:
    """Write ``fig`` as ``out/name`` (PNG), close it and return ``name``."""
    fig.savefig(out / name, dpi=DPI, bbox_inches=None)
    return name


def integer_ticks(axis: Any) -> None:
    """Whole-number ticks only (generations, counts)."""
    axis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))


def mark_generation(ax: Any, generation: int | None, label: str = "solved") -> None:
    """A dotted vertical line at the solving generation (if any)."""
    if generation:
        ax.axvline(generation, color="0.4", ls=":", lw=1, label=f"{label} (gen "
                   f"{generation})")
