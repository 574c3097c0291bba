"""The feature cache: plain memory-mappable arrays plus a small metadata file.

Layout of one cache (one dataset split x one modality), e.g. ``datasets/features/train/rgb/``::

    meta.json        what made it (see REQUIRED_META) and the index from states to rows
    features.npy     (R, *shape) float16 or float32, one row per distinct (scene, state)
    <name>.npy       further per-row arrays a modality needs (region: boxes, mask)

``meta["index"][scene_id]`` is a list with one entry per state of that scene, in the scene
graph's state order (``StateGraph`` index), giving the row or -1 when that state has no frame.
Duplicate states are stored once. Training memory-maps the arrays and never runs an encoder.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CACHE_VERSION = 1
REQUIRED_META = (
    "modality",
    "encoder",
    "source",
    "weights_fingerprint",
    "input_size",
    "dataset_fingerprint",
)


class CacheError(RuntimeError):
    """A cache is missing, incomplete, corrupt, or made under other settings."""


def _rerun(modality: str) -> str:
    return f"re-run `dvc repro featurize@{modality}`"


@dataclass
class FeatureCache:
    path: Path
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]

    @property
    def features(self) -> np.ndarray:
        return self.arrays["features"]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.features.shape[1:])

    def rows_for(self, scene_id: str) -> np.ndarray:
        """(S,) int64 row of every state of ``scene_id`` (-1 where the scene has no frame)."""
        try:
            return np.asarray(self.meta["index"][scene_id], dtype=np.int64)
        except KeyError:
            known = sorted(self.meta["index"])
            raise CacheError(
                f"{self.path}: no features for scene {scene_id!r}; it has {known[:8]}"
                f"{'...' if len(known) > 8 else ''}; {_rerun(self.meta['modality'])}"
            ) from None

    def gather(self, scene_id: str, states: np.ndarray) -> dict[str, np.ndarray]:
        rows = self.rows_for(scene_id)[np.asarray(states)]
        if (rows < 0).any():
            raise CacheError(
                f"{self.path}: states without features in {scene_id}: {np.asarray(states)[rows < 0][:5]}"
            )
        return {k: np.asarray(v[rows]) for k, v in self.arrays.items()}


def write_cache(
    path: Path, arrays: dict[str, np.ndarray], index: dict[str, list[int]], meta: dict[str, Any]
) -> Path:
    """Write a cache atomically (temporary folder, then rename). NaN or Inf is an error."""
    path = Path(path)
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"cache metadata lacks {missing}")
    if "features" not in arrays:
        raise ValueError("a cache needs a 'features' array")
    rows = len(arrays["features"])
    for name, a in arrays.items():
        if len(a) != rows:
            raise ValueError(f"array {name!r} has {len(a)} rows, features has {rows}")
        if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a.reshape(len(a), -1)).all(1))[:5].ravel()
            raise CacheError(f"{meta['modality']}: NaN or Inf in {name!r} at rows {bad.tolist()}")
    for scene_id, r in index.items():
        r = np.asarray(r)
        if len(r) and (r.max() >= rows or r.min() < -1):
            raise ValueError(f"index of {scene_id} points outside the {rows} rows")
    tmp = path.with_name(path.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for name, a in arrays.items():
        np.save(tmp / f"{name}.npy", a)
    full = {
        **meta,
        "cache_version": CACHE_VERSION,
        "rows": rows,
        "arrays": {
            k: {"shape": list(a.shape[1:]), "dtype": str(a.dtype)} for k, a in arrays.items()
        },
        "index": {k: [int(x) for x in v] for k, v in index.items()},
    }
    (tmp / "meta.json").write_text(json.dumps(full))
    if path.exists():
        shutil.rmtree(path)
    tmp.rename(path)
    return path


def open_cache(path: Path, expect: dict[str, Any] | None = None, mmap: bool = True) -> FeatureCache:
    """Open a cache, refusing one whose metadata disagrees with ``expect`` (encoder, source,
    weights, input size, dataset...), with a message naming the stage to re-run."""
    path = Path(path)
    meta_path = path / "meta.json"
    modality = (expect or {}).get("modality", path.name)
    if not meta_path.exists():
        raise CacheError(
            f"{meta_path} not found: the {modality} cache is missing or incomplete; {_rerun(modality)}"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise CacheError(f"{meta_path} is corrupt ({e}); {_rerun(modality)}") from None
    if meta.get("cache_version") != CACHE_VERSION:
        raise CacheError(
            f"{meta_path}: cache version {meta.get('cache_version')} is not {CACHE_VERSION}; {_rerun(modality)}"
        )
    for key, want in (expect or {}).items():
        have = meta.get(key)
        if isinstance(want, tuple):
            want = list(want)
        if have != want:
            raise CacheError(
                f"{path}: the cache was made with {key}={have!r} but the config asks for {want!r}; {_rerun(meta.get('modality', modality))}"
            )
    arrays = {}
    for name, spec in meta["arrays"].items():
        f = path / f"{name}.npy"
        if not f.exists():
            raise CacheError(f"{f} is missing; {_rerun(meta['modality'])}")
        a = np.load(f, mmap_mode="r" if mmap else None)
        if len(a) != meta["rows"] or list(a.shape[1:]) != spec["shape"]:
            raise CacheError(
                f"{f} has shape {a.shape}, meta.json says ({meta['rows']}, {spec['shape']}); {_rerun(meta['modality'])}"
            )
        arrays[name] = a
    return FeatureCache(path, meta, arrays)
