"""Cached features gathered by global state index: training never runs an encoder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from featurize.cache import CacheError, FeatureCache, open_cache
from pipeline.cli import UserError


def open_split_caches(root: Path | str, split: str, modalities: tuple[str, ...]) -> dict:
    """``{modality: FeatureCache}`` for one split; a missing cache names the stage to run."""
    out = {}
    for m in modalities:
        path = Path(root) / split / m
        if not (path / "meta.json").exists():
            raise UserError(
                f"no {m} feature cache at {path}: this variant needs it; run "
                f"`dvc repro featurize@{m}` (or `python -m pipeline featurize --modality {m}`)"
            )
        try:
            out[m] = open_cache(path, expect={"modality": m})
        except CacheError as e:
            raise UserError(str(e)) from None
    return out


def array_shapes(caches: dict[str, FeatureCache]) -> dict[str, dict[str, list[int]]]:
    """Per modality, per array, the per-row shape: what the processors are built from."""
    return {m: {k: list(a.shape[1:]) for k, a in c.arrays.items()} for m, c in caches.items()}


def fingerprints(caches: dict[str, FeatureCache]) -> dict[str, dict]:
    keys = ("encoder", "source", "weights_fingerprint", "input_size", "dataset_fingerprint")
    return {m: {k: c.meta.get(k) for k in keys} for m, c in caches.items()}


class FeatureStore:
    """Rows of every modality's cache for the global states of ``GraphTables``.

    Caches up to ``preload_bytes`` in all are copied to the device once, in their stored dtype
    (float16 stays float16: half the memory); ``gather`` indexes the rows of a batch of states
    and returns float32. Larger ones stay memory-mapped and are read row by row.
    """

    def __init__(
        self,
        caches: dict[str, FeatureCache],
        scene_ids: list[str],
        device="cpu",
        preload_bytes: int = 6 << 30,
    ):
        self.device = torch.device(device)
        self.rows, self.arrays = {}, {}
        for m, cache in caches.items():
            rows = np.concatenate([cache.rows_for(s) for s in scene_ids])
            self.rows[m] = rows
            self.arrays[m] = cache.arrays
        self.modalities = tuple(caches)
        # Small caches are copied to the device once, so a step gathers with one index_select
        # per array (no host round trip); large ones stay memory-mapped.
        total = sum(a.nbytes for c in caches.values() for a in c.arrays.values())
        self.tensors = None
        if total <= preload_bytes:
            # One extra all-zero row at the end stands for the states without a frame.
            self.tensors = {
                m: {
                    k: self._to_torch(
                        np.concatenate([np.asarray(a), np.zeros_like(a[:1])]), keep_dtype=True
                    )
                    for k, a in self.arrays[m].items()
                }
                for m in self.modalities
            }
            self.row_tensors = {
                m: torch.from_numpy(
                    np.where(r < 0, len(next(iter(self.arrays[m].values()))), r)
                ).to(self.device)
                for m, r in self.rows.items()
            }

    def _to_torch(self, a: np.ndarray, keep_dtype: bool = False) -> torch.Tensor:
        if a.dtype.kind != "f":
            return torch.from_numpy(a).to(self.device, torch.bool)
        t = torch.from_numpy(a)
        return t.to(self.device) if keep_dtype else t.to(self.device, torch.float32)

    def check_states(self, num_states: int, missing: str = "error") -> float:
        """Refuse a cache made from other scenes; states without a frame are an error or,
        with ``missing="zero"``, read as all-zero rows. Returns the covered fraction."""
        covered = 1.0
        for m, rows in self.rows.items():
            if len(rows) != num_states:
                raise UserError(
                    f"{m} cache indexes {len(rows)} states of these scenes, the scenes have "
                    f"{num_states}: the cache was made from other scenes; run "
                    f"`dvc repro featurize@{m}`"
                )
            if (rows < 0).any() and missing == "error":
                raise UserError(
                    f"{m} cache lacks features for {(rows < 0).sum()} of {num_states} states; "
                    f"training needs every state (rollouts policy `coverage`, featurize "
                    f"max_frames 0), or train.missing_features: zero; run `dvc repro featurize@{m}`"
                )
            covered = min(covered, float((rows >= 0).mean()))
        return covered

    def gather(self, states: torch.Tensor) -> dict[str, dict[str, torch.Tensor]]:
        """``{modality: {array: (N, *shape)}}`` for global ``states`` (N,)."""
        if self.tensors is not None:
            out = {}
            for m, arrays in self.tensors.items():
                r = self.row_tensors[m][states]
                out[m] = {k: a[r].float() if a.is_floating_point() else a[r]
                          for k, a in arrays.items()}  # fmt: skip
            return out
        idx = states.cpu().numpy()
        out = {}
        for m, arrs in self.arrays.items():
            r = self.rows[m][idx]
            keep = r >= 0
            out[m] = {}
            for k, a in arrs.items():
                rows = np.asarray(a[np.maximum(r, 0)])
                rows[~keep] = 0
                out[m][k] = self._to_torch(rows)
        return out
