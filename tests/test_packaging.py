"""A new user's view of the package: `physflow --version`, the PEP 561 marker shipped as package
data, an API reference that covers every public module, and a Makefile free of machine paths."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

import physflow
from physflow.cli import main

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"physflow": "physflow", "physflow.kernels": "kernels", "physflow.tasks": "tasks", "physflow.robots": "robots"}


def test_version_flag_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"physflow {physflow.__version__}"


def test_version_and_type_marker_in_pyproject():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"] and project["project"]["dynamic"] == ["version"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "physflow.__version__"}
    assert "py.typed" in project["tool"]["setuptools"]["package-data"]["physflow"]
    assert (ROOT / "physflow" / "py.typed").is_file()
    assert project["project"]["optional-dependencies"]["docs"] == ["pdoc==16.0.0"]


def test_makefile_names_no_machine_path():
    code = [line for line in (ROOT / "Makefile").read_text().splitlines() if not line.lstrip().startswith("#")]
    found = [line for line in code if re.search(r"(?<![\w.$)])/(opt|work|home|root|usr|tmp|mnt|srv)/", line)]
    assert found == []
    assert any(line.startswith("TORCH ?=") for line in code)  # a local torch wheel is an optional variable


def _api_docs():
    spec = importlib.util.spec_from_file_location("api_docs", ROOT / "scripts" / "api_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_api_reference_covers_every_public_module():
    wanted = set()
    for name, folder in FOLDERS.items():
        for path in (ROOT / folder).rglob("*.py"):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if not any(p.startswith("_") for p in parts):
                wanted.add(".".join([name] + parts))
    assert set(_api_docs().public_modules()) == wanted
    assert {"physflow.run.folders", "physflow.plan.rigid.ik", "physflow.kernels.reference", "physflow.tasks.spec"} <= wanted


def test_pdoc_renders_a_modules_docstrings():
    pdoc = pytest.importorskip("pdoc")
    html = pdoc.pdoc("physflow.run.folders")
    assert "check_run_folder" in html and "the old run is removed after the new one" in html
