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
