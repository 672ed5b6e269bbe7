"""Every shipped scenario, each controller, two seeds: the numbers of tests/baseline/baseline.npz.

Exact on the machine that recorded it (``python tests/baseline/shipped_numbers.py check``); here
within 1e-12 relative, so that another CPU's last bit does not fail the suite.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).with_name("baseline")))
import shipped_numbers


def test_every_shipped_scenario_gives_the_recorded_numbers():
    problems = shipped_numbers.compare(shipped_numbers.run_all(), rtol=1e-12)
    assert not problems, "\n".join(problems[:40])


def test_the_comparison_sees_a_moved_number():
    name, metrics, columns = shipped_numbers.run_case(("linear-sim", "lqr", 0))
    moved = dict(columns)
    moved["y_L"] = columns["y_L"] * (1 + 1e-9)
    lines = shipped_numbers.compare([(name, metrics, moved)], rtol=1e-12)
    assert any("linear-sim/lqr/s0: column y_L row" in line for line in lines)
    assert any("in the baseline but not run" in line for line in lines)
    dropped = {k: v for k, v in metrics.items() if k != "mean_abs_y_L"}
    added = dict(columns, new_column=columns["y_L"])
    lines = shipped_numbers.compare([(name, {**dropped, "new_key": 1}, added)], rtol=1e-12)
    assert any("metric mean_abs_y_L only in the baseline" in line for line in lines)
    assert not any("new_key" in line or "new_column" in line for line in lines)
