"""The claims map (notebook 09, beyond the paper): where each claim of section IV-B holds over
what Table I and the paper leave uncertain.

Each **cell** is one robot/controller set-up; in every cell both controllers run the section IV-B
experiment (the paper's reference, ``duration`` s, the same seeds, the default loop
``LoopOptions.default()``), through :func:`fishlab.experiment.sweep.run_sweep` (cached, resumable,
on any dask cluster). The axes:

* **the yaw inertia** ``J3 = J_bz - J_az``, multiplied by ``m`` through ``J_az`` (Table I's
  ``J_az = -2.7e-5 kg m^2`` is implausibly small, notebook 08), under two hypotheses about what
  Table I's ``C_M`` is: ``"C_M"``, the moment coefficient is fixed (``c4 = C_M / J3`` falls as
  ``1/m``), or ``"c4"``, the decay rate ``c4`` is fixed (``C_M`` scaled with ``J3``: the paper
  identifies ``C_M`` from the coasting decay, eq. (7)-(8) with ``J3`` from Table I, so ``c4`` may
  be the measured quantity). ``m = J3_variant / J3`` (5.43) with ``C_M`` fixed is the slender-body
  variant :meth:`fishlab.params.RobotParams.with_slender_body_yaw_inertia` (exactly its ``J_az``);
* **the fin bias** ``gamma_0`` (deg; not in the paper, docs/design.md, decision 5): the amplitude
  bound is capped to keep the fin in the servo range (the spec's override
  ``fin_beat.amplitude_max_deg``, :func:`fishlab.experiment.sweep.bias_amplitude_cap`);
* **the auxiliary decay** ``zeta_1 .. zeta_4`` of (23): the paper's values or ten times faster
  (``"paper"``, ``"fast"``; the PID has no such gains, so its trials are shared by both);
* **the blade element** of the plant: ``"full"`` or ``"reduced"`` (:data:`fishlab.model.BLADE_MODELS`).

**The base robot** is Table I, or your own robot file (``FISHLAB_ROBOT``, with its scaling
``FISHLAB_SCALING`` for the identified-K cell; :func:`fishlab.scaling.choose_robot`); the
variant's reference cell exists only for Table I, whose variant its scaling file was identified for.

**Scaling rule.** The identified scaling functions exist only for Table I and the slender-body
variant at ``gamma_0 = 45 deg`` (notebooks 02 and 08); every other cell has none. So every cell of
the map runs backstepping with ``K = 1`` (the one scaling defined everywhere), and the Table I and
variant cells are also run with their identified ``K`` as reference points (:attr:`Cell.scaling`).

**Statuses** use the paper's point rule: the per-trial numbers of
:data:`fishlab.experiment.claims.CLAIM_ROW_KEYS` averaged by
:func:`~fishlab.experiment.claims.claim_values_from_rows` and judged by
:func:`~fishlab.experiment.claims.claim_holds`, on the grid's seeds (5 per controller in the
standard map, the paper's design). That is not notebook 06's rule (a bootstrap CI over 20 seeds,
:mod:`fishlab.experiment.uncertainty`): each cell carries the seeds that decide it
(:attr:`CellResult.seeds`), and notebook 06 reports how often a 5-seed block gives each status. A
cell with a failed trial has no status (``"error"``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from fishlab.control.backstepping import BacksteppingGains
from fishlab.experiment.claims import claim_holds, claim_values_from_rows, status_word
from fishlab.experiment.sweep import TrialSpec, bias_amplitude_cap, default_cache_dir, run_sweep
from fishlab.model import BLADE_MODELS
from fishlab.params import RobotParams
from fishlab.scaling import choose_robot
from fishlab.settings import ExperimentConfig

__all__ = [
    "MAP_CLAIMS",
    "CLAIM_LETTERS",
    "HYPOTHESES",
    "DECAYS",
    "DECAY_GAINS",
    "DECAY_FACTOR",
    "CACHE_NAME",
    "variant_multiplier",
    "Cell",
    "MapGrid",
    "CellResult",
    "ClaimsMap",
    "run_map",
    "reduce_rows",
    "summary_rows",
]

#: The claims the map shows (a, b, c, d, f); (e), the solve time, is per solver, not per cell.
MAP_CLAIMS = ("position_score", "orientation_score", "steady_state", "effort", "heading_steps")
#: The claims' letters in notebook 06's order.
CLAIM_LETTERS = {"position_score": "a", "orientation_score": "b", "steady_state": "c", "effort": "d",
                 "solve_time": "e", "heading_steps": "f"}  # fmt: skip
#: What stays fixed when ``J3`` is scaled: the moment coefficient ``C_M`` or the decay ``c4 = C_M/J3``.
HYPOTHESES = ("C_M", "c4")
#: The auxiliary decay settings: the paper's ``zeta_1 .. zeta_4`` or ten times faster.
DECAYS = ("paper", "fast")
#: The gains the ``"fast"`` decay multiplies (``BacksteppingGains`` fields).
DECAY_GAINS = ("zeta1", "zeta2", "zeta3", "zeta4")
#: The ``"fast"`` decay's factor.
DECAY_FACTOR = 10.0
#: The sweep's name: its cache is ``<results>/sweeps/claims_map/``.
CACHE_NAME = "claims_map"
#: Scalings a cell may use: ``"unit"`` (K = 1, every cell), or an identified one.
_CELL_SCALINGS = ("unit", "identified", "slender_body_yaw")
_VARIANT_SCALING = "slender_body_yaw"


def _table_i() -> RobotParams:
    """The map's base robot: the chosen robot (:func:`fishlab.scaling.choose_robot`), Table I
    unless ``FISHLAB_ROBOT`` names another file."""
    return choose_robot().robot


def variant_multiplier(robot: RobotParams | None = None) -> float:
    """``J3`` of the slender-body variant over ``J3`` of ``robot`` (default Table I: 5.43)."""
    robot = _table_i() if robot is None else robot
    return robot.with_slender_body_yaw_inertia().J3 / robot.J3


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)


@dataclass(frozen=True)
class Cell:
    """One cell of the map (module docstring).

    Attributes
    ----------
    j3_multiplier : float
        ``m``: ``J3 = m J3_TableI`` (through ``J_az``), > 0.
    hypothesis : {"C_M", "c4"}
        What stays fixed when ``J3`` is scaled.
    gamma0_deg : float
        Fin bias in deg.
    decay : {"paper", "fast"}
        The auxiliary decay ``zeta_1 .. zeta_4``.
    blade : {"full", "reduced"}
        The plant's blade element.
    scaling : {"unit", "identified", "slender_body_yaw"}
        Backstepping's scaling: K = 1, or the identified scaling of Table I / of the variant
        (defined only at their own robot, the paper's decay not being part of it, 45 deg).
    """

    j3_multiplier: float
    hypothesis: str
    gamma0_deg: float
    decay: str = "paper"
    blade: str = "full"
    scaling: str = "unit"

    def __post_init__(self):
        m = self.j3_multiplier
        if isinstance(m, bool) or not isinstance(m, int | float) or not (math.isfinite(m) and m > 0):
            raise ValueError(f"Cell.j3_multiplier must be a finite number > 0, got {m!r}")
        object.__setattr__(self, "j3_multiplier", float(m))
        object.__setattr__(self, "gamma0_deg", float(self.gamma0_deg))
        for name, allowed in (("hypothesis", HYPOTHESES), ("decay", DECAYS), ("blade", BLADE_MODELS),
                              ("scaling", _CELL_SCALINGS)):  # fmt: skip
            if getattr(self, name) not in allowed:
                raise ValueError(f"Cell.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.scaling == _VARIANT_SCALING and not choose_robot().is_table_i:
            raise ValueError(f"Cell: the {_VARIANT_SCALING!r} scaling is identified for Table I's variant "
                             f"only, not for {choose_robot().robot_file}")  # fmt: skip
        if self.scaling != "unit":
            robot = _table_i()
            want = 1.0 if self.scaling == "identified" else variant_multiplier(robot)
            bias = math.degrees(robot.gamma0)
            if not (_same(m, want) and self.hypothesis == "C_M" and _same(self.gamma0_deg, bias)):
                raise ValueError(f"Cell: the {self.scaling!r} scaling is identified only for its own robot "
                                 f"(J3 x {want:.3g}, C_M fixed, gamma_0 = {bias:g} deg)")

    # --- what the cell is ------------------------------------------------------------------------
    @property
    def is_table_i(self) -> bool:
        """Table I's robot (``m = 1``, the robot file's bias), either hypothesis."""
        return _same(self.j3_multiplier, 1.0) and _same(self.gamma0_deg, math.degrees(_table_i().gamma0))

    @property
    def is_variant(self) -> bool:
        """The slender-body variant's robot (its ``J3``, ``C_M`` fixed, the robot file's bias)."""
        return (self.hypothesis == "C_M" and _same(self.j3_multiplier, variant_multiplier())
                and _same(self.gamma0_deg, math.degrees(_table_i().gamma0)))  # fmt: skip

    @property
    def facet(self) -> tuple[str, str, str]:
        """``(hypothesis, decay, blade)``: the panel the cell is drawn in."""
        return (self.hypothesis, self.decay, self.blade)

    def label(self) -> str:
        """E.g. ``"J3 x 5.43 (C_M fixed), gamma_0 45 deg, paper decay, full blade, K = 1"``."""
        k = {"unit": "K = 1", "identified": "identified K", _VARIANT_SCALING: "variant's identified K"}
        return (f"J3 x {self.j3_multiplier:.3g} ({self.hypothesis} fixed), gamma_0 {self.gamma0_deg:g} deg, "
                f"{self.decay} decay, {self.blade} blade, {k[self.scaling]}")

    # --- its trials --------------------------------------------------------------------------------
    def robot_overrides(self) -> dict[str, float]:
        """Overrides of ``data/robot.toml`` (``"section.key"``, the file's units) for this cell's
        robot, controller and plant alike; empty for Table I's ``J3``."""
        robot = _table_i()
        m = self.j3_multiplier
        if _same(m, 1.0):
            return {}
        if _same(m, variant_multiplier(robot)):
            added = robot.with_slender_body_yaw_inertia().added_inertia  # exactly the variant
        else:
            added = robot.body_inertia - m * robot.J3
        out = {"body.added_inertia": added}
        if self.hypothesis == "c4":
            out["body.moment_coef"] = m * robot.moment_coef
        return out

    def gains(self) -> dict[str, float]:
        """Backstepping gain overrides: none for the paper's decay, ``zeta_1 .. zeta_4`` x 10 else."""
        if self.decay == "paper":
            return {}
        paper = BacksteppingGains.paper()
        return {name: DECAY_FACTOR * getattr(paper, name) for name in DECAY_GAINS}

    def _common(self, duration: float | None) -> dict:
        robot = _table_i()
        bias = None if _same(self.gamma0_deg, math.degrees(robot.gamma0)) else self.gamma0_deg
        loop = {} if self.blade == "full" else {"blade": self.blade}
        overrides = self.robot_overrides()
        if bias is not None and bias_amplitude_cap(robot, bias) < math.degrees(robot.amplitude_max):
            # the amplitude bound that keeps the fin in the servo range at this bias
            overrides["fin_beat.amplitude_max_deg"] = bias_amplitude_cap(robot, bias)
        return {"duration": duration, "robot": overrides, "gamma0_deg": bias, "loop": loop}

    def specs(self, seeds, duration: float | None) -> tuple[list[TrialSpec], list[TrialSpec]]:
        """``(backstepping specs, PID specs)`` of this cell, one per seed, the default loop.

        The PID's spec carries no decay gains and ``scaling="unit"`` (it uses no model), so the
        cells that differ only in the decay or the scaling share its trials.
        """
        common = self._common(duration)
        bs = [TrialSpec("backstepping", int(s), scaling=self.scaling, gains=self.gains(), **common)
              for s in seeds]  # fmt: skip
        pid = [TrialSpec("pid", int(s), scaling="unit", **common) for s in seeds]
        return bs, pid


@dataclass(frozen=True)
class MapGrid:
    """The cells of a map: every combination of the axes, plus the identified-K reference cells.

    Attributes
    ----------
    multipliers : tuple of float
        ``J3`` multipliers ``m`` (1, the default, is Table I).
    gamma0_deg : tuple of float
        Fin biases in deg.
    hypotheses, decays, blades : tuple of str
        Subsets of :data:`HYPOTHESES`, :data:`DECAYS`, :data:`fishlab.model.BLADE_MODELS`.
    seeds : tuple of int
        The trials of each controller in each cell (trial ``i``: seed ``seeds[i]``).
    duration : float
        s per trial (claim (f) needs more than 150 s).
    references : bool
        Also the Table I cell with the identified K, and the variant cell with the variant's
        identified K when its multiplier is on the grid (paper decay, full blade, 45 deg).
    """

    multipliers: tuple = (1.0,)
    gamma0_deg: tuple = (30.0, 45.0, 60.0)
    hypotheses: tuple = HYPOTHESES
    decays: tuple = DECAYS
    blades: tuple = BLADE_MODELS
    seeds: tuple = (0, 1, 2, 3, 4)
    duration: float = 240.0
    references: bool = True

    def __post_init__(self):
        for name in ("multipliers", "gamma0_deg", "hypotheses", "decays", "blades", "seeds"):
            values = tuple(getattr(self, name))
            if not values or len(set(values)) != len(values):
                raise ValueError(f"MapGrid.{name} must be non-empty and without repeats, got {values!r}")
            object.__setattr__(self, name, values)
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"MapGrid.duration must be > 0 s, got {self.duration!r}")

    @classmethod
    def standard(cls) -> MapGrid:
        """The map of ``fishlab reproduce`` (notebook 09): ``m`` in {1, 2.5, 5.43 (the slender-body
        variant), 10, 20}, ``gamma_0`` in {30, 45, 60} deg, both hypotheses, decays and blade models,
        5 seeds of 240 s: 120 K = 1 cells (``m = 1`` drawn under both hypotheses) and 2 identified-K
        cells, 820 distinct trials (sized for 8 minutes on 2 cores)."""
        return cls(multipliers=(1.0, 2.5, variant_multiplier(), 10.0, 20.0))

    @classmethod
    def extended(cls) -> MapGrid:
        """:meth:`standard` with ``m`` in {1, 1.5, 2.5, 5.43, 10, 20}, ``gamma_0`` in {30, 37.5, 45,
        52.5, 60} deg and 10 seeds: 242 cells, 3320 distinct trials (a cluster's worth)."""
        return cls(multipliers=(1.0, 1.5, 2.5, variant_multiplier(), 10.0, 20.0),
                   gamma0_deg=(30.0, 37.5, 45.0, 52.5, 60.0), seeds=tuple(range(10)))  # fmt: skip

    @classmethod
    def tiny(cls, duration: float = 60.0) -> MapGrid:
        """Two cells (Table I and the variant, 45 deg, paper decay, full blade) with their
        identified-K references, one seed of ``duration`` s (``FISHLAB_FAST=1``)."""
        return cls(multipliers=(1.0, variant_multiplier()), gamma0_deg=(45.0,), hypotheses=("C_M",),
                   decays=("paper",), blades=("full",), seeds=(0,), duration=duration)  # fmt: skip

    def cells(self) -> list[Cell]:
        """The K = 1 cells (every combination; ``m = 1`` appears under both hypotheses, with the same
        trials), then the reference cells."""
        out = [Cell(m, h, g, d, b) for b in self.blades for d in self.decays for h in self.hypotheses
               for m in self.multipliers for g in self.gamma0_deg]  # fmt: skip
        if self.references:
            bias = math.degrees(_table_i().gamma0)
            for m, scaling in ((1.0, "identified"), (variant_multiplier(), _VARIANT_SCALING)):
                if scaling == _VARIANT_SCALING and not choose_robot().is_table_i:
                    continue  # the variant's scaling is Table I's variant's: no reference cell here
                if any(_same(m, x) for x in self.multipliers):
                    out.append(Cell(m, "C_M", bias, "paper", "full", scaling))
        return out

    def specs(self) -> list[TrialSpec]:
        """Every distinct trial of the map, in cell order."""
        seen: dict[TrialSpec, None] = {}
        for cell in self.cells():
            bs, pid = cell.specs(self.seeds, self.duration)
            seen.update(dict.fromkeys(bs + pid))
        return list(seen)

    def describe(self) -> str:
        """One line: the axes, the seeds and the number of cells and distinct trials."""
        ms = ", ".join(f"{m:.3g}" for m in self.multipliers)
        gs = ", ".join(f"{g:g}" for g in self.gamma0_deg)
        hyp = "/".join(h + " fixed" for h in self.hypotheses)
        return (f"J3 x {{{ms}}} under {hyp}, gamma_0 {{{gs}}} deg, decay {'/'.join(self.decays)}, blade "
                f"{'/'.join(self.blades)}; {len(self.seeds)} seed(s) of {self.duration:g} s per controller; "
                f"{len(self.cells())} cells, {len(self.specs())} distinct trials")


@dataclass(frozen=True)
class CellResult:
    """The claims in one cell.

    Attributes
    ----------
    cell : Cell
    trials : int
        Trials per controller.
    seeds : tuple of int
        The seeds that decide the cell (trial ``i`` of both controllers: ``seeds[i]``).
    errors : tuple of str
        The errors of trials that raised (then there are no values and no statuses).
    values : dict
        ``{claim key: (backstepping, pid)}`` (:func:`fishlab.experiment.claims.claim_values_from_rows`),
        every claim including ``"solve_time"``.
    holds : dict
        ``{claim key: bool}`` (:func:`fishlab.experiment.claims.claim_holds`).
    extras : dict
        ``{controller: {"fins_at_bound_fraction": ..., "wall_contact_s": ...}}`` means over the trials.
    """

    cell: Cell
    trials: int
    seeds: tuple = ()
    errors: tuple = ()
    values: dict = field(default_factory=dict)
    holds: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)

    def status(self, claim: str) -> str:
        """``"reproduced"``, ``"NOT reproduced"`` or ``"error"``."""
        return "error" if self.errors else status_word(self.holds[claim])


def _mean(rows, key) -> float:
    vals = [r[key] for r in rows]
    return float(sum(vals) / len(vals))


def _reduce_cell(cell: Cell, bs_rows: list[dict], pid_rows: list[dict], t_s: float) -> CellResult:
    errors = tuple(r["error"] for r in bs_rows + pid_rows if r.get("error"))
    seeds = tuple(int(r["seed"]) for r in bs_rows)
    if errors:
        return CellResult(cell, len(bs_rows), seeds, errors)
    values = claim_values_from_rows(bs_rows, pid_rows)
    holds = {key: claim_holds(key, bs, pid, t_s) for key, (bs, pid) in values.items()}
    extras = {name: {k: _mean(rows, k) for k in ("fins_at_bound_fraction", "wall_contact_s")}
              for name, rows in (("backstepping", bs_rows), ("pid", pid_rows))}  # fmt: skip
    return CellResult(cell, len(bs_rows), seeds, (), values, holds, extras)


def reduce_rows(grid: MapGrid, rows_by_spec: dict[TrialSpec, dict],
                t_s: float | None = None) -> list[CellResult]:  # fmt: skip
    """The :class:`CellResult` of every cell of ``grid`` from the rows of its trials
    (``{spec: row}``; ``t_s`` in s, default ``[timing] control_period``)."""
    t_s = ExperimentConfig.default().control_period if t_s is None else t_s
    out = []
    for cell in grid.cells():
        bs, pid = cell.specs(grid.seeds, grid.duration)
        missing = [s for s in bs + pid if s not in rows_by_spec]
        if missing:
            raise ValueError(f"reduce_rows: no row for {len(missing)} trial(s) of cell {cell.label()}")
        out.append(_reduce_cell(cell, [rows_by_spec[s] for s in bs], [rows_by_spec[s] for s in pid], t_s))
    return out


@dataclass(frozen=True)
class ClaimsMap:
    """The result of :func:`run_map`.

    Attributes
    ----------
    grid : MapGrid
    results : list of CellResult
        In the order of ``grid.cells()``.
    rows : dict
        ``{TrialSpec: sweep row}`` of every trial.
    executed, cached : int
        Trials run now / served from the cache.
    wall_time : float
        s, the whole sweep (start-up of the cluster included).
    cache_dir : Path or None
    """

    grid: MapGrid
    results: list
    rows: dict
    executed: int
    cached: int
    wall_time: float
    cache_dir: Path | None = None

    def result(self, cell: Cell) -> CellResult:
        """The result of ``cell`` (``KeyError`` when it is not on the grid)."""
        for r in self.results:
            if r.cell == cell:
                return r
        raise KeyError(cell.label())

    @property
    def map_results(self) -> list[CellResult]:
        """The K = 1 cells (the map itself, without the identified-K reference cells)."""
        return [r for r in self.results if r.cell.scaling == "unit"]

    @property
    def reference_results(self) -> list[CellResult]:
        """The identified-K reference cells."""
        return [r for r in self.results if r.cell.scaling != "unit"]

    def select(self, **fields) -> list[CellResult]:
        """The K = 1 cells whose :class:`Cell` fields equal ``fields`` (e.g. ``hypothesis="C_M",
        blade="full"``; a callable value is a predicate of the field, e.g.
        ``j3_multiplier=lambda m: m >= 5``)."""
        unknown = set(fields) - {f for f in Cell.__dataclass_fields__}
        if unknown:
            raise ValueError(f"ClaimsMap.select: unknown Cell fields {sorted(unknown)}")

        def match(cell):
            return all(v(getattr(cell, k)) if callable(v) else getattr(cell, k) == v
                       for k, v in fields.items())  # fmt: skip

        return [r for r in self.map_results if match(r.cell)]

    def share(self, claim: str, **fields) -> tuple[int, int]:
        """``(cells where claim holds, cells)`` among :meth:`select` ``(**fields)`` (cells without a
        status count as not holding)."""
        cells = self.select(**fields)
        return sum(bool(r.holds.get(claim)) and not r.errors for r in cells), len(cells)


def run_map(grid: MapGrid, scheduler=None, cache=None, progress: bool = True) -> ClaimsMap:
    """Run every distinct trial of ``grid`` with :func:`fishlab.experiment.sweep.run_sweep` and
    reduce the rows to the cells' statuses.

    ``scheduler``: as :func:`run_sweep` (None: a local dask cluster; ``"tcp://host:8786"``; a
    ``distributed.Client``; ``"serial"``). ``cache``: the sweep's cache folder (default
    ``<results>/sweeps/claims_map/``, :func:`fishlab.experiment.sweep.default_cache_dir`; False: no
    cache). A re-run serves the finished trials from the cache.
    """
    if not isinstance(grid, MapGrid):
        raise ValueError(f"run_map: grid must be a MapGrid, got {type(grid).__name__}")
    specs = grid.specs()
    folder = default_cache_dir(CACHE_NAME) if cache is None else cache
    tic = time.perf_counter()
    rows = run_sweep(specs, scheduler=scheduler, cache=folder, progress=progress, name=CACHE_NAME)
    wall = time.perf_counter() - tic
    by_spec = dict(zip(specs, rows, strict=True))
    return ClaimsMap(grid, reduce_rows(grid, by_spec), by_spec, rows.executed, rows.cached, wall,
                     rows.cache_dir)  # fmt: skip


def _facet_text(facet: tuple[str, str, str]) -> str:
    h, d, b = facet
    return f"{h} fixed, {d} decay, {b} blade"


def _reference_name(cell: Cell) -> str:
    return "Table I, identified K" if cell.scaling == "identified" else "variant, its identified K"


def summary_rows(cmap: ClaimsMap) -> list[dict]:
    """One row per claim (a, b, c, d, e, f) for the results table: in how many K = 1 cells it is
    reproduced (of those with a status), per facet, and its status in the Table I cell, the
    variant cell and the identified-K reference cells.

    Keys: ``claim`` (letter), ``key``, ``reproduced`` (count), ``cells`` (count with a status),
    ``errors`` (cells without one), ``by_facet`` (``{facet text: (reproduced, cells)}``),
    ``table_i``, ``variant`` (statuses of the K = 1 cells at the paper's decay and the full blade),
    ``references`` (``{"Table I, identified K" / "variant, its identified K": status}``),
    ``seeds`` (the seeds per controller that decide each cell).
    """
    out = []
    cells = cmap.map_results
    for key, letter in CLAIM_LETTERS.items():
        ok = [r for r in cells if not r.errors]
        by_facet: dict[str, tuple[int, int]] = {}
        for r in ok:
            text = _facet_text(r.cell.facet)
            n, total = by_facet.get(text, (0, 0))
            by_facet[text] = (n + r.holds[key], total + 1)

        def first(pred, key=key):
            found = [r for r in cells if pred(r.cell)]
            return found[0].status(key) if found else "not on the grid"

        out.append({
            "claim": letter, "key": key, "reproduced": sum(r.holds[key] for r in ok), "cells": len(ok),
            "errors": len(cells) - len(ok), "by_facet": by_facet,
            "table_i": first(lambda c: c.is_table_i and c.facet == ("C_M", "paper", "full")),
            "variant": first(lambda c: c.is_variant and c.facet == ("C_M", "paper", "full")),
            "references": {_reference_name(r.cell): r.status(key) for r in cmap.reference_results},
            "seeds": len(cmap.grid.seeds),
        })  # fmt: skip
    return out
