"""Configuration: vehicle and gain parameter sets, scenario files.

:mod:`testbed.config.params` holds the parameter sets, :mod:`testbed.config.schema` the
scenario's validated tables and :mod:`testbed.config.io` reads and writes scenario files.
"""

from typing import Any

from testbed.config.params import GainSet, VehicleParams, load_gains, load_vehicle

# The scenario's names are loaded on first use: the schema builds plants and controllers, and the
# plant modules need the parameter sets, so importing them here would make a cycle.
_SCENARIO_NAMES = {
    "SCENARIOS_DIR": "testbed.config.io",
    "load_scenario": "testbed.config.io",
    "resolve_scenario_path": "testbed.config.io",
    "scenario_from_dict": "testbed.config.io",
    "shipped_scenarios": "testbed.config.io",
    "Scenario": "testbed.config.schema",
}

__all__ = ["GainSet", "VehicleParams", "load_gains", "load_vehicle", *_SCENARIO_NAMES]


def __getattr__(name: str) -> Any:
    if name in _SCENARIO_NAMES:
        import importlib

        return getattr(importlib.import_module(_SCENARIO_NAMES[name]), name)
    raise AttributeError(f"module 'testbed.config' has no attribute {name!r}")
