"""The import contract of pyproject.toml ([tool.importlinter]): the layers hold."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_the_layers_hold():
    exe = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")
    if not Path(exe).is_file():
        pytest.fail("lint-imports is missing: pip install -e '.[test]' (import-linter)")
    result = subprocess.run(
        [exe, "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout + result.stderr
    n = (REPO / "pyproject.toml").read_text().count("[[tool.importlinter.contracts]]")
    assert f"{n} kept, 0 broken" in result.stdout, result.stdout


def test_every_package_is_in_a_layer():
    """The layers contract names every package and top-level module of jaxpose (none is left
    free to import anything), with no ignored import."""
    import tomllib

    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in config["contracts"] if c["type"] == "layers")
    named = {m.strip() for layer in layers["layers"] for m in layer.replace(":", "|").split("|")}
    package = REPO / "jaxpose"
    found = {f"jaxpose.{p.name}" for p in package.iterdir() if (p / "__init__.py").is_file()}
    found |= {f"jaxpose.{p.stem}" for p in package.glob("*.py") if p.stem != "__init__"}
    assert found - named == set(), f"packages in no layer: {sorted(found - named)}"
    assert "ignore_imports" not in layers and all(":" not in layer for layer in layers["layers"])
