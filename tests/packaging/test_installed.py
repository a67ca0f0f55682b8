"""``pip install .`` gives a working package: data files ship inside it, found without the source tree."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from clutch_gateway import dbc, gateway, plant
from clutch_gateway.dbc import dbc_path
from clutch_gateway.plant.parameters import MODELS, default_parameters
from clutch_gateway.plant.scenario import list_scenarios

REPO = Path(__file__).resolve().parents[2]


def test_data_files_are_inside_the_imported_packages() -> None:
    assert dbc_path().is_file()
    assert dbc_path().parent == Path(dbc.__file__).parent
    plant_dir = Path(plant.__file__).parent
    for model in MODELS:
        assert (plant_dir / "params" / f"{model}.toml").is_file()
        default_parameters(model)
    assert all((plant_dir / "scenarios" / f"{s.name}.toml").is_file() for s in list_scenarios())


@pytest.mark.skipif(
    os.environ.get("CLUTCH_TEST_INSTALLED") != "1",
    reason="only meaningful under `make test`, which installs the package non-editable",
)
def test_tests_run_against_the_installed_copy_not_the_checkout() -> None:
    for pkg in (dbc, plant, gateway):
        assert Path(pkg.__file__).resolve().parent != REPO / pkg.__name__.rpartition(".")[2], pkg.__file__
        assert "site-packages" in Path(pkg.__file__).parts


def test_console_scripts_are_installed() -> None:
    bindir = Path(sys.executable).parent
    for script in ("clutch-plant", "clutch-gateway"):
        path = shutil.which(script, path=str(bindir))
        assert path, f"{script} not installed next to {sys.executable}"
        run = subprocess.run([path, "--help"], capture_output=True, text=True, check=False, timeout=60)
        assert run.returncode == 0 and "usage:" in run.stdout


def test_the_distribution_installs_one_namespace_and_ships_its_dbc() -> None:
    # A generic top-level name (another distribution owns `dbc`) would break one of the two.
    files = metadata.distribution("clutch-gateway").files or []
    top = {f.parts[0] for f in files if not f.parts[0].startswith("..")}
    assert {t for t in top if not t.endswith((".dist-info", ".egg-info"))} == {"clutch_gateway"}, top
    assert any(f.parts[:3] == ("clutch_gateway", "dbc", "clutch_rig.dbc") for f in files)
    assert dbc_path().name == "clutch_rig.dbc" and dbc_path().is_file()
