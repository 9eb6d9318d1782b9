"""Every Markdown table fishlab writes, built on one helper, :func:`rows_markdown`.

The pipelines return rows (dicts of numbers and strings); this module turns them into the tables
the notebooks save under ``results/tables/`` and :mod:`fishlab.reproduce` collects into
``results/summary.md``:

* :func:`table1_markdown` — Table I and the derived constants of eq. (7)-(8);
* :func:`identification_markdown` — both identification stages (notebook 03, ``python -m
  fishlab.identification``);
* :func:`summary_markdown`, :func:`claims_markdown`, :func:`robustness_markdown`,
  :func:`ablation_markdown` — section IV-B's claims, the robustness studies and the loop
  ablation (notebook 06);
* :func:`zn_markdown` — the paper's PID gains against Ziegler-Nichols (notebook 05);
* :func:`comparison_markdown` — the slender-body yaw variant's comparison, and
  :func:`scaling_statistics_markdown` — fit statistics of scaling files (notebook 08);
* :func:`claims_map_markdown` — where each claim holds over the claims map (notebook 09).

May import: the core, the pipelines and :mod:`fishlab.experiment` (tables only; no figures).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from fishlab.metrics import METRIC_KEYS
from fishlab.params import RobotParams, data_path

__all__ = [
    "ablation_markdown",
    "claims_map_markdown",
    "claims_markdown",
    "comparison_markdown",
    "fit_table_markdown",
    "identification_markdown",
    "robustness_markdown",
    "rows_markdown",
    "scaling_statistics_markdown",
    "summary_markdown",
    "table1_markdown",
    "zn_markdown",
]


def _cell(value, fmt) -> str:
    if callable(fmt):
        text = fmt(value)
    elif fmt is not None:
        text = format(value, fmt)
    elif isinstance(value, float):
        text = format(value, ".4g")
    else:
        text = str(value)
    return str(text).replace("|", "\\|").replace("\n", " ")


def rows_markdown(
    rows: Sequence[Mapping],
    columns: Sequence[str] | Mapping[str, str] | None = None,
    title: str | None = None,
    formats: Mapping[str, str | Callable] | None = None,
) -> str:
    """A Markdown table with one line per row.

    Parameters
    ----------
    rows : sequence of mappings
        ``{column key: value}``; every row must have every column shown.
    columns : sequence of keys or mapping ``{key: header}``, optional
        The columns in order (default: the first row's keys); a mapping gives each its header
        text (default: the key itself).
    title : str, optional
        Written above the table as a ``### title`` heading.
    formats : mapping ``{key: format spec or callable}``, optional
        A spec for :func:`format` (e.g. ``".3f"``) or a function of the value returning the cell
        text. Without one, floats are written ``.4g`` and everything else with :class:`str`.

    Returns
    -------
    str
        The table (a ``|`` in a cell is escaped), ending with a newline.
    """
    if columns is None:
        if not rows:
            raise ValueError("rows_markdown: no rows and no columns")
        columns = list(rows[0])
    headers = dict(columns) if isinstance(columns, Mapping) else {key: key for key in columns}
    if not headers:
        raise ValueError("rows_markdown: no columns")
    formats = {} if formats is None else dict(formats)
    unknown = set(formats) - set(headers)
    if unknown:
        raise ValueError(f"rows_markdown: formats for columns not shown: {sorted(unknown)}")
    lines = [f"### {title}", ""] if title else []
    lines.append("| " + " | ".join(_cell(h, None) for h in headers.values()) + " |")
    lines.append("|" + "---|" * len(headers))
    for i, row in enumerate(rows):
        missing = [key for key in headers if key not in row]
        if missing:
            raise KeyError(f"rows_markdown: row {i} has no {missing}")
        lines.append("| " + " | ".join(_cell(row[key], formats.get(key)) for key in headers) + " |")
    return "\n".join(lines) + "\n"


# --- Table I ----------------------------------------------------------------------------------
def table1_markdown(robot: RobotParams | None = None) -> str:
    """Table I (as loaded from ``data/robot.toml``), or the parameters of ``robot`` (titled with its
    file), and the derived constants of eq. (7)-(8), SI units (angles in degrees)."""
    r = RobotParams.paper() if robot is None else robot
    rows = [
        ("Body length", r.body_length, "m"),
        ("Body height", r.body_height, "m"),
        ('Fin offset C_p ("body width")', r.fin_offset, "m"),
        ("Mass m_b", r.body_mass, "kg"),
        ("Inertia J_bz", r.body_inertia, "kg m^2"),
        ("-m_ax", -r.added_mass_x, "kg"),
        ("-m_ay", -r.added_mass_y, "kg"),
        ("-J_az", -r.added_inertia, "kg m^2 (paper prints kg/m^2)"),
        ("Wetted surface area S_A", r.wetted_area, "m^2"),
        ("Drag coef. C_D", r.drag_coef, "-"),
        ("Lift coef. C_L", r.lift_coef, "-"),
        ("Moment coef. C_M", r.moment_coef, "kg m^2 (paper prints kg/m^2)"),
        ("Fin length S_p", r.fin_span, "m"),
        ("Fin height D_p", r.fin_chord, "m"),
        ("Fin mass m_pf", r.fin_mass, "kg"),
        ("Effective mass m_p", r.fin_effective_mass, "kg"),
        ("Water density rho", r.water_density, "kg/m^3"),
        ("lambda", r.normal_force_coef, "-"),
    ]
    derived = [
        ("m1 = m_b - m_ax", r.m1, "kg"),
        ("m2 = m_b - m_ay", r.m2, "kg"),
        ("J3 = J_bz - J_az", r.J3, "kg m^2"),
        ("c1 = rho S_A C_D / 2", r.c1, "kg/m"),
        ("c2 = rho S_A C_L / 2", r.c2, "kg/m"),
        ("c4 = C_M / J3", r.c4, "-"),
        ("gamma_0 (chosen, docs/design.md decision 5)", math.degrees(r.gamma0), "deg"),
        ("T_p", r.period, "s"),
        ("gamma_A range", f"[0, {math.degrees(r.amplitude_max):g}]", "deg"),
        ("zeta_f range", f"[{r.zeta_min:.4g}, {r.zeta_max:g}]", "-"),
    ]

    def value(v):
        return v if isinstance(v, str) else format(v, ".6g")

    def table(items, first):
        rows_ = [{"name": n, "value": v, "unit": u} for n, v, u in items]
        columns = {"name": first, "value": "value", "unit": "unit"}
        return rows_markdown(rows_, columns, formats={"value": value})

    shipped = Path(r.source).resolve() == data_path("robot.toml").resolve()
    title = f"## Model parameters ({r.source})"
    if shipped:
        title = "## Table I: model parameters (data/robot.toml)"
    return (
        title + "\n\n"
        + table(rows, "parameter")
        + "\n### Derived (eq. 7-8) and fixed fin-beat parameters\n\n"
        + table(derived, "quantity")
    )


# --- identification (notebook 03) -------------------------------------------------------------
def identification_markdown(result, truth: Mapping[str, float] | None = None) -> str:
    """Both stages' estimates and bootstrap intervals of an
    :class:`~fishlab.identification.identify.IdentificationResult` (rows of its
    :meth:`~fishlab.identification.identify.IdentificationResult.summary_rows`); the columns ``true``
    and the relative errors only when ``truth`` is given (a simulated log's
    ``true_parameters``; a real robot's log has none)."""

    def interval(ci):
        return f"[{ci[0]:.4g}, {ci[1]:.4g}]"

    def percent(e):
        return f"{100 * e:+.1f} %"

    columns = {"parameter": "parameter", "stage1": "stage 1 (EHGO + lstsq)", "stage1_ci": "stage-1 CI",
               "stage2": "stage 2 (output error)", "stage2_ci": "stage-2 CI"}  # fmt: skip
    formats = {"stage1_ci": interval, "stage2_ci": interval}
    if truth is not None:
        columns |= {"true": "true", "stage1_error": "stage-1 error", "stage2_error": "stage-2 error"}
        formats |= {"stage1_error": percent, "stage2_error": percent}
    return rows_markdown(result.summary_rows(truth), columns, formats=formats)


# --- section IV-B claims and robustness (notebook 06) ------------------------------------------
def _scaling_text(trial) -> str:
    """The scaling a trial's controller used; the PID uses none (no model)."""
    return "none (PID uses no model)" if trial.info.get("scaling_kind") == "none" else trial.scaling


def _robot_text(trial) -> str:
    """The robot file a trial's plant ran (``data/robot.toml`` for the shipped one; the path else),
    from the trial itself (``Trial.info["plant_robot"].source``)."""
    robot = trial.info.get("plant_robot") or trial.info.get("robot")
    source = getattr(robot, "source", "?")
    try:
        return Path(source).resolve().relative_to(data_path("robot.toml").resolve().parent.parent).as_posix()
    except (ValueError, OSError):
        return source


def summary_markdown(experiments: Mapping) -> str:
    """Markdown table of :meth:`fishlab.experiment.simulation.Experiment.summary` for several
    labelled experiments ``{label: Experiment}``, with the robot file and the scaling each
    controller's trials ran with (read from the trials)."""
    rows = []
    for label, exp in experiments.items():
        for name, row in exp.summary().items():
            rows.append({"experiment": label, "controller": name, "trials": len(exp.trials[name]), **row,
                         "robot": _robot_text(exp.trials[name][0]),
                         "scaling": _scaling_text(exp.trials[name][0])})  # fmt: skip
    columns = ["experiment", "controller", "trials", *METRIC_KEYS, "robot", "scaling"]
    return rows_markdown(rows, columns, formats=dict.fromkeys(METRIC_KEYS, ".4g"))


def claims_markdown(claims: Mapping, experiments: Mapping, notes: str = "") -> str:
    """The results table of notebook 06: every claim (:func:`fishlab.experiment.claims.paper_claims`)
    beside the simulated values, then the summaries (``{label: Experiment}``)."""
    lines = ["## Section IV-B: the paper's claims in simulation (notebook 06)", ""]
    if notes:
        lines += [notes, ""]
    rows = [{"statement": c.statement, "paper": c.paper, "criterion": c.criterion,
             "backstepping": f"{c.backstepping:.4g} {c.unit}", "pid": f"{c.pid:.4g} {c.unit}",
             "status": c.status, "reason": c.reason, "ablation": c.ablation}
            for c in claims.values()]  # fmt: skip
    columns = {"statement": "claim (paper)", "paper": "paper", "criterion": "criterion",
               "backstepping": "backstepping", "pid": "PID", "status": "status",
               "reason": "reason"}  # fmt: skip
    if any(c.ablation for c in claims.values()):
        columns["ablation"] = "loop ablation"
    lines.append(rows_markdown(rows, columns))
    lines += ["### Summary (means over trials; errors on the true trajectory)", ""]
    lines.append(summary_markdown(experiments))
    return "\n".join(lines)


def robustness_markdown(rows: Sequence[Mapping], title: str) -> str:
    """Markdown table of the robustness rows (:func:`fishlab.experiment.robustness.run_robustness`,
    :func:`fishlab.experiment.claims.run_cases`): means over the trials, with ``+- std`` (sample
    standard deviation over the seeds) where a row carries a finite ``<key>_std``."""
    def spread(fmt, scale=1.0, unit=""):
        def cell(pair):
            mean, std = pair
            text = f"{scale * mean:{fmt}}{unit}"
            return text + (f" +- {scale * std:{fmt}}{unit}" if std is not None and math.isfinite(std) else "")
        return cell

    keys = ("position_error_m", "orientation_error_deg", "steady_state_deg", "effort", "saturated")
    table = [{**r, "trials_x_s": f"{r['trials']} x {r['duration']:.0f}",
              **{k: (r[k], r.get(f"{k}_std")) for k in keys}} for r in rows]  # fmt: skip
    columns = {"case": "case", "controller": "controller", "trials_x_s": "trials x s",
               "position_error_m": "position (m)", "orientation_error_deg": "angle (deg)",
               "steady_state_deg": "steady angle (deg)", "effort": "effort (rad s)",
               "saturated": "saturated steps"}  # fmt: skip
    formats = {"position_error_m": spread(".3f"), "orientation_error_deg": spread(".1f"),
               "steady_state_deg": spread(".1f"), "effort": spread(".1f"),
               "saturated": spread(".0f", 100.0, " %")}  # fmt: skip
    return rows_markdown(table, columns, title=title, formats=formats)


def ablation_markdown(rows: Sequence[Mapping], title: str) -> str:
    """Markdown table of :func:`fishlab.experiment.ablation.ablation_table_rows` (notebook 06's
    loop ablation): the robustness table's columns, then the time at the walls (s) and the share
    of the time outside the tank."""
    table = [{**r, "trials_x_s": f"{r['trials']} x {r['duration']:.0f}"} for r in rows]
    columns = {"case": "loop", "controller": "controller", "trials_x_s": "trials x s",
               "position_error_m": "position (m)", "orientation_error_deg": "angle (deg)",
               "steady_state_deg": "steady angle (deg)", "effort": "effort (rad s)",
               "saturated": "fins at the bound", "wall_contact_s": "at the walls (s)",
               "outside_tank": "outside the tank"}  # fmt: skip
    formats = {"position_error_m": ".3f", "orientation_error_deg": ".1f", "steady_state_deg": ".1f",
               "effort": ".1f", "saturated": lambda s: f"{100 * s:.0f} %", "wall_contact_s": ".1f",
               "outside_tank": lambda s: f"{100 * s:.0f} %"}  # fmt: skip
    return rows_markdown(table, columns, title=title, formats=formats)


# --- yaw-authority variant (notebook 08) --------------------------------------------------------
def comparison_markdown(rows: Sequence[Mapping], title: str) -> str:
    """Markdown table of :func:`fishlab.experiment.yaw.comparison_rows` (errors as mean +- std
    over time)."""
    table = [{**r, "position": f"{r['position_error_m']:.3f} +- {r['position_error_std_m']:.3f}",
              "orientation": f"{r['orientation_error_deg']:.1f} +- {r['orientation_error_std_deg']:.1f}"}
             for r in rows]  # fmt: skip
    columns = {"controller": "controller", "scaling": "scaling", "trials": "trials",
               "position": "position error (m)", "orientation": "orientation error (deg)",
               "steady_state_orientation_error_deg": "steady-state orientation (deg)",
               "effort": "effort (rad s)", "solve_time_s": "solve time (ms)"}  # fmt: skip
    formats = {"steady_state_orientation_error_deg": ".1f", "effort": ".1f",
               "solve_time_s": lambda s: f"{1e3 * s:.2f}"}  # fmt: skip
    return rows_markdown(table, columns, title=title, formats=formats)


# --- PID gains (notebook 05) -------------------------------------------------------------------
def zn_markdown(comparison) -> str:
    """The paper's PID gains beside the Ziegler-Nichols gains of the linear model
    (:class:`fishlab.control.pid_analysis.ZNComparison`), one row per gain."""
    columns = {"gain": "gain", "unit": "unit", "paper": "paper", "zn": "Ziegler-Nichols (this model)",
               "ratio": "paper / ZN"}  # fmt: skip
    return rows_markdown(comparison.rows(), columns, formats={"paper": ".4g", "zn": ".4g", "ratio": ".3g"})


def fit_table_markdown(stats: dict[str, dict[str, float]]) -> str:
    """Markdown table of :func:`fishlab.scaling.evaluate_fit` results, one column per named set
    (a statistic absent from a set, see ``evaluate_fit``, is ``n/a``)."""
    from fishlab.scaling import COMPONENTS

    keys = [f"{c}_{m}" for c in COMPONENTS for m in ("r2", "rms")]
    keys += ["speed_nrmse", "omega_nrmse", "omega_rms", "n_runs"]
    names = list(stats)

    def text(key, value) -> str:
        return "n/a" if value is None else f"{int(value)}" if key == "n_runs" else f"{value:.4g}"

    rows = [{"statistic": key} | {f"set{i}": text(key, stats[n].get(key)) for i, n in enumerate(names)}
            for key in keys]  # fmt: skip
    return rows_markdown(rows, {"statistic": "statistic"} | {f"set{i}": n for i, n in enumerate(names)})


def scaling_statistics_markdown(stats: Mapping, keys: Sequence[str]) -> str:
    """One row per statistic in ``keys``, one column per (file, part) of ``stats`` =
    ``{label: fishlab.experiment.yaw.scaling_statistics(file)}`` (parts ``train``, ``heldout``)."""
    parts = (("train", "train"), ("heldout", "held out"))
    columns = {"statistic": "statistic"} | {f"{n}/{p}": f"{n} ({shown})" for n in stats for p, shown in parts}
    rows = [{"statistic": key} | {f"{n}/{p}": stats[n][p][key] for n in stats for p, _ in parts}
            for key in keys]  # fmt: skip
    return rows_markdown(rows, columns, formats=dict.fromkeys(list(columns)[1:], ".3g"))


# --- the claims map (notebook 09) ----------------------------------------------------------------
def claims_map_markdown(summary: Sequence[Mapping], results: Sequence, notes: str = "") -> str:
    """The results of notebook 09: one row per claim
    (:func:`fishlab.experiment.claims_map.summary_rows`: in how many K = 1 cells it is reproduced,
    per facet, and its status in the Table I, variant and identified-K cells), then one row per
    cell (:class:`fishlab.experiment.claims_map.CellResult`: each claim's status and its
    backstepping / PID values)."""
    lines = ["## Beyond the paper: the claims map (notebook 09)", ""]
    if notes:
        lines += [notes, ""]
    rows = []
    for r in summary:
        facets = "; ".join(f"{facet}: {n}/{total}" for facet, (n, total) in r["by_facet"].items())
        refs = "; ".join(f"{label}: {status}" for label, status in r["references"].items())
        rows.append({**r, "count": f"{r['reproduced']}/{r['cells']}" + (f" ({r['errors']} with errors)"
                                                                          if r["errors"] else ""),
                     "facets": facets, "refs": refs})  # fmt: skip
    columns = {"claim": "claim", "key": "key", "count": "reproduced in (K = 1 cells)",
               "table_i": "Table I cell (K = 1)", "variant": "variant cell (K = 1)",
               "refs": "identified-K cells", "facets": "per facet (C_M/c4 fixed, decay, blade)"}  # fmt: skip
    lines.append(rows_markdown(rows, columns, title="Each claim over the map"))
    lines.append("")
    cell_rows = []
    for res in results:
        row = {"cell": res.cell.label(), "trials": res.trials}
        for key, (bs, pid) in (res.values or {}).items():
            mark = "yes" if res.holds[key] else "no"
            row[key] = f"{mark} ({bs:.3g} / {pid:.3g})"
        if res.errors:
            row |= dict.fromkeys(("position_score", "orientation_score", "steady_state", "effort",
                                  "solve_time", "heading_steps"), "error")  # fmt: skip
        cell_rows.append(row)
    columns = {"cell": "cell", "trials": "trials per controller",
               "position_score": "(a) position (m)", "orientation_score": "(b) orientation (deg)",
               "steady_state": "(c) steady state (deg)", "effort": "(d) effort (rad s)",
               "solve_time": "(e) solve time (s)", "heading_steps": "(f) t >= 150 s (deg)"}  # fmt: skip
    lines.append(rows_markdown(cell_rows, columns,
                               title="Every cell: reproduced? (backstepping / PID, means over the trials)"))
    return "\n".join(lines)
