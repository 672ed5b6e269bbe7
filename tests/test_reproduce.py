"""``testbed reproduce``: the report, its claim lines, and the claims' logic."""

from __future__ import annotations

import re

import pandas as pd
import pytest

from testbed.analysis.reproduction import EXPERIMENTS, evaluate_claims
from testbed.cli import main

CLAIM_KEYS = ("sim-degrade", "sim-track", "sim-equivalent", "field-lqr-delay", "field-proposed")


def test_reproduce_writes_markdown_with_claims_and_figures(tmp_path, capsys):
    out, docs = tmp_path / "out", tmp_path / "docs"
    # One seed, 1.5 s runs on the linear plant: the whole pipeline, in seconds.
    argv = ["reproduce", "--out", str(out), "--docs", str(docs), "--seeds", "1"]
    argv += ["--duration", "1.5", "--plant", "linear", "--workers", "2", "--no-progress"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    md = (docs / "reproduction.md").read_text()
    assert md == (out / "reproduction.md").read_text()
    verdict = re.compile(r"- \[(holds|does NOT hold)\]")
    claim_lines = [line for line in md.splitlines() if verdict.match(line)]
    assert len(claim_lines) == len(CLAIM_KEYS)
    for line in claim_lines:
        assert " m" in line  # every verdict carries the measured numbers
        assert line[2:] in printed
    # Every (scenario, controller) of the paper's experiments is in the table.
    for _, scenario, controllers in EXPERIMENTS:
        for c in controllers:
            assert f"| {scenario} | {c} | 1 |" in md
    figures = re.findall(r"\]\((figures/[^)]+\.png)\)", md)
    assert len(figures) == 4
    for rel in figures:
        assert (docs / rel).stat().st_size > 10_000
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == sum(len(c) for _, _, c in EXPERIMENTS)
    # Recordings only for the first seed of each controller (here: every run has seed 0).
    assert (out / "paper-sim" / "proposed" / "seed-0" / "recording.rrd").is_file()


def _summary(values: dict[tuple[str, str], list[float]]) -> pd.DataFrame:
    rows = [
        {
            "scenario": s,
            "controller": c,
            "seed": seed,
            "status": "ok",
            "error": "",
            "diverged": False,
            "mean_abs_y_L": v,
            "mean_abs_psi_L": v / 10,
        }
        for (s, c), vs in values.items()
        for seed, v in enumerate(vs)
    ]
    return pd.DataFrame(rows)


PAPER_LIKE = {
    ("paper-sim", "lqr"): [1.0, 1.2, 1.1],
    ("paper-sim", "mpc"): [0.8, 0.9, 0.85],
    ("paper-sim", "gonzalez"): [0.12, 0.11, 0.13],
    ("paper-sim", "proposed"): [0.115, 0.12, 0.125],
    ("paper-sim-near-zero", "lqr"): [0.08, 0.09, 0.085],
    ("paper-field-no-added", "lqr"): [0.1, 0.11, 0.12],
    ("paper-field", "lqr"): [0.5, 0.6, 0.55],
    ("paper-field", "proposed"): [0.2, 0.25, 0.22],
}


def test_claims_hold_on_the_papers_ordering():
    claims = evaluate_claims(_summary(PAPER_LIKE))
    assert [c.key for c in claims] == list(CLAIM_KEYS)
    assert all(c.holds is True for c in claims), [c.line() for c in claims]
    assert "3/3 seeds" in claims[-1].evidence


@pytest.mark.parametrize(
    ("change", "broken"),
    [
        ({("paper-sim", "mpc"): [0.1, 0.1, 0.1]}, "sim-degrade"),
        ({("paper-sim", "proposed"): [0.5, 0.6, 0.55]}, "sim-equivalent"),
        ({("paper-field", "lqr"): [0.05, 0.05, 0.05]}, "field-lqr-delay"),
        ({("paper-field", "proposed"): [0.9, 0.9, 0.9]}, "field-proposed"),
    ],
)
def test_claims_fail_when_the_ordering_is_broken(change, broken):
    claims = {c.key: c for c in evaluate_claims(_summary({**PAPER_LIKE, **change}))}
    assert claims[broken].holds is False
    assert "does NOT hold" in claims[broken].line()


def test_claims_not_measured_without_runs():
    partial = {k: v for k, v in PAPER_LIKE.items() if k[0] != "paper-field"}
    claims = {c.key: c for c in evaluate_claims(_summary(partial))}
    assert claims["field-proposed"].holds is None
    assert claims["sim-track"].holds is True


def test_diverged_proposed_does_not_track():
    df = _summary(PAPER_LIKE)
    df.loc[(df["controller"] == "proposed") & (df["scenario"] == "paper-sim"), "diverged"] = True
    claims = {c.key: c for c in evaluate_claims(df)}
    assert claims["sim-track"].holds is False
