"""The package as a user installs it: a wheel, in a fresh virtual environment, run elsewhere.

The wheel is built from a copy of the source tree (no editable install, no repository on the
path) and installed without its dependencies, which the fresh environment borrows from the
test's own environment through a ``.pth`` line (a path line, so the test environment's editable
install of this project is not picked up).
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh virtual environment with the project's wheel installed; returns its bin/."""
    work = tmp_path_factory.mktemp("install")
    src = work / "src"
    shutil.copytree(
        ROOT,
        src,
        symlinks=True,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "runs", "build", "*.egg-info", "__pycache__", ".*_cache", "examples"
        ),
    )
    wheels = work / "wheels"
    pip_wheel = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
    build = subprocess.run(
        [*pip_wheel, "-q", "-w", str(wheels), str(src)],
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = wheels.glob("testbed-*.whl")
    env_dir = work / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    purelib = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    (Path(purelib) / "borrowed-dependencies.pth").write_text(
        "\n".join(site.getsitepackages()) + "\n"
    )
    inst = subprocess.run(
        [py, "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)],
        capture_output=True,
        text=True,
    )
    assert inst.returncode == 0, inst.stderr
    return env_dir / "bin"


def test_testbed_list_and_a_short_run_from_outside_the_repository(installed, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run(
        [installed / "python", "-c", "import testbed, controllers; "
         "print(testbed.__file__); print(controllers.__file__)"],
        cwd=tmp_path, env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    for line in where.stdout.split():
        assert str(installed.parent) in line and str(ROOT) not in line
    listing = subprocess.run(
        [installed / "testbed", "list"], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert listing.returncode == 0, listing.stderr
    for name in ("paper-sim", "paper-field", "hatchback", "cs55", "proposed"):
        assert name in listing.stdout
    out = tmp_path / "run"
    args = ["--no-rerun", "--out", str(out)]
    run = subprocess.run(
        [installed / "testbed", "run", "paper-sim", "-c", "proposed", "--duration", "2", *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["diverged"] is False and metrics["mean_abs_y_L"] > 0
    assert (out / "timeseries.csv").is_file() and (out / "scenario.toml").is_file()


def test_package_data_is_complete(installed):
    """Every asset and scenario file of the source tree is in the installed package."""
    site_dir = next((installed.parent / "lib").glob("python*/site-packages"))
    for sub in ("testbed/assets", "testbed/config/scenarios"):
        shipped = {p.relative_to(ROOT / sub) for p in (ROOT / sub).rglob("*") if p.is_file()}
        got = {p.relative_to(site_dir / sub) for p in (site_dir / sub).rglob("*") if p.is_file()}
        assert shipped - got == set(), f"missing from the wheel under {sub}"
