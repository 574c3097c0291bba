"""Packaging: the project's import packages work from any directory (the editable install maps
each of them, not only ``pipeline``), and the data folder ``datasets/`` is not one of them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "perception", "featurize", "train", "evaluate")


def test_every_top_level_package_is_listed():
    """A folder with an ``__init__.py`` at the root is a package the install must map."""
    found = {p.parent.name for p in REPO.glob("*/__init__.py")}
    assert found == set(PACKAGES)
    include = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"
    ]["find"]["include"]
    assert {p.split(".")[0] for p in include} == set(PACKAGES)
    assert not (REPO / "datasets" / "__init__.py").exists()


def test_packages_import_outside_the_repo(tmp_path):
    code = (
        "import importlib, importlib.util, json\n"
        f"out = {{n: importlib.import_module(n).__file__ for n in {list(PACKAGES)}}}\n"
        "spec = importlib.util.find_spec('datasets')\n"
        "out['datasets'] = spec.origin if spec else None\n"
        "print(json.dumps(out))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, (
        f"{r.stderr.strip().splitlines()[-1:]}: the editable install does not map every package; "
        f"run `bash scripts/setup.sh` (uv sync) again"
    )
    files = json.loads(r.stdout.strip().splitlines()[-1])
    for name in PACKAGES:
        assert Path(files[name]) == REPO / name / "__init__.py", name
    # `datasets` (if importable at all) is Hugging Face's library, never the repo's data folder.
    assert files["datasets"] is None or not Path(files["datasets"]).is_relative_to(
        REPO / "datasets"
    )
