"""The claims map's figure (notebook 09, beyond the paper): one panel per facet (hypothesis,
auxiliary decay, blade model), four panels a row; in each panel one block of rows per claim, the
fin bias ``gamma_0`` within the block, the ``J3`` multiplier across; each cell coloured by the
claim's status there (:mod:`fishlab.experiment.claims_map`).

The colours are Paul Tol's "light" scheme (safe for the common colour-vision deficiencies), and
"NOT reproduced" also carries a hatch, so the statuses read without colour too.
"""

from __future__ import annotations

import math

from fishlab.experiment.claims_map import CLAIM_LETTERS, MAP_CLAIMS
from fishlab.viz.tables import CLAIM_SHORT_NAMES

__all__ = ["PANELS_PER_ROW", "STATUS_COLORS", "STATUS_HATCHES", "claim_unit", "claims_map_figure"]

#: Cell colours by status: reproduced, NOT reproduced, inconclusive, no status (a trial raised).
STATUS_COLORS = {"reproduced": "#77AADD", "NOT reproduced": "#EE8866", "inconclusive": "#EEDD88",
                 "error": "#DDDDDD"}  # fmt: skip
#: The second encoding of a status (matplotlib hatch patterns): "NOT reproduced" is hatched.
STATUS_HATCHES = {"NOT reproduced": "////", "error": "xx"}
#: Facet panels per row of the figure.
PANELS_PER_ROW = 4
_OTHER = "#FFFFFF"  # a status this module does not know
_CELL_W, _CELL_H, _GAP = 0.42, 0.24, 0.5  # in, in, rows between two claims' blocks


def claim_unit(key: str) -> str:
    """What a claims-map cell shows for claim ``key``: backstepping's steady-state error (deg) for
    (c), else the ratio of backstepping's value to the PID's (dimensionless)."""
    return "backstepping's error, deg" if key == "steady_state" else "ratio backstepping / PID"


def _annotation(key: str, bs: float, pid: float) -> str:
    if not (math.isfinite(bs) and math.isfinite(pid)):
        return "n/a"
    if key == "steady_state":
        return f"{bs:.1f}°"
    return f"{bs / pid:.2f}" if pid != 0 else "inf"


def claims_map_figure(results, claims=MAP_CLAIMS, title: str | None = None):
    """The claims' statuses over the K = 1 cells of ``results``
    (:class:`fishlab.experiment.claims_map.CellResult`; identified-K cells are left out).

    One panel per facet ``(hypothesis, decay, blade)`` in the order met, :data:`PANELS_PER_ROW` a
    row. In a panel, x is the ``J3`` multiplier; each claim of ``claims`` (default (a), (b), (c),
    (d), (f)) is a block of rows, one per fin bias ``gamma_0`` (deg). A cell is coloured by its
    status (:data:`STATUS_COLORS`, "NOT reproduced" also hatched) and shows backstepping's value
    over the PID's, or for (c) backstepping's steady-state error in deg (:func:`claim_unit`, on
    each block's label). A solid outline marks Table I's robot (``J3 x 1``, the file's
    ``gamma_0``), a dashed one the slender-body variant (``C_M`` fixed). Attributes of a result
    other than ``cell``, ``errors``, ``values``, ``trials`` and ``status`` are ignored.

    Returns ``(fig, axes)`` (axes: ndarray of shape ``(panel rows, panels per row)``; unused
    slots are switched off).
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    cells = [r for r in results if r.cell.scaling == "unit"]
    if not cells:
        raise ValueError("claims_map_figure: no K = 1 cells")
    facets = list(dict.fromkeys(r.cell.facet for r in cells))
    ms = sorted({r.cell.j3_multiplier for r in cells})
    gs = sorted({r.cell.gamma0_deg for r in cells})
    ncols = min(PANELS_PER_ROW, len(facets))
    nrows = math.ceil(len(facets) / ncols)
    block = len(gs) + _GAP
    rows_per_panel = len(claims) * block - _GAP
    width = ncols * (len(ms) * _CELL_W + 0.3) + 1.9
    height = nrows * (rows_per_panel * _CELL_H + 0.75) + 1.4
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, height), squeeze=False, sharex=True, sharey=True,
                             layout="constrained")  # fmt: skip

    def y_of(i: int, g: int) -> float:  # claim i's block from the top, gamma_0 upwards inside it
        return (len(claims) - 1 - i) * block + g

    for k, facet in enumerate(facets):
        ax = axes[k // ncols, k % ncols]
        for r in (r for r in cells if r.cell.facet == facet):
            x, g = ms.index(r.cell.j3_multiplier), gs.index(r.cell.gamma0_deg)
            for i, key in enumerate(claims):
                y = y_of(i, g)
                status = r.status(key)
                ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1.0, 1.0, fc=STATUS_COLORS.get(status, _OTHER),
                                       ec="white", lw=1.0, hatch=STATUS_HATCHES.get(status)))  # fmt: skip
                text = "error" if r.errors else _annotation(key, *r.values[key])
                ax.text(x, y, text, ha="center", va="center", fontsize=8,
                        bbox={"boxstyle": "square,pad=0.05", "fc": STATUS_COLORS.get(status, _OTHER),
                              "ec": "none"})  # fmt: skip
                if r.cell.is_table_i or r.cell.is_variant:
                    ax.add_patch(Rectangle((x - 0.46, y - 0.46), 0.92, 0.92, fill=False, lw=1.5,
                                           ls="-" if r.cell.is_table_i else "--", ec="k"))  # fmt: skip
        h, d, b = facet
        ax.set_title(f"{h} fixed, {d} decay,\n{b} blade element", fontsize=8)
        ax.set_xlim(-0.5, len(ms) - 0.5)
        ax.set_ylim(-0.6, rows_per_panel - 0.4)
        ax.grid(False)
        for side in ("top", "right", "bottom", "left"):
            ax.spines[side].set_visible(False)
        ax.tick_params(length=0, labelsize=7)
        ax.set_xticks(range(len(ms)), [f"{m:.3g}" for m in ms])
        ax.set_yticks([y_of(i, g) for i in range(len(claims)) for g in range(len(gs))],
                      [f"{gs[g]:g}°" for _ in claims for g in range(len(gs))])  # fmt: skip
        if k // ncols == nrows - 1 or k + ncols >= len(facets):
            ax.set_xlabel(r"$J_3$ / $J_3^{\rm Table\ I}$", fontsize=8)
        if k % ncols == 0:
            for i, key in enumerate(claims):
                ax.annotate(f"({CLAIM_LETTERS[key]}) {CLAIM_SHORT_NAMES.get(key, key)}\n{claim_unit(key)}",
                            xy=(0, y_of(i, (len(gs) - 1) / 2)), xycoords=("axes fraction", "data"),
                            xytext=(-30, 0), textcoords="offset points", ha="right", va="center",
                            fontsize=7.5)  # fmt: skip
    for k in range(len(facets), nrows * ncols):
        axes[k // ncols, k % ncols].set_axis_off()
    shown = [s for s in STATUS_COLORS if any(r.status(key) == s for r in cells for key in claims)]
    handles = [Patch(fc=STATUS_COLORS[s], ec="white", hatch=STATUS_HATCHES.get(s),
                     label=s if s != "error" else "no status (a trial raised)") for s in shown]  # fmt: skip
    handles += [Patch(fill=False, lw=1.5, ls="-", ec="k", label="Table I robot"),
                Patch(fill=False, lw=1.5, ls="--", ec="k", label="slender-body variant")]  # fmt: skip
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    trials = sorted({r.trials for r in cells})
    default = (f"Where each claim of section IV-B holds (beyond the paper): backstepping with K = 1 in "
               f"every cell, {'/'.join(map(str, trials))} trial(s) per controller per cell;\n"
               r"in each claim's block one row per fin bias $\gamma_0$; statuses by notebook 06's criteria")
    fig.suptitle(title or default, fontsize=9)
    return fig, axes
