"""After a whole pipeline is up to date, a change reruns only the stages that read it: DVC's
status on the generated dvc.yaml, with every stage's outputs faked and committed."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import REPO

from pipeline.config import compose
from pipeline.dvcgen import PACKAGES, render

DVC = [sys.executable, "-m", "dvc"]


def _outs(stage: dict) -> list[str]:
    return [
        o if isinstance(o, str) else next(iter(o))
        for f in ("outs", "metrics", "plots")
        for o in stage.get(f, [])
    ]


def _expanded(dvc_yaml: dict) -> dict[str, dict]:
    from pipeline.dvcgen import expanded

    return expanded(dvc_yaml)


def _write(root: Path, params: dict) -> None:
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    (root / "dvc.yaml").write_text(render(params))


def _status(root: Path) -> set[str]:
    proc = subprocess.run([*DVC, "status", "--json"], cwd=root, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stdout or "{}"))


@pytest.fixture(scope="module")
def committed(tmp_path_factory):
    """A project with every stage's outputs faked and committed: ``dvc status`` is clean."""
    root = tmp_path_factory.mktemp("status") / "repo"
    for package in PACKAGES:
        shutil.copytree(
            REPO / package, root / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    subprocess.run([*DVC, "init", "-q"], cwd=root, check=True, env=env)
    params = compose("tiny", REPO / "conf")
    _write(root, params)
    for name, stage in _expanded(yaml.safe_load((root / "dvc.yaml").read_text())).items():
        for out in _outs(stage):
            p = root / out
            if p.suffix:
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_text(json.dumps({"stage": name, "value": 1}))
            else:
                p.mkdir(parents=True, exist_ok=True)
                (p / "data.json").write_text(json.dumps({"stage": name}))
                if out.endswith("/rollouts"):
                    for s in ("train", "val", "test"):
                        (p / s / "meta").mkdir(parents=True, exist_ok=True)
                        (p / s / "meta" / "rollouts.json").write_text(s)
    proc = subprocess.run([*DVC, "commit", "-f"], cwd=root, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert _status(root) == set()
    return root, params


@pytest.fixture
def repo(committed, tmp_path):
    """A copy of the committed project for one test to change."""
    source, params = committed
    root = tmp_path / "repo"
    shutil.copytree(source, root, symlinks=True)
    return root, copy.deepcopy(params)


def test_adding_a_variant_reruns_only_its_stages_and_the_report(repo):
    root, params = repo
    params["variants"]["rgb_twice"] = {"inputs": ["rgb"], "description": "RGB again"}
    params["train"]["variants"] = [*params["train"]["variants"], "rgb_twice"]
    _write(root, params)
    assert _status(root) == {"train@rgb_twice", "evaluate@rgb_twice", "report"}


def test_process_counts_rerun_nothing(repo):
    """Render and loader processes change how fast outputs are made, not their bytes (the
    rollouts' tests compare every file across worker counts), so no stage reads them."""
    from pipeline.provenance import EXECUTION_KEYS, provenance

    root, params = repo
    params["rollouts"]["workers"] = params["rollouts"]["workers"] + 1
    params["featurize"]["workers"] = params["featurize"]["workers"] + 1
    _write(root, params)
    assert _status(root) == set()
    for stage in ("rollouts", "featurize@rgb"):
        config = provenance(params, stage)["config"]
        assert config and all(k.partition(".")[2] not in config.get(k.partition(".")[0], {})
                              for k in EXECUTION_KEYS)  # fmt: skip


def test_an_encoder_setting_reruns_its_cache_and_what_reads_it(repo):
    root, params = repo
    params["featurize"]["segmentation"]["grid"] = 5
    _write(root, params)
    assert _status(root) == {
        "featurize@segmentation",
        "train@segmentation_region",
        "evaluate@segmentation_region",
    }


def _touch(root: Path, module_file: str) -> None:
    with open(root / module_file, "a") as f:
        f.write("\n# an edit\n")


def test_a_command_module_edit_reruns_only_the_stages_that_run_it(repo):
    """The CLI imports only the module of the command it runs, so an edit of the evaluation
    commands reruns the evaluation stages and nothing the data is made by."""
    root, _ = repo
    _touch(root, "evaluate/commands.py")
    changed = _status(root)
    assert "report" in changed and any(s.startswith("evaluate@") for s in changed)
    made_by = ("scenes", "rollouts", "featurize@", "train@", "speech", "perception")
    assert not {s for s in changed if s.startswith(made_by)}, changed


def test_a_training_head_edit_leaves_the_rgb_and_segmentation_caches(repo):
    """Training processors are imported only inside the rgb and segmentation modalities'
    processor factories, which no featurize stage runs."""
    root, _ = repo
    _touch(root, "train/processors.py")
    changed = _status(root)
    assert any(s.startswith("train@") for s in changed)
    assert not changed & {"scenes", "rollouts", "featurize@rgb", "featurize@segmentation"}


def test_an_encoder_module_edit_reruns_its_cache_and_what_reads_it(repo):
    root, _ = repo
    _touch(root, "featurize/modalities/segmentation.py")
    changed = _status(root)
    assert {"featurize@segmentation", "train@segmentation_region",
            "evaluate@segmentation_region"} <= changed  # fmt: skip
    assert not changed & {"scenes", "rollouts", "featurize@rgb", "train@baseline"}
