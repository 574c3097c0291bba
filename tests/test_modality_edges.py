"""The README's "Adding a modality" walkthrough, run: an ``edges`` modality (the fraction of
Canny edge pixels per 7x7 cell of the RGB frame) registered by this module, featurized on
frames rendered from tiny-profile scenes, trained a few episodes and evaluated.

Everything the modality is lives in the block below (what a new ``featurize/modalities/edges.py``
holds); the rest is the params entries and the stages. The rendered frames stand in for a
recorded rollout split (they carry a stand-in ``meta/rollouts.json``), and the rgb input reads
generated caches (``train.synthetic``), so the test needs no video and no network weights.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml

from featurize import registry
from featurize.config import ModalityConfig
from featurize.encoders import Encoder
from pipeline.config import ConfigError

# --- featurize/modalities/edges.py ---------------------------------------------------------------


@dataclass(frozen=True)
class EdgesConfig(ModalityConfig):
    """``featurize.edges``: Canny's hysteresis thresholds and the grid of cells."""

    source: str = "sensor"
    low: float = 100.0
    """Canny's lower threshold (on 0..255 grey levels)."""
    high: float = 200.0
    """Canny's upper threshold."""
    grid: int = 7
    """Cells per side."""


EDGES = registry.register(registry.Modality("edges", settings=EdgesConfig))


@EDGES.encoder("sensor", "canny", default=True)
class CannyCells(Encoder):
    """(1, grid, grid): the fraction of Canny edge pixels in each cell of the frame."""

    needs = ("rgb",)
    fingerprint = classmethod(lambda cls, spec: "none")  # no weights

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        self.outputs = {"features": ((1, spec.grid, spec.grid), "float")}

    @classmethod
    def input_size_of(cls, spec):
        return [spec.grid, spec.grid]

    def encode(self, batch):
        import cv2

        grey = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in batch["rgb"].cpu().numpy()]
        edges = np.stack([cv2.Canny(g, self.spec.low, self.spec.high) > 0 for g in grey])
        x = torch.from_numpy(edges).float().unsqueeze(1)
        return {"features": F.adaptive_avg_pool2d(x, self.spec.grid)}


@EDGES.processor("edges")
def _edges(shapes, dropout=0.0):
    from train.processors import spatial  # training code: not a dep of the featurize stage

    return spatial(shapes, "edges", 0.0)  # (1, 7, 7) map: 1x1 conv to 64 channels


# --- The walkthrough -----------------------------------------------------------------------------


@pytest.fixture(scope="module", autouse=True)
def registered():
    yield
    registry.unregister("edges")


def with_edges(cfg, root):
    """The tiny profile plus the params entries of the walkthrough."""
    sections = {k: dict(v) if isinstance(v, dict) else v for k, v in cfg.sections.items()}
    featurize = sections["featurize"]
    featurize["modalities"] = [*featurize["modalities"], "edges"]
    featurize["edges"] = {"low": 50, "high": 150}
    featurize["rgb"] = {"source": "synthetic"}  # generated rgb caches (train.synthetic)
    sections["variants"] = {
        **sections["variants"],
        "edges": {"inputs": ["rgb", "edges"], "description": "RGB + Canny edges"},
    }
    sections["train"] = {
        **sections["train"],
        "variants": ["edges"],
        "features": str(root / "features"),
        "rollouts": str(root / "rollouts"),
        "episodes": 8,
        "num_envs": 8,
        "eval_every": 8,
        "pretrain_updates": 2,
        "imitation_episodes": 0,
        "missing_features": "zero",
    }
    return dataclasses.replace(cfg, sections=sections)


def test_edges_modality_featurized_trained_and_evaluated(tmp_path, tiny_scene, tiny_cfg):
    from featurize.cache import open_cache
    from featurize.config import featurize_config
    from featurize.encoders import build_encoder
    from featurize.frames import SimFrames, dataset_fingerprint
    from featurize.stage import featurize_split
    from pipeline.cli import main
    from pipeline.config import RenderConfig
    from pipeline.provenance import file_fingerprint
    from pipeline.rollouts.layout import ROLLOUTS_META
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import save_scene
    from train.config import INPUT_CACHE
    from train.driver import train
    from train.synthetic import write_synthetic_caches

    cfg = with_edges(tiny_cfg, tmp_path)
    fcfg = dataclasses.replace(featurize_config(cfg), workers=0, batch_size=8, shard_size=64)
    assert "edges" in registry.modality_names() and INPUT_CACHE["edges"] == "edges"
    spec = fcfg.modality("edges")
    assert (spec.low, spec.high, spec.grid) == (50.0, 150.0, 7)
    with pytest.raises(ConfigError, match=r"featurize.edges.lo \(did you mean 'low'\?\)"):
        featurize_config({"edges": {"lo": 10}}).settings("edges")

    scenes, store = {}, tmp_path / "scenes"
    for s in scene_ids(cfg.scenes):
        scenes.setdefault(s.split, []).append(tiny_scene(s.id))
        save_scene(scenes[s.split][-1], store, cfg)
    encoder = build_encoder("edges", spec)
    for split, ss in scenes.items():
        write_synthetic_caches(tmp_path / "features", split, ss, modalities=("rgb",))
        meta = tmp_path / "rollouts" / split / ROLLOUTS_META  # stands in for a recorded split
        meta.parent.mkdir(parents=True)
        meta.write_text(json.dumps(sorted(sc.id for sc in ss)))
        frames = SimFrames(
            {sc.id: sc for sc in ss},
            RenderConfig(width=32, height=32),
            {sc.id: range(0, sc.graph.num_states, 25) for sc in ss},
            keys=encoder.needs,
        )
        frames.fingerprint = lambda meta=meta: dataset_fingerprint(
            file_fingerprint(meta), fcfg.max_frames
        )
        path = featurize_split(frames, encoder, tmp_path / "features" / split / "edges", fcfg,
                               progress=False)  # fmt: skip
        cache = open_cache(path)
        assert cache.meta["spec"]["low"] == 50.0 and cache.shape == (1, 7, 7)
        f = np.asarray(cache.features, np.float32)
        assert f.min() >= 0 and f.max() <= 1 and f.max() > 0  # some cells have edges

    train(cfg, "edges", tmp_path / "models" / "edges", scenes=scenes, progress=False)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(json.loads(json.dumps(cfg.to_dict()))))
    out = tmp_path / "eval" / "edges"
    ck = tmp_path / "models" / "edges" / "checkpoints" / "best.pt"
    code = main(["evaluate", "--agent", "policy", "--checkpoint", str(ck), "--profile", "tiny",
                 "--params", str(params), "--scenes", str(store), "--out", str(out),
                 "--timing", str(tmp_path / "timing.json"), "--overwrite"])  # fmt: skip
    assert code == 0
    assert json.loads((tmp_path / "models" / "edges" / "metrics.json").read_text())


def test_the_generated_stages_include_the_new_modality(tiny_cfg, tmp_path):
    """With the walkthrough's params, dvc.yaml gets the modality's featurize stage and the
    variant's train and evaluate stages."""
    from pipeline.dvcgen import expanded, render

    cfg = with_edges(tiny_cfg, tmp_path)
    stages = expanded(yaml.safe_load(render(json.loads(json.dumps(cfg.to_dict())))))
    assert {"featurize@edges", "train@edges", "evaluate@edges"} <= set(stages)
    assert "datasets/features/train/edges" in stages["train@edges"]["deps"]


README_CHECK = r"""
import json, sys
import numpy as np, torch
source = open(sys.argv[1]).read()
block = source.split("## Adding a modality", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
namespace = {"__name__": "featurize.modalities.edges"}
exec(compile(block, "README.md", "exec"), namespace)
from featurize import registry
spec = namespace["EdgesConfig"](low=50.0, high=150.0)
frames = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), np.uint8))
out = registry.load("edges").encoders["sensor", "canny"](spec).encode({"rgb": frames})
proc = registry.load("edges").processors["edges"]({"features": [1, 7, 7]}, 0.0)
print(json.dumps({"processors": sorted(registry.load("edges").processors),
                  "features": out["features"].tolist(),
                  "weights": {k: list(v.shape) for k, v in proc.state_dict().items()}}))
"""


def test_the_readme_walkthrough_is_the_module_tested_here(tmp_path):
    """The README's code block, run on its own, registers the same modality: same encoder
    output on the same frames, same training input."""
    import subprocess
    import sys

    from conftest import REPO

    proc = subprocess.run([sys.executable, "-c", README_CHECK, str(REPO / "README.md")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.splitlines()[-1])
    frames = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), np.uint8))
    mine = CannyCells(EdgesConfig(low=50.0, high=150.0)).encode({"rgb": frames})["features"]
    assert got["processors"] == ["edges"]
    proc = _edges({"features": [1, 7, 7]})
    assert got["weights"] == {k: list(v.shape) for k, v in proc.state_dict().items()}
    assert np.array_equal(np.asarray(got["features"], np.float32), mine.numpy())
