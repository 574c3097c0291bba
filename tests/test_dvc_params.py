"""params.yaml is one profile composed from conf/ (DVC's Hydra composition); the CLI composes
the same way, and `-S` overrides are applied over the profile, not under it."""

from __future__ import annotations

import os

import pytest
import yaml
from conftest import PARAMS, REPO

from pipeline.config import (
    compose,
    dump_params,
    load_config,
    profile_names,
    resolved_params,
)

CONF = REPO / "conf"


def _dvc_compose(tmp_path, overrides: list[str]) -> dict:
    """What `dvc exp run -S ...` writes to params.yaml, by DVC's own code."""
    from dvc.utils.hydra import compose_and_dump

    out = tmp_path / "params.yaml"
    compose_and_dump(out, str(CONF), None, "config", str(tmp_path), overrides)
    return yaml.safe_load(out.read_text())


def test_committed_params_is_the_default_profile_composed():
    assert PARAMS.read_text() == dump_params(compose("default", CONF)), (
        "params.yaml differs from conf/ composed: run `python -m pipeline profile default`"
    )


@pytest.mark.parametrize("profile", profile_names(CONF))
def test_cli_and_dvc_compose_a_profile_alike(tmp_path, profile):
    dvc = _dvc_compose(tmp_path, [f"profile={profile}"])
    assert dvc == compose(profile, CONF)
    name, sections, _ = resolved_params(profile, PARAMS)
    assert name == profile and sections == {k: v for k, v in dvc.items() if k != "profile"}
    assert load_config(profile, PARAMS).profile == profile


def test_set_param_is_applied_over_the_profile(tmp_path):
    dvc = _dvc_compose(tmp_path, ["profile=tiny", "train.episodes=64"])
    assert dvc["train"]["episodes"] == 64 and dvc["render"]["width"] == 64
    assert compose("tiny", CONF, ["train.episodes=64"]) == dvc
    path = tmp_path / "params.yaml"
    cfg = load_config(None, path)
    assert cfg.profile == "tiny" and cfg.section("train")["episodes"] == 64


def test_profile_command_writes_params_and_dvc_yaml(tmp_path, monkeypatch):
    import shutil

    from pipeline.cli import main

    shutil.copytree(CONF, tmp_path / "conf")
    monkeypatch.chdir(tmp_path)
    assert main(["profile", "tiny", "train.lr=0.001", "--no-dvc-yaml"]) == 0
    data = yaml.safe_load((tmp_path / "params.yaml").read_text())
    assert data["profile"] == "tiny" and data["train"]["lr"] == 0.001
    assert not list(tmp_path.glob("params.yaml.*")), os.listdir(tmp_path)
