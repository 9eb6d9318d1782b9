"""fishlab.viz.tables: the one rows-to-Markdown helper and the tables built on it."""

import pytest

from fishlab.params import RobotParams
from fishlab.viz.tables import rows_markdown, table1_markdown


def test_rows_markdown_columns_headers_formats_and_title():
    rows = [{"a": 1.23456, "b": "x", "c": 3}, {"a": 2.0, "b": "y|z", "c": 4}]
    assert rows_markdown(rows) == "| a | b | c |\n|---|---|---|\n| 1.235 | x | 3 |\n| 2 | y\\|z | 4 |\n"
    text = rows_markdown(rows, {"c": "count", "a": "value (m)"}, title="T", formats={"a": ".1f"})
    lines = ["### T", "", "| count | value (m) |", "|---|---|", "| 3 | 1.2 |", "| 4 | 2.0 |"]
    assert text.splitlines() == lines
    assert rows_markdown(rows, ["b"], formats={"b": str.upper}).endswith("| Y\\|Z |\n")
    assert rows_markdown([], ["a", "b"]) == "| a | b |\n|---|---|\n"


def test_rows_markdown_rejects_bad_input():
    with pytest.raises(ValueError, match="no rows"):
        rows_markdown([])
    with pytest.raises(KeyError, match="row 1"):
        rows_markdown([{"a": 1}, {"b": 2}], ["a"])
    with pytest.raises(ValueError, match="not shown"):
        rows_markdown([{"a": 1}], ["a"], formats={"b": ".3f"})


def test_table1_has_every_parameter_of_the_robot():
    robot = RobotParams.paper()
    text = table1_markdown(robot)
    assert "| Drag coef. C_D | 0.387 | - |" in text
    assert f"| m1 = m_b - m_ax | {robot.m1:.6g} | kg |" in text
    assert text.startswith("## Table I: model parameters (data/robot.toml)")
    other = table1_markdown(robot.with_values(drag_coef=0.5, source="my_robot.toml"))
    assert "| Drag coef. C_D | 0.5 | - |" in other and other.startswith("## Model parameters (my_robot.toml)")


def test_scaling_statistics_and_zn_tables():
    from fishlab.viz.tables import scaling_statistics_markdown, zn_markdown

    stats = {"A": {"train": {"r2": 0.91234, "n": 3.0}, "heldout": {"r2": 0.5, "n": 4.0}}}
    text = scaling_statistics_markdown(stats, ["r2"])
    lines = ["| statistic | A (train) | A (held out) |", "|---|---|---|", "| r2 | 0.912 | 0.5 |"]
    assert text.splitlines() == lines

    class Comparison:
        def rows(self):
            return [{"gain": "K_P1", "unit": "rad/m", "paper": 3.06, "zn": 76.5, "ratio": 0.04}]

    assert zn_markdown(Comparison()).splitlines()[2] == "| K_P1 | rad/m | 3.06 | 76.5 | 0.04 |"


def test_sensitivity_tables():
    import math

    from fishlab.viz.tables import (
        sensitivity_growth_markdown,
        sensitivity_metrics_markdown,
        sensitivity_spread_markdown,
    )

    keys = ("position_error_m", "orientation_error_deg", "steady_state_orientation_error_deg", "effort")
    row = {"controller": "backstepping", "seed": 3}
    for k in keys:
        row |= {k: 1.0, f"{k}_perturbed": 1.25, f"{k}_change": 0.25}
    text = sensitivity_metrics_markdown([row], "T")
    assert "| backstepping | 3 | 1.0000 / 1.2500 (+0.2500) | 1.00 / 1.25 (+0.25) |" in text
    growth = {"seed": 1, "first_divergence": 5, "changed": (), "soft_share": 0.998, "condition": 7.7e5,
              "rate": 0.68, "doubling_time": 1.02, "steps": 34, "continuous_decades": 8.42,
              "jump_decades": 1.16, "jumps": 1, "first_jump": None, "final": 0.0102,
              "continuous_rate": math.nan}  # fmt: skip
    line = sensitivity_growth_markdown([growth], "G").splitlines()[-1]
    assert line == "| 1 | 5 | none | 1.00 | 7.7e+05 | 0.68 | 1.0 | 34 | - | 8.4 | 1.2 | 1 | - | 1.0e-02 |"
    spread = {"controller": "pid", "metric": "effort", "seeds": 6, "seed_std": 0.92, "pair_std": 0.0,
              "share": 0.0, "max_change": 0.0, "max_relative": 0.0, "share_low": math.nan,
              "share_high": math.nan}  # fmt: skip
    line = sensitivity_spread_markdown([spread], "S").splitlines()[-1]
    assert line == "| pid | effort | 6 | 0.92 | 0 | 0.00 | 0 | 0.0 % |"
    spread |= {"share_low": 0.0, "share_high": 0.5}
    assert "| 0.00 [0.00, 0.50] |" in sensitivity_spread_markdown([spread], "S")
