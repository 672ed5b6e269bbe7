"""Shared fixtures: the shipped vehicle sets and small inline MJCF models."""

from __future__ import annotations

from pathlib import Path

import pytest

from testbed.params import VehicleParams, load_vehicle
from testbed.plant.suv import SUV_DIR

# The SUV with one more actuator, which drives a joint that does not exist: it parses, and
# fails to compile.
BROKEN_MJCF = """
<mujoco model="broken">
  <include file="{suv}"/>
  <actuator>
    <motor name="extra" joint="no_such_joint"/>
  </actuator>
</mujoco>
"""

# A scene that is valid MJCF but not an SUV: the builder must say what is missing.
NOT_AN_SUV_MJCF = """
<mujoco model="box">
  <worldbody>
    <body name="box"><freejoint/><geom type="box" size="1 0.5 0.3"/></body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="session")
def hatchback() -> VehicleParams:
    return load_vehicle("hatchback")


@pytest.fixture(scope="session")
def cs55() -> VehicleParams:
    return load_vehicle("cs55")


@pytest.fixture
def broken_scene(tmp_path: Path) -> Path:
    path = tmp_path / "broken_scene.xml"
    path.write_text(BROKEN_MJCF.format(suv=SUV_DIR / "suv.xml"))
    return path


@pytest.fixture
def not_an_suv_scene(tmp_path: Path) -> Path:
    path = tmp_path / "box_scene.xml"
    path.write_text(NOT_AN_SUV_MJCF)
    return path
