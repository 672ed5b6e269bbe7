"""The package's shape: stages import only the stages below them (docs/architecture.md §3).

Two checks: a static one over every module's import statements (also those inside functions),
and one in fresh interpreters of what importing a module actually loads.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# What each stage may import besides itself, third-party packages, ``testbed.errors``,
# ``testbed.registry`` (how a plug-in's name or reference is found: every stage with an
# extensible kind uses it), ``testbed.outputs`` (where results are written: every stage that
# writes files uses it) and ``testbed.tabular`` (the tables printed and written: every stage
# that shows one uses it).
# ``tables`` is the TOML-table reader, ``params`` the vehicle and gain parameter sets read with
# it; ``config`` the scenario, data above the plant, the network and the controllers, which
# ``sim`` builds (sim/build.py).
BELOW_CONFIG = {"tables", "params", "plant", "network", "controllers"}
ALLOWED: dict[str, set[str]] = {
    "controllers": set(),
    "testbed": set(),
    "errors": set(),
    "registry": set(),
    "outputs": set(),
    "tabular": set(),
    "tables": set(),
    "params": {"tables"},
    "plant": {"tables", "params"},
    "network": {"tables"},
    "config": BELOW_CONFIG,
    "sim": {"config", *BELOW_CONFIG},
    "review": {"config", "sim", *BELOW_CONFIG},
    "analysis": {"config", "sim", "review", *BELOW_CONFIG},
    "bench": {"config", "sim", "review", "analysis", *BELOW_CONFIG},
}
# The controller contract's checks run the closed loop on the linear plant.
ALLOWED["contracts"] = {"config", "sim", *BELOW_CONFIG}
ALLOWED["cli"] = ALLOWED["bench"] | {"bench", "contracts"}
# The imports against the flow: a run directory holds the run's recording, so the experiment
# (and a fleet's or a platoon's run) writes it (imported only when a recording is asked for).
EXCEPTIONS = {
    ("testbed/sim/experiment.py", "testbed.review.recording"),
    ("testbed/sim/fleet.py", "testbed.review.fleet_recording"),
    ("testbed/sim/platoon.py", "testbed.review.platoon_recording"),
}


def stage(module: str) -> str | None:
    """The stage a dotted module name belongs to; None outside the project."""
    parts = module.split(".")
    if parts[0] == "controllers":
        return "controllers"
    if parts[0] != "testbed":
        return None
    return parts[1] if len(parts) > 1 else "testbed"


def project_imports(file: Path) -> list[str]:
    """Every absolute import of a project module in ``file``, wherever it stands."""
    found = []
    for node in ast.walk(ast.parse(file.read_text(), str(file))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append(node.module)
            found += [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            found += [a.name for a in node.names]
    return [m for m in found if stage(m) is not None]


def sources() -> list[Path]:
    return sorted((ROOT / "testbed").rglob("*.py")) + sorted((ROOT / "controllers").rglob("*.py"))


def violations(root: Path = ROOT) -> list[str]:
    """``file: import`` for every import that crosses the stages the wrong way."""
    bad = []
    for file in sorted(root.glob("testbed/**/*.py")) + sorted(root.glob("controllers/**/*.py")):
        rel = file.relative_to(root).as_posix()
        module = rel.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
        own = stage(module)
        for target in project_imports(file):
            other = stage(target)
            shared = ("testbed.errors", "testbed.registry", "testbed.outputs", "testbed.tabular")
            if target.startswith(shared) and own != "controllers":
                continue
            excepted = any(rel == f and f"{target}.".startswith(f"{m}.") for f, m in EXCEPTIONS)
            if other == own or excepted:
                continue
            if other not in ALLOWED[own]:
                bad.append(f"{rel}: imports {target} ({own} may not import {other})")
    return sorted(set(bad))


def test_every_import_follows_the_stages():
    assert violations() == []


def test_the_check_fails_on_a_controller_that_imports_the_testbed(tmp_path):
    for d in ("testbed", "controllers"):
        (tmp_path / d).mkdir()
    (tmp_path / "controllers" / "mine.py").write_text("from testbed.plant import LinearPlant\n")
    (tmp_path / "testbed" / "__init__.py").write_text("")
    assert violations(tmp_path) == [
        "controllers/mine.py: imports testbed.plant (controllers may not import plant)",
        "controllers/mine.py: imports testbed.plant.LinearPlant (controllers may not import plant)",
    ]


def test_nothing_imports_the_command_line_or_the_benchmarks():
    for file in sources():
        rel = file.relative_to(ROOT).as_posix()
        for target in project_imports(file):
            if stage(target) == "cli":
                assert rel.startswith("testbed/cli/"), f"{rel} imports {target}"
            if stage(target) == "bench":
                assert rel.startswith(("testbed/cli/", "testbed/bench/")), f"{rel}: {target}"


def _loaded_by(module: str) -> list[str]:
    """The modules a fresh interpreter holds after importing ``module``."""
    code = f"import json, sys; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def test_controllers_load_no_testbed_module_and_no_mujoco():
    loaded = _loaded_by(
        "controllers, controllers.stability, controllers.registry, controllers.lqr, "
        "controllers.mpc, controllers.predictor_observer, controllers.scheduled"
    )
    assert [m for m in loaded if m == "testbed" or m.startswith(("testbed.", "mujoco"))] == []


@pytest.mark.parametrize("module", ["testbed.config", "testbed.config.schema", "testbed.cli.run"])
def test_the_scenario_and_the_commands_load_no_mujoco_until_a_plant_is_built(module):
    # MuJoCo reads MUJOCO_GL once, when first imported: `testbed run --video` sets it after the
    # command's module is imported and before any plant is built.
    loaded = _loaded_by(module)
    assert [m for m in loaded if m == "mujoco" or m.startswith("mujoco.")] == []


@pytest.mark.parametrize("module", ["testbed.sim.sweep", "testbed.sim.experiment"])
def test_the_simulation_draws_no_figures(module):
    loaded = _loaded_by(module)
    assert [m for m in loaded if m.startswith("matplotlib")] == []
    assert [m for m in loaded if m.startswith(("testbed.review", "testbed.bench"))] == []


def test_the_recording_holds_no_benchmark_code():
    loaded = _loaded_by("testbed.review.recording")
    assert [m for m in loaded if m.startswith(("testbed.bench", "testbed.cli"))] == []
    assert "bench" not in (ROOT / "testbed/review/recording.py").read_text().lower()


def test_every_module_says_what_it_exports():
    """Each module's ``__all__`` exists and names only what the module defines or re-exports."""
    code = (
        "import importlib, json, sys\n"
        "bad = []\n"
        "for name in sys.argv[1:]:\n"
        "    mod = importlib.import_module(name)\n"
        "    names = getattr(mod, '__all__', None)\n"
        "    if names is None:\n"
        "        bad.append(name + ': no __all__')\n"
        "    else:\n"
        "        bad += [f'{name}.{n}: missing' for n in names if not hasattr(mod, n)]\n"
        "print(json.dumps(bad))\n"
    )
    modules = []
    for file in sources():
        rel = file.relative_to(ROOT).with_suffix("")
        if rel.name != "__main__":
            modules.append(".".join(rel.parts).removesuffix(".__init__"))
    modules = [m for m in modules if m not in ("testbed", "testbed.cli")]
    out = subprocess.run(
        [sys.executable, "-c", code, *modules], cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == []
