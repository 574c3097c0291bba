"""Stage outputs are byte-reproducible (or DVC could never skip a stage), and a setting a stage
does not read leaves its bytes alone; training's metrics are tracked in git for DVC."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml
from conftest import REPO

from pipeline.config import compose


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _generate(tmp_path: Path, name: str, seed: str, **train) -> dict[str, bytes]:
    data = compose("tiny", REPO / "conf")
    data["scenes"].update(room_types=["bathroom"], test_per_room_type=0)
    data["train"].update(train)
    folder = tmp_path / name
    folder.mkdir()
    (folder / "params.yaml").write_text(yaml.safe_dump(data))
    env = {**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(REPO)}
    cmd = [
        sys.executable,
        "-m",
        "pipeline",
        "generate",
        "--out",
        "scenes",
        "--params",
        "params.yaml",
    ]
    proc = subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return _files(folder / "scenes")


def test_scenes_are_the_same_bytes_and_ignore_unread_settings(tmp_path):
    a = _generate(tmp_path, "a", "1")
    b = _generate(tmp_path, "b", "2", lr=0.123)  # training's settings: not the scenes'
    assert a.keys() == b.keys() and any(k.endswith("scene.json") for k in a)
    assert [k for k in a if a[k] != b[k]] == []
    text = a[next(k for k in a if k.endswith("scene.json"))].decode()
    for volatile in ('"git"', '"platform"', '"created"', '"seconds"', '"learner"'):
        assert volatile not in text


def test_training_metrics_and_curves_are_tracked_by_git():
    """`cache: false` outputs DVC reads at any commit (metrics diff, exp show, plots)."""
    paths = [f"datasets/models/v/{f}" for f in ("metrics.json", "curves.json", "curves.png")]
    proc = subprocess.run(
        ["git", "check-ignore", "--no-index", *paths, "datasets/models/v/checkpoints/x"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert proc.stdout.split() == ["datasets/models/v/checkpoints/x"]
