"""One look for every figure: :func:`use_style`, :func:`save_figure` and semantic helpers.

Figures are saved as PNG and PDF into the folder named by ``FISHLAB_RESULTS`` (default:
``results/`` at the repository root), which ``fishlab reproduce`` fills.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib as mpl
import numpy as np

from fishlab.config import results_root

__all__ = [
    "COLORS",
    "FIGSIZE",
    "figure_paths",
    "new_figure",
    "plot_reference",
    "plot_trial",
    "results_dir",
    "save_figure",
    "use_style",
]

#: Colours by role, used by every notebook (backstepping blue diamonds, PID red dots, as in the paper).
COLORS = {
    "reference": "#2ca02c",
    "backstepping": "#1f77b4",
    "pid": "#d62728",
    "plant": "#444444",
    "averaged": "#ff7f0e",
    "identified": "#9467bd",
    "tank": "#c8a800",
}

#: Pinned figure sizes in inches (single column, double column, a double-column row of three tank
#: panels with a legend below, tall).
FIGSIZE = {"single": (4.8, 3.4), "double": (9.6, 3.8), "double_short": (9.6, 3.0), "tall": (7.0, 6.0)}

_STYLE = {
    "figure.figsize": FIGSIZE["single"],
    "figure.dpi": 110,
    "savefig.dpi": 200,
    "savefig.bbox": "tight",
    "font.size": 10,
    "axes.titlesize": 10,
    "axes.labelsize": 10,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.fontsize": 8,
    "legend.frameon": False,
    "lines.linewidth": 1.4,
    "image.cmap": "viridis",
    "pdf.fonttype": 42,
}


def use_style() -> None:
    """Apply fishlab's matplotlib style (call once, in a notebook's second cell)."""
    mpl.rcParams.update(_STYLE)


def results_dir() -> Path:
    """Folder figures are written to (:func:`fishlab.config.results_root`)."""
    path = results_root()
    path.mkdir(parents=True, exist_ok=True)
    return path


def figure_paths(name: str) -> list[Path]:
    """Where :func:`save_figure` writes ``name``: ``<results>/figures/<name>.png`` and ``.pdf``."""
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise ValueError(f"save_figure: name must be a bare file stem, got {name!r}")
    folder = results_dir() / "figures"
    return [folder / f"{name}.png", folder / f"{name}.pdf"]


def save_figure(fig, name: str) -> None:
    """Save ``fig`` as ``<results>/figures/<name>.png`` and ``.pdf`` (:func:`figure_paths`).

    ``name`` is a bare file stem such as ``"fig05_position_error"``. Returns None, so that a
    notebook cell ending in ``save_figure(...)`` prints nothing.
    """
    paths = figure_paths(name)
    paths[0].parent.mkdir(parents=True, exist_ok=True)
    for path in paths:
        fig.savefig(path, metadata={"CreationDate": None} if path.suffix == ".pdf" else None)


def new_figure(kind: str = "single", nrows: int = 1, ncols: int = 1, **kwargs):
    """``plt.subplots`` with a pinned size from :data:`FIGSIZE` and constrained layout."""
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, figsize=FIGSIZE[kind], layout="constrained", **kwargs)


def plot_reference(ax, X, Y, label: str = "reference", start_label: str | None = None, **kwargs):
    """Reference path (m) in the reference colour, with its start as an open circle (Fig. 4;
    ``start_label``: the circle's legend entry, default none)."""
    line = ax.plot(X, Y, color=COLORS["reference"], label=label, **kwargs)[0]
    ax.plot(X[0], Y[0], "o", color=COLORS["reference"], mfc="none", ms=8, ls="none",
            label=start_label or "_nolegend_")  # fmt: skip
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_aspect("equal")
    return line


def plot_trial(ax, X, Y, role: str = "backstepping", label: str | None = None, start_label: str | None = None,
               end_label: str | None = None, **kwargs):  # fmt: skip
    """A trial's path (m) in its role's colour with a diamond at the start and, with
    ``end_label``, a cross at the end (Fig. 4; the labels are the markers' legend entries)."""
    color = COLORS[role]
    line = ax.plot(X, Y, color=color, label=label or role, **kwargs)[0]
    ax.plot(np.asarray(X)[0], np.asarray(Y)[0], "D", color=color, ms=6, ls="none",
            label=start_label or "_nolegend_")  # fmt: skip
    if end_label:
        ax.plot(np.asarray(X)[-1], np.asarray(Y)[-1], "X", color=color, mec="k", mew=0.5, ms=8, ls="none",
                label=end_label)  # fmt: skip
    ax.set_aspect("equal")
    return line
