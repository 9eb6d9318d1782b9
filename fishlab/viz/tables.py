"""Every Markdown table fishlab writes, built on one helper, :func:`rows_markdown`.

The pipelines return rows (dicts of numbers and strings); this module turns them into the tables
the notebooks save under ``results/tables/`` and :mod:`fishlab.reproduce` collects into
``results/summary.md``:

* :func:`table1_markdown` — Table I and the derived constants of eq. (7)-(8);
* :func:`identification_markdown` — both identification stages (notebook 03, ``python -m
  fishlab.identification``);
* :func:`summary_markdown`, :func:`claims_markdown`, :func:`robustness_markdown`,
  :func:`ablation_markdown` — section IV-B's claims, the robustness studies and the loop
  ablation (notebook 06); :func:`uncertainty_claims_markdown`, :func:`ablation_status_markdown`,
  :func:`tie_break_markdown` — the claims decided with their uncertainty on two seed blocks, the
  ablation's statuses and the tie-break band's sweep (notebook 06);
* :func:`zn_markdown` — the paper's PID gains against Ziegler-Nichols (notebook 05);
* :func:`comparison_markdown` — the slender-body yaw variant's comparison, and
  :func:`scaling_statistics_markdown` — fit statistics of scaling files (notebook 08);
* :func:`claims_map_markdown` — where each claim holds over the claims map (notebook 09);
* the README's generated blocks (:func:`save_readme_block`, written by the notebooks under
  ``results/readme/`` and copied into ``README.md`` by :mod:`fishlab.publish`):
  :func:`readme_claims_markdown`, :func:`readme_ablation_markdown`,
  :func:`readme_references_markdown` (notebook 06), :func:`readme_claims_map_markdown`
  (notebook 09), each under a :func:`run_caption`.
* :func:`sensitivity_metrics_markdown`, :func:`sensitivity_growth_markdown`,
  :func:`sensitivity_spread_markdown` — a 1e-12 m change of the initial state, its growth and what
  it means for the spread over seeds (notebook 10).

May import: the core, the pipelines and :mod:`fishlab.experiment` (tables only; no figures).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from fishlab.metrics import METRIC_KEYS
from fishlab.params import RobotParams, data_path

__all__ = [
    "CLAIM_SHORT_NAMES",
    "README_BLOCK_DIR",
    "ablation_markdown",
    "claims_map_markdown",
    "claims_markdown",
    "comparison_markdown",
    "fit_table_markdown",
    "identification_markdown",
    "position_losses",
    "readme_ablation_markdown",
    "readme_block_path",
    "readme_claims_map_markdown",
    "readme_claims_markdown",
    "readme_references_markdown",
    "robustness_markdown",
    "rows_markdown",
    "run_caption",
    "save_readme_block",
    "scaling_statistics_markdown",
    "sensitivity_growth_markdown",
    "sensitivity_metrics_markdown",
    "sensitivity_spread_markdown",
    "summary_markdown",
    "table1_markdown",
    "zn_markdown",
    "uncertainty_claims_markdown",
    "ablation_status_markdown",
    "tie_break_markdown",
    "block_summary_markdown",
    "claims_conclusions_markdown",
    "tie_break_conclusions_markdown",
    "claims_map_conclusions_markdown",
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


#: Claim letters in notebook 06's order (column headers of the status tables).
_LETTERS = {"position_score": "(a) position", "orientation_score": "(b) orientation",
            "steady_state": "(c) steady state", "effort": "(d) effort", "solve_time": "(e) solve time",
            "heading_steps": "(f) t >= 150 s"}  # fmt: skip


def _mean_sd(mean: float, sd: float, unit: str) -> str:
    fmt = ".3g"
    return f"{mean:{fmt}} +- {sd:{fmt}} {unit}" if math.isfinite(sd) else f"{mean:{fmt}} {unit}"


def uncertainty_claims_markdown(claims: Mapping, study, notes: str = "") -> str:
    """The claims table of notebook 06, decided with their uncertainty: per claim (``claims``:
    :func:`fishlab.experiment.claims.paper_claims` with block A's decisions; ``study``:
    :class:`fishlab.experiment.claims_study.ClaimsStudy`) backstepping's and PID's mean +- sample
    std over block A, the bootstrap CI(s) of block A, the status of block A and of block B, the
    probabilities of the paper's 5-trial blocks (point rule) of block A, the reason of a claim
    that is not reproduced and the ablation's account; then whether the blocks agree."""
    a, b, pa = study.decisions_a, study.decisions_b, study.probabilities_a
    lines = ["## Section IV-B: the paper's claims in simulation (notebook 06)", ""]
    if notes:
        lines += [notes, ""]
    rows = []
    for key, c in claims.items():
        d = a[key]
        p = pa.probabilities[key]
        rows.append({"statement": c.statement, "paper": c.paper, "criterion": c.criterion,
                     "bs": _mean_sd(d.backstepping_mean, d.backstepping_sd, d.unit),
                     "pid": _mean_sd(d.pid_mean, d.pid_sd, d.unit), "ci": d.interval_text(),
                     "a": d.status, "b": b[key].status,
                     "p5": f"{p['reproduced']:.2f} / {p['not reproduced']:.2f}",
                     "reason": c.reason, "ablation": c.ablation})  # fmt: skip
    n_a, n_b = len(study.seeds_a), len(study.seeds_b)
    conf = f"{100 * study.settings.confidence:g} %"
    columns = {"statement": "claim (paper)", "paper": "paper", "criterion": "criterion",
               "bs": f"backstepping (block A, mean +- sd, {n_a} trials)", "pid": "PID (block A)",
               "ci": f"{conf} CI, block A (paired bootstrap)", "a": "status, block A",
               "b": f"status, block B ({n_b} trials)",
               "p5": f"P({pa.size}-trial block: reproduced / not), block A", "reason": "reason"}  # fmt: skip
    if any(c.ablation for c in claims.values()):
        columns["ablation"] = "loop ablation"
    lines.append(rows_markdown(rows, columns))
    lines.append("")
    if study.disagreements:
        parts = [f"{_LETTERS.get(k, k)}: block A {a[k].status}, block B {b[k].status}"
                 for k in study.disagreements]  # fmt: skip
        lines.append("**Blocks A and B disagree** on " + "; ".join(parts) + ".")
    else:
        lines.append("Blocks A and B give the same status for every claim.")
    lines += ["", f"Block A: seeds {study.seeds_a[0]}-{study.seeds_a[-1]}; block B: seeds "
              f"{study.seeds_b[0]}-{study.seeds_b[-1]}; {pa.size}-trial blocks: {pa.method} of the "
              f"{pa.blocks} blocks of block A (the paper's point rule on each block's means).", ""]
    return "\n".join(lines)


def block_summary_markdown(groups: Mapping[str, Mapping[str, Sequence[Mapping]]]) -> str:
    """Means +- sample std over the trials of the error scores, effort, steady-state error and the
    fins-at-bound share, per group and controller (``{label: {controller: [sweep rows]}}``)."""
    keys = {"position_error_m": ("position (m)", ".3f"), "orientation_error_deg": ("angle (deg)", ".1f"),
            "steady_state_orientation_error_deg": ("steady angle (deg)", ".1f"),
            "effort": ("effort (rad s)", ".1f"), "fins_at_bound_fraction": ("fins at the bound", ".3f"),
            "wall_contact_s": ("at the walls (s)", ".1f")}  # fmt: skip
    rows = []
    for label, by_controller in groups.items():
        for name, trials in by_controller.items():
            row = {"group": label, "controller": name, "trials": len(trials)}
            for key, (_, fmt) in keys.items():
                values = [float(r[key]) for r in trials]
                mean = sum(values) / len(values)
                sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1)) if len(values) > 1 \
                    else math.nan  # fmt: skip
                row[key] = f"{mean:{fmt}}" + (f" +- {sd:{fmt}}" if math.isfinite(sd) else "")
            rows.append(row)
    columns = {"group": "trials", "controller": "controller", "trials": "n"}
    columns |= {k: v[0] for k, v in keys.items()}
    return rows_markdown(rows, columns)


def ablation_status_markdown(rows: Sequence, title: str) -> str:
    """One row per ablation case (:class:`fishlab.experiment.ablation.AblationRow`): each claim's
    three-valued status (:meth:`AblationRow.status`, the claims table's rule) with backstepping's
    and PID's means."""
    table = []
    for r in rows:
        row = {"case": r.case.label, "trials": r.trials}
        for key in _LETTERS:
            bs, pid = r.claims[key]
            row[key] = f"{r.status(key)} ({bs:.3g} / {pid:.3g})"
        table.append(row)
    columns = {"case": "loop", "trials": "trials per controller"} | _LETTERS
    return rows_markdown(table, columns, title=title)


def tie_break_markdown(bands: Sequence, title: str) -> str:
    """The tie-break band's sweep (:class:`fishlab.experiment.claims_study.BandRow`): per band,
    backstepping's effort and steady-state error (mean +- sample std over the seeds), the CI of
    the effort and steady-state contrasts, and each claim's status against block A's PID."""
    table = []
    for r in bands:
        eff, ss = r.decisions["effort"], r.decisions["steady_state"]
        row = {"band": r.label + (" (the file's)" if r.default else ""), "trials": eff.n,
               "effort": _mean_sd(eff.backstepping_mean, eff.backstepping_sd, eff.unit),
               "steady": _mean_sd(ss.backstepping_mean, ss.backstepping_sd, ss.unit),
               "ci": f"{eff.interval_text()}; {ss.interval_text()}"}  # fmt: skip
        row |= {key: r.decisions[key].status for key in _LETTERS}
        table.append(row)
    columns = {"band": "tie-break", "trials": "trials", "effort": "backstepping effort",
               "steady": "backstepping steady state", "ci": "95 % CIs (effort; steady state)"} | _LETTERS
    return rows_markdown(table, columns, title=title)


def claims_conclusions_markdown(claims: Mapping, study) -> str:
    """The claims table's findings as Markdown bullets, every number and status from ``study``
    (:class:`fishlab.experiment.claims_study.ClaimsStudy`) and ``claims``
    (:func:`fishlab.experiment.claims.paper_claims` with block A's decisions): per claim block A's
    means, CI and status, block B's status and the 5-trial-block probability; then the blocks'
    agreement and the inconclusive claims."""
    a, b, pa = study.decisions_a, study.decisions_b, study.probabilities_a
    conf = f"{100 * study.settings.confidence:g} %"
    lines = []
    for key, c in claims.items():
        d = a[key]
        p = pa.probabilities[key]["reproduced"]
        lines.append(
            f"* **{_LETTERS.get(key, key)}** ({c.statement}): **{d.status}** on block A (backstepping "
            f"{_mean_sd(d.backstepping_mean, d.backstepping_sd, d.unit)} against PID "
            f"{_mean_sd(d.pid_mean, d.pid_sd, d.unit)}, {d.n} trials each; {conf} CI {d.interval_text()}), "
            f"**{b[key].status}** on block B ({b[key].interval_text()}). A random {pa.size}-trial block "
            f"of block A reproduces it with probability {p:.2f} (the paper's point rule).")  # fmt: skip
    if study.disagreements:
        parts = [f"{_LETTERS.get(k, k)} (A: {a[k].status}, B: {b[k].status})" for k in study.disagreements]
        lines.append(f"* **The two blocks disagree** on {', '.join(parts)}: on these claims the status "
                     f"depends on which {len(study.seeds_a)} seeds are drawn.")  # fmt: skip
    else:
        lines.append("* The two blocks give the same status for every claim.")
    open_ = [k for k in a if a[k].status == "inconclusive" or b[k].status == "inconclusive"]
    if open_:
        lines.append("* **Inconclusive** (a CI straddles its bound) on at least one block: "
                     + ", ".join(_LETTERS.get(k, k) for k in open_) + ".")  # fmt: skip
    else:
        lines.append("* No claim is inconclusive on either block.")
    return "\n".join(lines) + "\n"


def tie_break_conclusions_markdown(bands: Sequence) -> str:
    """The tie-break sweep's findings as Markdown bullets (:class:`BandRow` s): per claim, its
    status under every band, and backstepping's effort and steady state per band."""
    lines = []
    for key, name in _LETTERS.items():
        statuses = [r.decisions[key].status for r in bands]
        text = ", ".join(f"{r.label}: {st}" for r, st in zip(bands, statuses, strict=True))
        same = len(set(statuses)) == 1
        lines.append(f"* {name}: " + (f"{statuses[0]} under every band" if same else text) + ".")
    eff = ", ".join(f"{r.label}: {r.decisions['effort'].backstepping_mean:.0f}" for r in bands)
    ss = ", ".join(f"{r.label}: {r.decisions['steady_state'].backstepping_mean:.1f}" for r in bands)
    pid = bands[0].decisions["effort"].pid_mean
    lines.append(f"* Backstepping's effort (rad s): {eff} (PID: {pid:.0f}); its steady-state error "
                 f"(deg): {ss}.")  # fmt: skip
    return "\n".join(lines) + "\n"


def claims_map_conclusions_markdown(cmap) -> str:
    """What holds where on a claims map (:class:`fishlab.experiment.claims_map.ClaimsMap`), as
    Markdown bullets computed from it: per claim the K = 1 cells that reproduce it, per facet and
    per ``J3`` multiplier, the cells where it holds (or fails) when they are few, and its status in
    the identified-K reference cells; every count with the seeds per cell that decide it."""
    cells = cmap.map_results
    n, seeds = len(cells), len(cmap.grid.seeds)
    lines = [f"Each of the {n} K = 1 cells is decided by {seeds} seed(s) per controller (the paper's point "
             f"rule on their means)."]  # fmt: skip

    def few(rs) -> str:
        return "; ".join(f"J3 x {r.cell.j3_multiplier:.3g} ({r.cell.hypothesis} fixed), "
                         f"{r.cell.gamma0_deg:g} deg, {r.cell.decay} decay, {r.cell.blade} blade"
                         for r in rs)  # fmt: skip

    for key, name in _LETTERS.items():
        ok = [r for r in cells if not r.errors]
        hold = [r for r in ok if r.holds[key]]
        facets = {}
        for r in ok:
            text = f"{r.cell.hypothesis} fixed, {r.cell.decay} decay, {r.cell.blade} blade"
            got, total = facets.get(text, (0, 0))
            facets[text] = (got + r.holds[key], total + 1)
        by_m = {}
        for r in ok:
            got, total = by_m.get(r.cell.j3_multiplier, (0, 0))
            by_m[r.cell.j3_multiplier] = (got + r.holds[key], total + 1)
        parts = [f"* **{name}**: reproduced in {len(hold)} of {len(ok)} cells"]
        if 0 < len(ok) - len(hold) <= 6:
            parts.append(f"; not in {few([r for r in ok if not r.holds[key]])}")
        elif 0 < len(hold) <= 6:
            parts.append(f"; only in {few(hold)}")
        parts.append(". Per facet: " + ", ".join(f"{t} {g}/{tot}" for t, (g, tot) in facets.items()))
        parts.append(". Per J3 multiplier: " + ", ".join(f"x {m:.3g} {g}/{tot}"
                                                        for m, (g, tot) in by_m.items()))  # fmt: skip
        refs = "; ".join(f"{'Table I' if r.cell.scaling == 'identified' else 'variant'} with its identified "
                         f"K: {r.status(key)}" for r in cmap.reference_results)  # fmt: skip
        parts.append(f". {refs}." if refs else ".")
        lines.append("".join(parts))
    return "\n".join(lines) + "\n"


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
               "refs": "identified-K cells", "facets": "per facet (C_M/c4 fixed, decay, blade)",
               "seeds": "seeds per cell and controller"}  # fmt: skip
    lines.append(rows_markdown(rows, columns, title="Each claim over the map"))
    lines.append("")
    cell_rows = []
    for res in results:
        row = {"cell": res.cell.label(), "trials": res.trials,
               "seeds": ", ".join(str(x) for x in res.seeds) if res.seeds else "-"}
        for key, (bs, pid) in (res.values or {}).items():
            mark = "yes" if res.holds[key] else "no"
            row[key] = f"{mark} ({bs:.3g} / {pid:.3g})"
        if res.errors:
            row |= dict.fromkeys(("position_score", "orientation_score", "steady_state", "effort",
                                  "solve_time", "heading_steps"), "error")  # fmt: skip
        cell_rows.append(row)
    columns = {"cell": "cell", "trials": "seeds per controller (point rule on their means)", "seeds": "seeds",
               "position_score": "(a) position (m)", "orientation_score": "(b) orientation (deg)",
               "steady_state": "(c) steady state (deg)", "effort": "(d) effort (rad s)",
               "solve_time": "(e) solve time (s)", "heading_steps": "(f) t >= 150 s (deg)"}  # fmt: skip
    lines.append(rows_markdown(cell_rows, columns,
                               title="Every cell: reproduced? (backstepping / PID, means over the trials)"))
    return "\n".join(lines)


# --- the README's generated blocks ---------------------------------------------------------------
#: Folder of the README blocks under the results folder: ``<results>/readme/<name>.md``.
README_BLOCK_DIR = "readme"


def readme_block_path(name: str) -> Path:
    """Where :func:`save_readme_block` writes block ``name``: ``<results>/readme/<name>.md``.

    ``name`` is a bare identifier (lower-case letters, digits, ``_``), the one the README's markers
    ``<!-- results: name -->`` ... ``<!-- /results -->`` use."""
    import re

    from fishlab.config import results_root

    if not re.fullmatch(r"[a-z0-9_]+", name or ""):
        raise ValueError(f"save_readme_block: name must be lower-case letters, digits and _, got {name!r}")
    return results_root() / README_BLOCK_DIR / f"{name}.md"


def save_readme_block(name: str, text: str) -> None:
    """Save ``text`` (Markdown) as the README block ``name`` (:func:`readme_block_path`).

    ``fishlab reproduce`` copies every block between the README's markers of that name
    (:mod:`fishlab.publish`), so the README's results are the notebooks' own numbers. Returns
    None (a notebook cell ending in it prints nothing)."""
    path = readme_block_path(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.strip() + "\n")


def run_caption(notebook: str, what: str, fast: bool) -> str:
    """The first line of a README block: the notebook it comes from and what was run, in italics;
    a fast-mode run says that its numbers are not the reported ones."""
    text = f"*Generated by notebook {notebook}: {what}.*"
    if fast:
        text += " **FISHLAB_FAST run: shortened horizons, not the reported result.**"
    return text


def _with_unit(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "n/a"
    if unit == "s" and abs(value) < 1.0:
        return f"{1e3 * value:.3g} ms"
    return f"{value:.3g} {unit}"


def readme_claims_markdown(claims: Mapping, caption: str) -> str:
    """The README's claims table: each claim of section IV-B
    (:func:`fishlab.experiment.claims.paper_claims`) with backstepping's and the PID's value and
    its status, under ``caption`` (:func:`run_caption`)."""
    rows = [{"claim": c.statement, "bs": _with_unit(c.backstepping, c.unit), "pid": _with_unit(c.pid, c.unit),
             "status": c.status} for c in claims.values()]  # fmt: skip
    columns = {"claim": "claim (paper)", "bs": "backstepping", "pid": "PID", "status": "status"}
    return caption + "\n\n" + rows_markdown(rows, columns)


def _pair(a: float, b: float, fmt: str, scale: float = 1.0, unit: str = "") -> str:
    return f"{scale * a:{fmt}}{unit} / {scale * b:{fmt}}{unit}"


def readme_ablation_markdown(rows: Sequence[Mapping], caption: str) -> str:
    """The README's loop-ablation table: one line per loop of
    :func:`fishlab.experiment.ablation.ablation_table_rows`, each cell ``backstepping / PID``
    (means over the trials), under ``caption``."""
    cases = list(dict.fromkeys(r["case"] for r in rows))
    by = {(r["case"], r["controller"]): r for r in rows}
    missing = [c for c in cases for n in ("backstepping", "pid") if (c, n) not in by]
    if missing:
        raise ValueError(f"readme_ablation_markdown: rows without both controllers: {missing}")
    table = []
    for case in cases:
        bs, pid = by[case, "backstepping"], by[case, "pid"]
        table.append({
            "loop": case,
            "position": _pair(bs["position_error_m"], pid["position_error_m"], ".3g"),
            "angle": _pair(bs["orientation_error_deg"], pid["orientation_error_deg"], ".3g"),
            "steady": _pair(bs["steady_state_deg"], pid["steady_state_deg"], ".3g"),
            "effort": _pair(bs["effort"], pid["effort"], ".0f"),
            "bound": _pair(bs["saturated"], pid["saturated"], ".0f", 100.0, " %"),
        })  # fmt: skip
    columns = {"loop": "loop (backstepping / PID)", "position": "position (m)", "angle": "orientation (deg)",
               "steady": "steady-state orientation (deg)", "effort": "effort (rad s)",
               "bound": "fins at the 40 deg bound"}  # fmt: skip
    return caption + "\n\n" + rows_markdown(table, columns)


def position_losses(rows: Sequence[Mapping]) -> list[dict]:
    """The cases of robustness rows (:func:`fishlab.experiment.robustness.run_robustness`) where
    the PID's mean position error is below backstepping's: ``{"case", "backstepping", "pid"}``
    (m), in the rows' order."""
    by = {(r["case"], r["controller"]): r for r in rows}
    out = []
    for case in dict.fromkeys(r["case"] for r in rows):
        if (case, "backstepping") in by and (case, "pid") in by:
            bs, pid = by[case, "backstepping"]["position_error_m"], by[case, "pid"]["position_error_m"]
            if pid < bs:
                out.append({"case": case, "backstepping": bs, "pid": pid})
    return out


def readme_references_markdown(rows: Sequence[Mapping], caption: str) -> str:
    """The README's table of the references: per reference (robustness rows, the paper's first)
    both controllers' position and orientation error (mean +- sample std over the seeds) and
    which holds the position more closely, then one sentence naming the references where the
    PID does, with the numbers (:func:`position_losses`)."""
    by = {(r["case"], r["controller"]): r for r in rows}
    cases = [c for c in dict.fromkeys(r["case"] for r in rows)
             if (c, "backstepping") in by and (c, "pid") in by]  # fmt: skip
    if not cases:
        raise ValueError("readme_references_markdown: no case with both controllers")

    def spread(r, key, fmt):
        std = r.get(f"{key}_std", math.nan)
        text = f"{r[key]:{fmt}}"
        return text + (f" ± {std:{fmt}}" if std is not None and math.isfinite(std) else "")

    table = []
    for case in cases:
        bs, pid = by[case, "backstepping"], by[case, "pid"]
        closer = "PID" if pid["position_error_m"] < bs["position_error_m"] else "backstepping"
        table.append({"case": case, "runs": f"{bs['trials']} x {bs['duration']:.0f} s",
                      "bs_pos": spread(bs, "position_error_m", ".3f"),
                      "pid_pos": spread(pid, "position_error_m", ".3f"),
                      "bs_ang": spread(bs, "orientation_error_deg", ".1f"),
                      "pid_ang": spread(pid, "orientation_error_deg", ".1f"),
                      "closer": closer})  # fmt: skip
    columns = {"case": "reference", "runs": "trials x length", "bs_pos": "position (m), backstepping",
               "pid_pos": "position (m), PID", "bs_ang": "orientation (deg), backstepping",
               "pid_ang": "orientation (deg), PID", "closer": "closer on position"}  # fmt: skip
    losses = position_losses([r for r in rows if r["case"] in cases])
    if losses:
        named = "; ".join(f"{x['case']} (backstepping {x['backstepping']:.3f} m, PID {x['pid']:.3f} m)"
                          for x in losses)  # fmt: skip
        sentence = ("**Where the position advantage does not hold:** PID holds the position more closely "
                    f"than backstepping on {named}.")
    else:
        sentence = "Backstepping holds the position more closely than PID on every reference here."
    return caption + "\n\n" + rows_markdown(table, columns) + "\n" + sentence


#: Short names of the claims (figures and the README), by key of :mod:`fishlab.experiment.claims`.
CLAIM_SHORT_NAMES = {"position_score": "position", "orientation_score": "orientation",
                     "steady_state": "steady state", "effort": "effort", "solve_time": "solve time",
                     "heading_steps": "t ≥ 150 s"}  # fmt: skip


def readme_claims_map_markdown(summary: Sequence[Mapping], caption: str) -> str:
    """The README's claims-map tables (:func:`fishlab.experiment.claims_map.summary_rows`): per
    claim, the K = 1 cells that reproduce it and its status in the Table I cell and the
    identified-K cells; then per facet (hypothesis, decay, blade model) each claim's count."""
    refs = list(dict.fromkeys(label for r in summary for label in r["references"]))
    def name(r) -> str:
        return f"({r['claim']}) {CLAIM_SHORT_NAMES.get(r['key'], r['key'])}"

    rows = []
    for r in summary:
        count = f"{r['reproduced']} of {r['cells']}"
        count += f" ({r['errors']} without a status)" if r["errors"] else ""
        rows.append({"claim": name(r), "count": count,
                     "table_i": r["table_i"], **{f"ref{i}": r["references"].get(label, "-")
                                                  for i, label in enumerate(refs)}})  # fmt: skip
    columns = {"claim": "claim", "count": "K = 1 cells reproducing it", "table_i": "Table I cell, K = 1"}
    columns |= {f"ref{i}": label for i, label in enumerate(refs)}
    facets = list(dict.fromkeys(f for r in summary for f in r["by_facet"]))
    per_facet = [{"facet": f} | {r["key"]: "{} / {}".format(*r["by_facet"][f]) if f in r["by_facet"] else "-"
                                 for r in summary} for f in facets]  # fmt: skip
    facet_columns = {"facet": "facet (K = 1 cells reproducing / cells)"}
    facet_columns |= {r["key"]: name(r) for r in summary}
    return (caption + "\n\n" + rows_markdown(rows, columns) + "\n"
            + rows_markdown(per_facet, facet_columns))  # fmt: skip
# --- the loop's sensitivity (notebook 10) --------------------------------------------------------
def sensitivity_metrics_markdown(rows: Sequence[Mapping], title: str) -> str:
    """:func:`fishlab.experiment.sensitivity.metric_rows`: each metric in the trial from the seed's
    initial state and in the one from that state moved by the perturbation, and the change."""

    def pair(key, fmt):
        def cell(r):
            return f"{r[key]:{fmt}} / {r[key + '_perturbed']:{fmt}} ({r[key + '_change']:+{fmt}})"
        return cell

    metrics = {"position_error_m": ("position (m)", ".4f"), "orientation_error_deg": ("angle (deg)", ".2f"),
               "steady_state_orientation_error_deg": ("steady angle (deg)", ".2f"),
               "effort": ("effort (rad s)", ".1f")}  # fmt: skip
    table = [{"controller": r["controller"], "seed": r["seed"],
              **{k: pair(k, fmt)(r) for k, (_, fmt) in metrics.items()}} for r in rows]  # fmt: skip
    columns = {"controller": "controller", "seed": "seed"} | {k: h for k, (h, _) in metrics.items()}
    return rows_markdown(table, columns, title=title)


def sensitivity_growth_markdown(rows: Sequence[Mapping], title: str) -> str:
    """:func:`fishlab.experiment.sensitivity.growth_row` with the :func:`first_divergence_row` keys
    ``changed``, ``soft_share`` and ``condition`` merged in: where and how fast a pair's
    difference grows."""

    def opt(fmt):
        def cell(x):
            missing = x is None or (isinstance(x, float) and not math.isfinite(x))
            return "-" if missing else format(x, fmt)
        return cell

    columns = {"seed": "seed", "first_divergence": "first step > 1e-9", "changed": "decisions changed there",
               "soft_share": "share along the valley", "condition": "cond. of (19)-(21)",
               "rate": "growth rate, fit (1/s)", "doubling_time": "doubling (s)", "steps": "steps to 1 mm",
               "continuous_rate": "rate, continuous steps (1/s)", "continuous_decades": "decades, continuous",
               "jump_decades": "decades, jumps",
               "jumps": "jumps", "first_jump": "first jump (step)", "final": "at the end (m)"}  # fmt: skip
    formats = {"changed": lambda c: ", ".join(c) if c else "none", "soft_share": opt(".2f"),
               "condition": opt(".1e"), "rate": opt(".2f"), "doubling_time": opt(".1f"),
               "continuous_rate": opt(".2f"),
               "continuous_decades": ".1f", "jump_decades": ".1f", "first_jump": opt("d"),
               "first_divergence": opt("d"), "final": ".1e"}  # fmt: skip
    return rows_markdown(rows, columns, title=title, formats=formats)


def sensitivity_spread_markdown(rows: Sequence[Mapping], title: str) -> str:
    """:func:`fishlab.experiment.sensitivity.spread_rows`: per metric the spread over seeds, the
    part a perturbation alone reproduces, and its share of the variance (with its bootstrap
    interval where the rows have one)."""

    def share(r):
        text = f"{r['share']:.2f}"
        if "share_low" in r and math.isfinite(r["share_low"]):
            text += f" [{r['share_low']:.2f}, {r['share_high']:.2f}]"
        return text

    table = [{**r, "share_text": share(r)} for r in rows]
    columns = {"controller": "controller", "metric": "metric", "seeds": "seeds", "seed_std": "std over seeds",
               "pair_std": "std from the perturbation", "share_text": "share of the variance (95 %)",
               "max_change": "largest change", "max_relative": "largest relative change"}  # fmt: skip
    formats = {"seed_std": ".3g", "pair_std": ".3g", "max_change": ".3g",
               "max_relative": lambda x: f"{100 * x:.1f} %"}  # fmt: skip
    return rows_markdown(table, columns, title=title, formats=formats)
