"""dvc.yaml is generated, and every stage's declared code deps cover what its command imports."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys

import pytest
import yaml
from conftest import PARAMS, REPO

WRAPPER = r"""
import json, os, sys
out, argv = sys.argv[1], sys.argv[2:]

def hook(event, args):
    # The stage's first touch of its data: its modules are imported by then.
    if event in ("open", "os.mkdir", "os.listdir", "os.scandir") and args and any(
        p in str(args[0]) for p in ("datasets", "reports/")
    ):
        with open(out + ".tmp", "w") as f:
            json.dump(sorted(sys.modules), f)
        os.replace(out + ".tmp", out)
        os._exit(0)

sys.addaudithook(hook)
from pipeline.cli import main
code = main(argv)
with open(out, "w") as f:
    json.dump(sorted(sys.modules), f)
"""


def test_committed_dvc_yaml_is_the_generated_one():
    from pipeline.dvcgen import generate

    have = (REPO / "dvc.yaml").read_text()
    assert have == generate(PARAMS), "dvc.yaml is out of date: run `python -m pipeline dvc-yaml`"


def _stages() -> dict[str, dict]:
    """One item of every stage of dvc.yaml (two of featurize): name -> {cmd, deps}, with
    ${key} and ${item...} filled in."""
    from pipeline.dvcgen import expanded

    data = yaml.safe_load((REPO / "dvc.yaml").read_text())
    every = expanded(data)
    out = {}
    for name, stage in data["stages"].items():
        keys = list(stage["foreach"]) if "foreach" in stage else []
        if not keys:
            out[name] = every[name]
        for key in keys[:2] if name == "featurize" else keys[:1]:
            out[f"{name}@{key}"] = every[f"{name}@{key}"]
    return out


STAGES = _stages()


def _module_file(module: str) -> str | None:
    from pipeline.dvcgen import module_file

    f = module_file(module)
    return str(f.relative_to(REPO)) if f else None


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_stage_imports_only_declared_code(tmp_path, stage):
    """Run the stage's command (stopped at its first touch of datasets/ or reports/) and check
    that every project module it imported is a declared dep."""
    cmd = shlex.split(STAGES[stage]["cmd"])
    assert cmd[:3] == ["python", "-m", "pipeline"]
    (tmp_path / "params.yaml").write_text(PARAMS.read_text())
    (tmp_path / "datasets" / "scenes").mkdir(parents=True)  # empty: nothing is generated
    out = tmp_path / "modules.json"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-c", WRAPPER, str(out), *cmd[3:]],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.exists(), proc.stderr[-3000:]
    imported = {f for m in json.loads(out.read_text()) if (f := _module_file(m))}
    deps = set(STAGES[stage]["deps"])
    assert imported - deps == set(), f"{stage} imports undeclared modules"


def test_every_sub_command_is_named_with_the_module_that_registers_it():
    """``pipeline.cli.COMMANDS`` (which module a run imports) against each module's
    ``register``: a sub-command missing from the table would load every stage's code."""
    import argparse
    import importlib

    from pipeline.cli import COMMAND_MODULES, COMMANDS

    registered = {}
    for module in COMMAND_MODULES:
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).register(sub)
        registered.update(dict.fromkeys(sub.choices, module))
    assert registered == COMMANDS
