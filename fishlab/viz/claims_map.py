"""The claims map's figure (notebook 09, beyond the paper): one heatmap row per claim, one column
per facet (hypothesis, auxiliary decay, blade model), each panel the ``J3`` multiplier against
``gamma_0``, coloured by the claim's status in that cell
(:mod:`fishlab.experiment.claims_map`)."""

from __future__ import annotations

import math

import numpy as np

from fishlab.experiment.claims_map import CLAIM_LETTERS, MAP_CLAIMS

__all__ = ["STATUS_COLORS", "claims_map_figure"]

#: Cell colours: reproduced, NOT reproduced, no status (a trial raised).
STATUS_COLORS = {"reproduced": "#7fbf7b", "NOT reproduced": "#e08282", "error": "#bdbdbd"}
_CODE = {"NOT reproduced": 0, "reproduced": 1, "error": 2}
_SHORT = {"position_score": "position", "orientation_score": "orientation", "steady_state": "steady state",
          "effort": "effort", "solve_time": "solve time", "heading_steps": "t >= 150 s"}  # fmt: skip


def _annotation(key: str, bs: float, pid: float) -> str:
    if not (math.isfinite(bs) and math.isfinite(pid)):
        return "n/a"
    if key == "steady_state":
        return f"{bs:.1f}°"
    return f"{bs / pid:.2f}" if pid != 0 else "inf"


def claims_map_figure(results, claims=MAP_CLAIMS, title: str | None = None):
    """Heatmaps of the claims' statuses over the K = 1 cells of ``results``
    (:class:`fishlab.experiment.claims_map.CellResult`; identified-K cells are left out).

    Rows: ``claims`` (default (a), (b), (c), (d), (f)); columns: the facets
    ``(hypothesis, decay, blade)`` in the order met; in each panel x is the ``J3`` multiplier and y
    the fin bias ``gamma_0`` (deg). Each cell is annotated with backstepping's value over PID's
    (for (c), backstepping's steady-state error in deg). A solid outline marks Table I's robot
    (``J3 x 1``, the file's ``gamma_0``); a dashed one the slender-body variant (``C_M`` fixed).

    Returns ``(fig, axes)`` (axes: ndarray of shape ``(len(claims), facets)``).
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch, Rectangle

    cells = [r for r in results if r.cell.scaling == "unit"]
    if not cells:
        raise ValueError("claims_map_figure: no K = 1 cells")
    facets = list(dict.fromkeys(r.cell.facet for r in cells))
    ms = sorted({r.cell.j3_multiplier for r in cells})
    gs = sorted({r.cell.gamma0_deg for r in cells})
    width = max(5.0, 0.62 * len(ms) * len(facets) + 2.0)
    height = max(1.15, 0.42 * len(gs)) * len(claims) + 1.8
    fig, axes = plt.subplots(len(claims), len(facets), figsize=(width, height), squeeze=False,
                             sharex=True, sharey=True, layout="constrained")  # fmt: skip
    cmap = ListedColormap([STATUS_COLORS[s] for s in ("NOT reproduced", "reproduced", "error")])
    for j, facet in enumerate(facets):
        here = [r for r in cells if r.cell.facet == facet]
        for i, key in enumerate(claims):
            ax = axes[i, j]
            grid = np.full((len(gs), len(ms)), np.nan)
            for r in here:
                x, y = ms.index(r.cell.j3_multiplier), gs.index(r.cell.gamma0_deg)
                grid[y, x] = _CODE[r.status(key)]
                text = "error" if r.errors else _annotation(key, *r.values[key])
                ax.text(x, y, text, ha="center", va="center", fontsize=6.5)
                if r.cell.is_table_i or r.cell.is_variant:
                    ax.add_patch(Rectangle((x - 0.46, y - 0.46), 0.92, 0.92, fill=False, lw=1.6,
                                           ls="-" if r.cell.is_table_i else "--", color="k"))  # fmt: skip
            ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=-0.5, vmax=2.5, origin="lower",
                      aspect="auto")  # fmt: skip
            ax.grid(False)
            ax.set_xticks(range(len(ms)), [f"{m:.3g}" for m in ms])
            ax.set_yticks(range(len(gs)), [f"{g:g}" for g in gs])
            ax.tick_params(labelsize=7)
            if i == 0:
                h, d, b = facet
                ax.set_title(f"{h} fixed\n{d} decay, {b} blade", fontsize=8)
            if i == len(claims) - 1:
                ax.set_xlabel(r"$J_3$ / $J_3^{\rm Table\ I}$", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"({CLAIM_LETTERS[key]}) {_SHORT[key]}\n" + r"$\gamma_0$ (deg)", fontsize=8)
    handles = [Patch(color=c, label=s if s != "error" else "no status (a trial raised)")
               for s, c in STATUS_COLORS.items()]  # fmt: skip
    handles += [Patch(fill=False, lw=1.6, ls="-", ec="k", label="Table I robot"),
                Patch(fill=False, lw=1.6, ls="--", ec="k", label="slender-body variant")]  # fmt: skip
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=7)
    fig.suptitle(title or ("Where each claim of section IV-B holds (beyond the paper; K = 1 in every cell). "
                           "Numbers: backstepping / PID; (c): backstepping's steady-state error"), fontsize=9)
    return fig, axes
