"""A variant trained with several seeds: ``train --seed``, ``evaluate --seed``, the generated
stages per (variant, seed), and the report's rows over seeds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from pipeline.cli import main

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def project(tmp_path_factory, tiny_scene):
    """A working folder with a tiny params copy (synthetic caches, baseline only, seeds 0 and
    1), its scene store and the baseline trained with both seeds there."""
    from pipeline.config import compose, load_config
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import save_scene
    from train.synthetic import SMALL_SHAPES, write_synthetic_caches

    root = tmp_path_factory.mktemp("seeds")
    tiny = compose("tiny", REPO / "conf")
    tiny["featurize"] = {**tiny["featurize"], **{m: {"source": "synthetic"} for m in SMALL_SHAPES}}
    tiny["train"] = {**tiny["train"], "variants": ["baseline"], "seeds": [0, 1],
                     "features": str(root / "features"), "episodes": 16, "num_envs": 8,
                     "eval_every": 8, "pretrain_updates": 2, "imitation_episodes": 8}  # fmt: skip
    params = root / "params.yaml"
    params.write_text(yaml.safe_dump(tiny, sort_keys=False))
    cfg = load_config("tiny", params)
    scenes: dict[str, list] = {}
    for s in scene_ids(cfg.scenes):
        scene = tiny_scene(s.id)
        save_scene(scene, root / "datasets" / "scenes", cfg)
        scenes.setdefault(s.split, []).append(scene)
    for split, ss in scenes.items():
        write_synthetic_caches(root / "features", split, ss, seed=len(split))
    return root, params


def _cli(root: Path, params: Path, *args: str) -> int:
    return main([*args, "--profile", "tiny", "--params", str(params)])


def test_each_seed_trains_evaluates_and_reports_as_its_own_run(project, monkeypatch):
    from train.checkpoint import load_checkpoint

    root, params = project
    monkeypatch.chdir(root)
    for seed in ("0", "1"):
        assert _cli(root, params, "train", "--variant", "baseline", "--seed", seed) == 0
    first = load_checkpoint(root / "datasets/models/baseline/checkpoints/last.pt", "cpu", "-")
    second = load_checkpoint(
        root / "datasets/models/baseline-seed1/checkpoints/last.pt", "cpu", "-"
    )
    assert first["provenance"]["config"]["train"]["seed"] == 0
    assert second["provenance"]["config"]["train"]["seed"] == 1
    assert second["provenance"]["stage"] == "train@baseline-seed1"
    # Which seeds the profile trains is not part of one run's record.
    assert "seeds" not in second["provenance"]["config"]["train"]
    assert "seeds" not in second["config"]["train"]
    w0, w1 = (ck["model"]["fuse.weight"] for ck in (first, second))
    assert not torch.equal(w0, w1)

    for agent in ("oracle", "random"):
        assert _cli(root, params, "evaluate", "--agent", agent, "--overwrite") == 0
    for seed in ("0", "1"):
        assert (
            _cli(
                root,
                params,
                "evaluate",
                "--agent",
                "policy",
                "--variant",
                "baseline",
                "--seed",
                seed,
                "--overwrite",
            )  # fmt: skip
            == 0
        )
    m = json.loads((root / "datasets/eval/baseline-seed1/metrics.json").read_text())
    assert (m["agent"], m["variant"], m["train_seed"]) == ("baseline-seed1", "baseline", 1)

    out = root / "reports" / "eval"
    assert _cli(root, params, "report", "--out", str(out), "--metrics", str(root / "m.json")) == 0
    text = (out / "report.md").read_text()
    assert "| baseline | 2 (0, 1) |" in text
    rows = json.loads((root / "m.json").read_text())["rows"]
    assert rows["baseline"]["seeds"] == 2.0


def test_stages_per_variant_and_seed(project):
    from pipeline.config import read_params
    from pipeline.dvcgen import stages

    _, params = project
    st = stages(read_params(params))
    assert set(st["train"]["foreach"]) == {"baseline", "baseline-seed1"}
    item = st["train"]["foreach"]["baseline-seed1"]
    assert (item["variant"], item["seed"]) == ("baseline", 1)
    assert "--seed ${item.seed}" in st["train"]["do"]["cmd"]
    assert "datasets/eval/baseline-seed1" in st["report"]["deps"]
    # A run's stages do not depend on which seeds or variants the profile trains.
    for stage in ("train", "evaluate"):
        keys = st[stage]["do"].get("params", []) + item.get("params", [])
        assert not {"train.seeds", "train.seed", "train.variants"} & set(keys)
    assert "train.seeds" in st["report"]["params"]
