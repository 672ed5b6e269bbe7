"""Configuration: scenario files.

:mod:`testbed.config.schema` holds the scenario's validated tables and :mod:`testbed.config.io`
reads and writes scenario files; the vehicle and gain parameter sets they name are
:mod:`testbed.params`. A scenario is data: what a run is made of is built from it by
:mod:`testbed.sim.build`.
"""

from testbed.config.io import (
    SCENARIOS_DIR,
    load_scenario,
    resolve_scenario_path,
    scenario_from_dict,
    shipped_scenarios,
)
from testbed.config.schema import Scenario

__all__ = [
    "SCENARIOS_DIR",
    "Scenario",
    "load_scenario",
    "resolve_scenario_path",
    "scenario_from_dict",
    "shipped_scenarios",
]
