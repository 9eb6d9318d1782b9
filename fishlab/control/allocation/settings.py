"""Settings of the allocation (39): ``data/allocation.toml`` read into a frozen, validated dataclass."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from fishlab.config import Bound, check_bounds, schema_keys
from fishlab.params import ParameterError, data_path, load_toml_table

__all__ = ["AllocationSettings", "MAX_TIE_REL_TOL"]

# --- settings (data/allocation.toml) ---------------------------------------------------------
_SCHEMA = {
    "weights": {"q_x": "q_x", "q_y": "q_y", "q_w": "q_w"},
    "ga": {
        "population_size": "ga_population_size",
        "generations": "ga_generations",
        "seed": "ga_seed",
        "crossover_eta": "ga_crossover_eta",
        "crossover_prob": "ga_crossover_prob",
        "mutation_eta": "ga_mutation_eta",
    },
    "fast": {
        "n_zeta": "fast_n_zeta",
        "n_amplitude": "fast_n_amplitude",
        "n_polish": "fast_n_polish",
        "n_extra": "fast_n_extra",
        "max_iter": "fast_max_iter",
        "inner_iter": "fast_inner_iter",
        "profile_iter": "fast_profile_iter",
        "zeta_tol": "fast_zeta_tol",
        "n_correction": "fast_n_correction",
        "n_zeta_scaled": "fast_n_zeta_scaled",
        "n_amplitude_scaled": "fast_n_amplitude_scaled",
    },
    "reference": {
        "n_zeta": "ref_n_zeta",
        "n_amplitude": "ref_n_amplitude",
        "n_polish": "ref_n_polish",
        "n_model_scaled": "ref_n_model_scaled",
    },
    "scipy": {"popsize": "scipy_popsize", "maxiter": "scipy_maxiter", "tol": "scipy_tol"},
    "tie_break": {
        "rel_tol": "tie_rel_tol",
        "abs_tol": "tie_abs_tol",
        "n_starts": "tie_n_starts",
        "max_iter": "tie_max_iter",
        "floor_level": "tie_floor_level",
    },
}
_SOURCE = {name: (sec, key) for sec, keys in _SCHEMA.items() for key, name in keys.items()}
# integer fields and their smallest allowed value
_INTEGERS = {
    "ga_population_size": 4, "ga_generations": 1, "ga_seed": 0,
    "fast_n_zeta": 3, "fast_n_amplitude": 3, "fast_n_polish": 1, "fast_max_iter": 1,
    "fast_inner_iter": 1, "fast_n_correction": 0, "fast_n_extra": 0, "fast_profile_iter": 1,
    "fast_n_zeta_scaled": 3, "fast_n_amplitude_scaled": 3,
    "ref_n_model_scaled": 3,
    "ref_n_zeta": 3, "ref_n_amplitude": 3, "ref_n_polish": 1,
    "scipy_popsize": 2, "scipy_maxiter": 1,
    "tie_n_starts": 0, "tie_max_iter": 1,
}  # fmt: skip
# bounds of the tie-break band (decision 8, docs/design/allocation.md): beyond 10 % of the cost the
# band no longer holds "nearly equal" optima of (39)
#: The widest tie-break band the settings allow: ``rel_tol <= MAX_TIE_REL_TOL``.
MAX_TIE_REL_TOL = 0.1
_TIE_BOUNDS = {"tie_rel_tol": (0.0, MAX_TIE_REL_TOL), "tie_abs_tol": (0.0, 1e-3),
               "tie_floor_level": (0.0, 1.0)}  # fmt: skip

# Plausibility bounds (checked by from_toml after __post_init__): grid sizes, iteration counts and
# populations that a solve within t_s can afford, positive weights and tolerances.
_BOUNDS = {
    **{k: Bound(0, 1e9, lo_open=True) for k in ("q_x", "q_y", "q_w")},
    "ga_population_size": Bound(4, 10000, integer=True), "ga_generations": Bound(1, 100000, integer=True),
    "ga_seed": Bound(0, 2**63, integer=True), "ga_crossover_eta": Bound(0, 1000, lo_open=True),
    "ga_crossover_prob": Bound(0, 1), "ga_mutation_eta": Bound(0, 1000, lo_open=True),
    **{k: Bound(3, 1001, integer=True) for k in ("fast_n_zeta", "fast_n_amplitude", "fast_n_zeta_scaled",
                                                   "fast_n_amplitude_scaled", "ref_n_zeta", "ref_n_amplitude",
                                                   "ref_n_model_scaled")},
    **{k: Bound(1, 100, integer=True) for k in ("fast_n_polish", "ref_n_polish")},
    **{k: Bound(0, 100, integer=True) for k in ("fast_n_extra", "fast_n_correction")},
    **{k: Bound(1, 10000, integer=True) for k in ("fast_max_iter", "fast_inner_iter", "fast_profile_iter")},
    "fast_zeta_tol": Bound(0, 1, lo_open=True), "scipy_popsize": Bound(2, 1000, integer=True),
    "scipy_maxiter": Bound(1, 100000, integer=True), "scipy_tol": Bound(0, 1, lo_open=True),
    "tie_n_starts": Bound(0, 100, integer=True), "tie_max_iter": Bound(1, 10000, integer=True),
}  # fmt: skip


@dataclass(frozen=True)
class AllocationSettings:
    """Weights and solver settings of the allocation (``data/allocation.toml``), validated.

    Attributes
    ----------
    q_x, q_y, q_w : float
        Weights of (39) (section IV-B; ``Q_w`` printed "Q_z").
    ga_* : GA population size, generations, default seed, SBX eta and probability, PM eta.
    fast_* : grid sizes (zeta nodes, amplitude nodes per fin), polished minima, LM iterations.
    ref_* : grid sizes and polished minima of :func:`exhaustive_reference`.
    scipy_* : ``differential_evolution`` popsize, maxiter, tol.
    tie_rel_tol, tie_abs_tol : float
        The tie-break band (decision 8): solutions with cost ``<= (1 + tie_rel_tol) J_min +
        tie_abs_tol`` count as optimal and the least amplitude ``gamma_AR^2 + gamma_AL^2`` among
        them is returned (both 0: no tie-break, the minimiser itself).
    tie_n_starts, tie_max_iter : int
        Other starts besides the minimiser (fast: zeta-profile runs inside the band; GA:
        population members inside it), iterations of the final 3-D refinement.
    tie_floor_level : float
        Share of the band the walk along the valley floor may use (the rest is left to the
        final 3-D refinement), in [0, 1].
    source : str, the file the values came from.
    """

    q_x: float
    q_y: float
    q_w: float
    ga_population_size: int
    ga_generations: int
    ga_seed: int
    ga_crossover_eta: float
    ga_crossover_prob: float
    ga_mutation_eta: float
    fast_n_zeta: int
    fast_n_amplitude: int
    fast_n_polish: int
    fast_n_extra: int
    fast_max_iter: int
    fast_inner_iter: int
    fast_profile_iter: int
    fast_zeta_tol: float
    fast_n_correction: int
    fast_n_zeta_scaled: int
    fast_n_amplitude_scaled: int
    ref_n_zeta: int
    ref_n_amplitude: int
    ref_n_polish: int
    ref_n_model_scaled: int
    scipy_popsize: int
    scipy_maxiter: int
    scipy_tol: float
    tie_rel_tol: float
    tie_abs_tol: float
    tie_n_starts: int
    tie_max_iter: int
    tie_floor_level: float
    source: str = "<AllocationSettings>"

    def __post_init__(self):
        def fail(name, value, bound):
            sec, key = _SOURCE[name]
            raise ParameterError(f"{self.source}: [{sec}] {key} = {value!r} {bound}")

        for f in fields(self):
            if f.name == "source":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                fail(f.name, value, "must be a finite number")
            if f.name in _INTEGERS:
                if value != int(value):
                    fail(f.name, value, "must be an integer")
                if value < _INTEGERS[f.name]:
                    fail(f.name, value, f"must be >= {_INTEGERS[f.name]}")
                object.__setattr__(self, f.name, int(value))
        for name in (
            "q_x",
            "q_y",
            "q_w",
            "ga_crossover_eta",
            "ga_mutation_eta",
            "scipy_tol",
            "fast_zeta_tol",
        ):
            if getattr(self, name) <= 0:
                fail(name, getattr(self, name), "must be > 0")
        if not 0.0 <= self.ga_crossover_prob <= 1.0:
            fail("ga_crossover_prob", self.ga_crossover_prob, "must be in [0, 1]")
        for name, (low, high) in _TIE_BOUNDS.items():
            if not low <= getattr(self, name) <= high:
                fail(name, getattr(self, name), f"must be in [{low:g}, {high:g}]")

    @classmethod
    def from_toml(cls, path) -> AllocationSettings:
        """Load a file laid out like ``data/allocation.toml``."""
        values = load_toml_table(path, _SCHEMA)
        settings = cls(**values, source=str(path))
        check_bounds(path, values, _BOUNDS, schema_keys(_SCHEMA))
        return settings

    @classmethod
    def default(cls) -> AllocationSettings:
        """The shipped settings (``data/allocation.toml``; weights from section IV-B), cached."""
        global _DEFAULT_SETTINGS
        if _DEFAULT_SETTINGS is None:
            _DEFAULT_SETTINGS = cls.from_toml(data_path("allocation.toml"))
        return _DEFAULT_SETTINGS

    def with_overrides(self, overrides) -> AllocationSettings:
        """A validated copy with some values changed: ``{"section.key": value}`` in the file's
        layout, e.g. ``{"tie_break.rel_tol": 0.05}`` (``data/allocation.toml``). An unknown key or a
        value outside its bound raises ``ParameterError`` naming it."""
        by_key = {f"{sec}.{key}": name for name, (sec, key) in _SOURCE.items()}
        changes = {}
        for key, value in dict(overrides).items():
            if key not in by_key:
                raise ParameterError(f"{self.source}: unknown override {key!r} "
                                     f"(keys: {', '.join(sorted(by_key))})")  # fmt: skip
            changes[by_key[key]] = value
        if not changes:
            return self
        shown = ", ".join(f"{k} = {v!r}" for k, v in dict(overrides).items())
        settings = replace(self, **changes, source=f"{self.source} with {shown}")
        check_bounds(settings.source, {f.name: getattr(settings, f.name) for f in fields(settings)
                                       if f.name in _BOUNDS}, _BOUNDS, schema_keys(_SCHEMA))  # fmt: skip
        return settings

    @property
    def weights(self) -> np.ndarray:
        """``(Q_x, Q_y, Q_w)`` as an array."""
        return np.array([self.q_x, self.q_y, self.q_w])


_DEFAULT_SETTINGS: AllocationSettings | None = None

