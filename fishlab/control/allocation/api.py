"""The public entry point of the allocation (39): :func:`allocate`."""

from __future__ import annotations

import time

from fishlab.control.allocation.baselines import solve_ga, solve_scipy
from fishlab.control.allocation.bias import solve_free_bias
from fishlab.control.allocation.fast import solve_fast
from fishlab.control.allocation.problem import (
    Allocation,
    check_seed,
    check_target,
    check_weights,
    problem_context,
)
from fishlab.control.allocation.settings import AllocationSettings
from fishlab.model import Scaling
from fishlab.params import RobotParams

__all__ = ["SOLVERS", "BIAS_MODES", "allocate"]

#: Solvers :func:`allocate` accepts.
SOLVERS = ("fast", "ga", "scipy")

#: Bias modes: the paper's fixed ``gamma_0`` and, beyond the paper, free biases.
BIAS_MODES = ("fixed", "free")


def allocate(
    v,
    robot: RobotParams,
    scaling: Scaling | None = None,
    gamma0: float | None = None,
    period: float | None = None,
    solver: str = "fast",
    weights=None,
    seed: int | None = None,
    tie_break: bool = True,
    bias: str = "fixed",
    settings: AllocationSettings | None = None,
) -> Allocation:
    """Fin parameters whose inputs best match the nominal inputs ``v``: problem (39).

    Parameters
    ----------
    v : array_like, shape (3,)
        Nominal inputs ``(v1, v2, v3)`` from the outer loop, m/s^2, m/s^2, rad/s^2.
    robot : RobotParams
        Supplies eq. (11)-(13) and the bounds ``gamma_A in [0, amplitude_max]``,
        ``zeta_f in [zeta_min, zeta_max]`` (section IV-B).
    scaling : Scaling or None
        ``K_fx, K_fy, K_m`` per fin (eq. 10, 19-21); None means ``K = 1`` exactly. Assumed
        immutable (the fast solver caches tables per scaling object).
    gamma0, period : float or None
        Fixed bias (rad) and period (s) of both fins; None: ``robot.gamma0``, ``robot.period``.
    solver : {"fast", "ga", "scipy"}
        See the module docstring. "ga" is the paper's method (pymoo GA, ``[ga]`` settings).
    weights : array_like (3,) or None
        ``(Q_x, Q_y, Q_w)``; None: section IV-B values (700, 690, 640000) from the data file.
    seed : int or None
        Seed of the stochastic solvers ("ga", "scipy"); None: ``[ga] seed`` (0). "fast" is
        deterministic and ignores it.
    tie_break : bool
        True (default): among the solutions whose cost is within the band ``[tie_break]`` of
        ``data/allocation.toml`` of the least cost, the one of least ``gamma_AR^2 + gamma_AL^2``
        (decision 8; "fast" and "ga"). False: the minimiser itself.
    bias : {"fixed", "free"}
        "fixed" (default): the paper's problem, ``gamma_0`` fixed. "free" (BEYOND THE PAPER,
        :mod:`fishlab.control.allocation.bias`): the biases ``gamma_0R, gamma_0L`` are decision
        variables too (each sweep inside the servo range), with the untruncated averaged forces
        and K = 1 (``scaling`` must be None); its own solver (``solver`` must be "fast"); the
        result carries ``gamma0R``, ``gamma0L``.
    settings : AllocationSettings or None
        The solvers' settings; None: :meth:`AllocationSettings.default` (``data/allocation.toml``).
        E.g. ``AllocationSettings.default().with_overrides({"tie_break.rel_tol": 0.05})`` for
        another tie-break band.

    Returns
    -------
    Allocation
        Amplitudes (rad), ``zeta_f``, the cost (39), the realised inputs u (eq. 19-21, from
        :func:`fishlab.model.fin_inputs` of the returned beats) and the solve time (s).

    Raises
    ------
    ValueError
        If ``v`` is not 3 finite numbers, or another argument is invalid.
    """
    t_start = time.perf_counter()
    v = check_target(v)
    settings = AllocationSettings.default() if settings is None else settings
    if not isinstance(settings, AllocationSettings):
        raise ValueError(f"allocate: settings must be an AllocationSettings, got {type(settings).__name__}")
    w = check_weights(weights, settings)
    if solver not in SOLVERS:
        raise ValueError(f"allocate: solver must be one of {SOLVERS}, got {solver!r}")
    if bias not in BIAS_MODES:
        raise ValueError(f"allocate: bias must be one of {BIAS_MODES}, got {bias!r}")
    ctx = problem_context(robot, scaling, robot.gamma0 if gamma0 is None else gamma0,
                          robot.period if period is None else period)  # fmt: skip
    if bias == "free":
        if solver != "fast":
            raise ValueError("allocate(bias='free') has its own solver; leave solver='fast'")
        return solve_free_bias(ctx, v, w, settings, t_start, tie_break)
    if solver == "fast":
        return solve_fast(ctx, v, w, settings, t_start, tie_break)
    seed = check_seed(seed, settings)
    if solver == "ga":
        return solve_ga(ctx, v, w, settings, seed, t_start, tie_break)
    return solve_scipy(ctx, v, w, settings, seed, t_start)
