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
