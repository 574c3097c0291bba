"""Small generated feature caches keyed by real scenes' states, for tests and benchmarks.

The features are a fixed random projection of each state's (x, z, rotation, horizon) and of
which target classes are visible from it, so a policy can learn from them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from featurize.cache import write_cache
from pipeline.constants import TARGET_CLASSES

# Per modality: array name -> per-row shape (small stand-ins for the real encoders').
SMALL_SHAPES: dict[str, dict[str, tuple[int, ...]]] = {
    "rgb": {"features": (8, 7, 7)},
    "segmentation": {"features": (16,)},
    "depth": {"features": (1, 24, 32)},
    "region": {"features": (7, 12), "boxes": (7, 4), "mask": (7,)},
}


def state_signal(scene) -> np.ndarray:
    """(S, 4 + C) float: pose and target visibility of every state of ``scene``."""
    g = scene.graph
    pose = np.stack(
        [g.x, g.z, np.cos(np.radians(g.rotation)), np.sin(np.radians(g.rotation))], 1
    ).astype(np.float32)
    vis = np.zeros((g.num_states, len(TARGET_CLASSES)), np.float32)
    for j, t in enumerate(TARGET_CLASSES):
        if t in scene.targets:
            vis[:, j] = scene.target_visible(t)
    return np.concatenate([pose, vis, (g.horizon[:, None] / 30.0).astype(np.float32)], 1)


def write_synthetic_caches(
    root: Path, split: str, scenes: list, modalities=tuple(SMALL_SHAPES), seed: int = 0, shapes=None
) -> dict[str, Path]:
    shapes = {**SMALL_SHAPES, **(shapes or {})}
    signal = np.concatenate([state_signal(s) for s in scenes])
    sizes = [s.graph.num_states for s in scenes]
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    index = {s.id: list(range(o, o + n)) for s, o, n in zip(scenes, offsets, sizes, strict=True)}
    rng = np.random.default_rng(seed)
    out = {}
    for m in modalities:
        arrays = {}
        for name, shape in shapes[m].items():
            if name == "mask":
                k = rng.integers(0, shape[0] + 1, len(signal))
                arrays[name] = np.arange(shape[0])[None] < k[:, None]
            else:
                w = rng.normal(size=(signal.shape[1], int(np.prod(shape)))).astype(np.float32)
                arrays[name] = np.tanh(signal @ w).reshape(len(signal), *shape).astype(np.float16)
        meta = {**expected_synthetic(m, scenes), "split": split, "seed": seed}
        out[m] = write_cache(Path(root) / split / m, arrays, index, meta)
    return out


SYNTHETIC = "synthetic"
"""``featurize.<modality>.source`` of caches written by ``write_synthetic_caches``: training
then expects the fingerprints below instead of a featurize encoder's."""


def synthetic_fingerprint(scenes: list) -> str:
    """The dataset fingerprint of generated caches: the scenes and their state counts."""
    import hashlib
    import json

    key = json.dumps([[s.id, int(s.graph.num_states)] for s in sorted(scenes, key=lambda s: s.id)])
    return "synthetic-" + hashlib.sha256(key.encode()).hexdigest()[:16]


def expected_synthetic(modality: str, scenes: list) -> dict:
    """What ``open_cache(expect=...)`` asks of a generated cache of ``scenes``."""
    return {
        "modality": modality,
        "source": SYNTHETIC,
        "encoder": SYNTHETIC,
        "weights_fingerprint": "none",
        "input_size": [0, 0],
        "dataset_fingerprint": synthetic_fingerprint(scenes),
    }


def synthetic_config(cfg):
    """``cfg`` with every modality's featurize source set to ``synthetic`` (tests, benchmarks)."""
    import dataclasses

    sections = dict(cfg.sections)
    featurize = dict(sections.get("featurize", {}))
    for m in SMALL_SHAPES:
        featurize[m] = {"source": SYNTHETIC}
    sections["featurize"] = featurize
    return dataclasses.replace(cfg, sections=sections)
