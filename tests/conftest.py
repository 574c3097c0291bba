"""Shared fixtures. Scenes are generated on the tiny profile once per session and cached."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "params.yaml"


@pytest.fixture(scope="session")
def tiny_cfg():
    from pipeline.config import load_config

    return load_config("tiny", PARAMS)


@functools.cache
def _scene(scene_id: str):
    from pipeline.config import load_config
    from pipeline.sim.scene import generate_scene

    return generate_scene(scene_id, load_config("tiny", PARAMS))


@pytest.fixture(scope="session")
def tiny_scene():
    """``tiny_scene("FloorPlan201")``: a generated tiny-profile scene (cached)."""
    return _scene


@pytest.fixture(scope="module")
def tiny_setup(tmp_path_factory, tiny_scene, tiny_cfg):
    """The tiny profile's config over synthetic caches of one training and one validation
    scene: ``(cfg, features root, {split: scenes})``."""
    from train.synthetic import synthetic_config, write_synthetic_caches

    root = tmp_path_factory.mktemp("features")
    train_s, val_s = [tiny_scene("FloorPlan401")], [tiny_scene("FloorPlan421")]
    write_synthetic_caches(root, "train", train_s)
    write_synthetic_caches(root, "val", val_s, seed=1)
    return synthetic_config(tiny_cfg), root, {"train": train_s, "val": val_s}
