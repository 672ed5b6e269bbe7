"""The one table renderer: plain text for the terminal, Markdown for files."""

from __future__ import annotations

import pytest

from testbed.tabular import column_alignment, markdown_table, text_table


def test_numbers_right_text_left_with_a_rule_under_the_header():
    rows = [("lqr", "3.214 us", "-"), ("mpc-delay-aware", "82.21 us", "12")]
    assert text_table(rows, header=("figure", "value", "n")).splitlines() == [
        "figure              value   n",
        "---------------  --------  --",
        "lqr              3.214 us   -",
        "mpc-delay-aware  82.21 us  12",
    ]


def test_a_column_of_text_and_numbers_is_text_unless_told():
    rows = [("a", "1.5"), ("b", "False")]
    assert column_alignment(rows, 2, None) == "ll"
    assert text_table(rows, align="lr").splitlines() == ["a    1.5", "b  False"]
    assert column_alignment([("x", "-2.3%"), ("y", "nan"), ("z", "1e+05")], 2, None) == "lr"
    with pytest.raises(ValueError, match="align"):
        text_table(rows, align="lrr")


def test_no_trailing_spaces_and_an_indent():
    text = text_table([("PASS", "reset", ""), ("FAIL", "step", "raised")], indent="  ")
    assert text.splitlines() == ["  PASS  reset", "  FAIL  step   raised"]
    assert text_table([], header=("a", "b"), rule=False) == "a  b"


def test_markdown_marks_number_columns_and_escapes_bars():
    md = markdown_table([("a|b", 1, "0.5000"), ("c", 12, "–")], ("name", "runs", "median [m]"))
    assert md.splitlines() == [
        "| name | runs | median [m] |",
        "|---|---:|---:|",
        "| a\\|b | 1 | 0.5000 |",
        "| c | 12 | – |",
    ]
    assert md.endswith(" |\n")
    with pytest.raises(ValueError, match="2 cells, expected 3"):
        markdown_table([("a", "b")], ("x", "y", "z"))
