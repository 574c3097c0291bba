"""Cached features gathered by global state index: training never runs an encoder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from featurize.cache import CacheError, FeatureCache, open_cache
from pipeline.errors import UserError
from pipeline.sim.appearance import appearance_key


def expected_cache(cfg, modality: str, split: str, scenes: list, rollouts: Path | str) -> dict:
    """What the ``modality`` cache of ``split`` must say it was made with (encoder, source,
    weights, input size, numeric path, dataset fingerprint) under ``cfg``'s featurize section;
    generated caches (source ``synthetic``, ``train.synthetic``) are fingerprinted by scenes."""
    from featurize.expected import expected_for
    from pipeline.rollouts.layout import ROLLOUTS_META
    from train.synthetic import SYNTHETIC, expected_synthetic

    spec = cfg.section("featurize").get(modality) or {}
    if isinstance(spec, dict) and spec.get("source") == SYNTHETIC:
        return expected_synthetic(modality, scenes)
    meta = Path(rollouts) / split / ROLLOUTS_META
    if not meta.exists():
        raise UserError(
            f"{meta} not found: the {modality} cache of {split} cannot be checked against the "
            f"rollout dataset it was made from; run `dvc repro rollouts` (or `dvc pull`), or "
            f"point train.rollouts at the datasets"
        )
    return expected_for(cfg, modality, split, rollouts)


def open_split_caches(
    cfg, split: str, modalities: tuple[str, ...], scenes: list, root: Path | str, rollouts
) -> dict:
    """``{modality: FeatureCache}`` for one split, each checked against what ``cfg`` expects
    (``expected_cache``) and for finite values; a missing or mismatched cache names the stage."""
    out = {}
    for m in modalities:
        path = Path(root) / split / m
        if not (path / "meta.json").exists():
            raise UserError(
                f"no {m} feature cache at {path}: this variant needs it; run "
                f"`dvc repro featurize@{m}` (or `python -m pipeline featurize --modality {m}`)"
            )
        expect = expected_cache(cfg, m, split, scenes, rollouts)
        try:
            out[m] = open_cache(path, expect=expect)
        except CacheError as e:
            raise UserError(str(e)) from None
        out[m].expected = expect  # what ``fingerprints`` records in a checkpoint
    return out


def array_shapes(caches: dict[str, FeatureCache]) -> dict[str, dict[str, list[int]]]:
    """Per modality, per array, the per-row shape: what the processors are built from."""
    return {m: {k: list(a.shape[1:]) for k, a in c.arrays.items()} for m, c in caches.items()}


ENCODER_KEYS = ("encoder", "source", "weights_fingerprint", "input_size")
"""Fingerprint keys that must agree between the caches a policy was trained on and those it
is evaluated on (the dataset fingerprint differs from split to split by design)."""


def fingerprints(caches: dict[str, FeatureCache]) -> dict[str, dict]:
    """What each cache was made from: the keys ``open_cache`` checked, as stored in its meta."""
    out = {}
    for m, c in caches.items():
        checked = [k for k in getattr(c, "expected", {}) if k != "modality"]
        keys = list(dict.fromkeys([*ENCODER_KEYS, *checked, "dataset_fingerprint"]))
        out[m] = {k: c.meta.get(k) for k in keys}
    return out


def check_same_encoders(trained_on: dict[str, dict], caches: dict[str, FeatureCache], where):
    """Refuse caches made by other encoders (or weights, input size, numeric path) than the
    ones a checkpoint was trained on."""
    for m, want in trained_on.items():
        if m not in caches:
            continue
        have = caches[m].meta
        for k, v in want.items():
            if k == "dataset_fingerprint":
                continue
            if have.get(k) != v:
                raise UserError(
                    f"{caches[m].path}: made with {k}={have.get(k)!r}, but {where} was trained "
                    f"on caches with {k}={v!r}; re-run `dvc repro featurize@{m}` with the "
                    f"checkpoint's encoder settings, or retrain (`dvc repro train@VARIANT`)"
                )


def appearances_of(cache: FeatureCache, scene_ids: list[str]) -> int:
    """How many appearance samples ``cache`` holds for every one of ``scene_ids`` (rows under
    ``appearance_key(scene, a)`` for a = 0..A-1; 1 for a cache of scenes as generated)."""
    index = cache.meta["index"]
    a = 1
    while scene_ids and all(appearance_key(s, a) in index for s in scene_ids):
        a += 1
    return a


class FeatureStore:
    """Rows of every modality's cache for the global states of ``GraphTables``.

    Caches up to ``preload_bytes`` in all are copied to the device once, in their stored dtype
    (float16 stays float16: half the memory); ``gather`` indexes the rows of a batch of states
    and returns float32. Larger ones stay memory-mapped and are read row by row.

    A gather in a dtype no wider than the stored one (bfloat16 from float16, for the
    behaviour-cloning steps under autocast) converts each preloaded features array once, while
    the copy fits in what ``preload_bytes`` leaves, and indexes the copy from then on: the same
    values as converting each batch, without a pass over every batch. A copy of (C, H, W) maps
    is laid out channels-last, (N, H, W, C) in memory, and its batches come back as channels-last
    (N, C, H, W) views, so a 1x1 convolution written as a matrix product over the channels
    (``train.processors.pointwise``) reads them without a transposing copy.
    :meth:`drop_converted` frees the copies.

    Caches of several appearance samples per scene (training caches of
    ``rollouts.appearances`` > 1) hold a row per (appearance, state): ``gather`` reads each
    state under an appearance drawn uniformly per state and call from torch's generator (which
    training seeds per update, so a resumed run draws the same), or under ``appearance`` when
    it is set.
    """

    def __init__(
        self,
        caches: dict[str, FeatureCache],
        scene_ids: list[str],
        device="cpu",
        preload_bytes: int = 6 << 30,
        appearance: int | None = None,
    ):
        self.device = torch.device(device)
        self.rows, self.arrays = {}, {}
        samples = {m: appearances_of(c, scene_ids) for m, c in caches.items()}
        if len(set(samples.values())) > 1:
            raise UserError(
                f"the caches hold different numbers of appearance samples per scene "
                f"({samples}): they were made from other rollouts; run `dvc repro featurize@M` "
                f"for each of them"
            )
        self.appearances = next(iter(samples.values()), 1)
        if appearance is not None and not 0 <= appearance < self.appearances:
            raise UserError(
                f"appearance {appearance}: the caches hold {self.appearances} sample(s) per scene"
            )
        self.appearance = appearance
        for m, cache in caches.items():
            # (appearances, states): the row of each global state under each sample.
            self.rows[m] = np.stack(
                [
                    np.concatenate([cache.rows_for(appearance_key(s, a)) for s in scene_ids])
                    for a in range(self.appearances)
                ]
            )
            self.arrays[m] = cache.arrays
        self.modalities = tuple(caches)
        # Small caches are copied to the device once, so a step gathers with one index_select
        # per array (no host round trip); large ones stay memory-mapped.
        total = sum(a.nbytes for c in caches.values() for a in c.arrays.values())
        self.tensors = None
        self.converted: dict[tuple[str, str], torch.Tensor] = {}
        self.convert_budget = preload_bytes - total
        """Bytes left for converted copies (0 or less: every batch is converted)."""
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
            if rows.shape[-1] != num_states:
                raise UserError(
                    f"{m} cache indexes {rows.shape[-1]} states of these scenes, the scenes have "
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

    def gather(
        self, states: torch.Tensor, dtype: torch.dtype = torch.float32
    ) -> dict[str, dict[str, torch.Tensor]]:
        """``{modality: {array: (N, *shape)}}`` for global ``states`` (N,). ``features`` in
        ``dtype`` (bfloat16 for a forward pass under bfloat16 autocast: one conversion from
        the stored float16, not two), other float arrays (boxes, masks) in float32."""
        sample = self._samples(states)
        if self.tensors is not None:
            out = {}
            for m, arrays in self.tensors.items():
                r = self.row_tensors[m][0 if sample is None else sample, states]
                out[m] = {k: self._preloaded_rows(m, k, a, r, _dtype(k, dtype))
                          for k, a in arrays.items()}  # fmt: skip
            return out
        idx = states.cpu().numpy()
        if isinstance(sample, torch.Tensor):
            sample = sample.cpu().numpy()
        elif sample is None:
            sample = 0
        out = {}
        for m, arrs in self.arrays.items():
            r = self.rows[m][sample, idx]
            keep = r >= 0
            out[m] = {}
            for k, a in arrs.items():
                rows = np.asarray(a[np.maximum(r, 0)])
                rows[~keep] = 0
                t = self._to_torch(rows)
                out[m][k] = t.to(_dtype(k, dtype)) if t.is_floating_point() else t
        return out

    def _preloaded_rows(
        self, m: str, k: str, a: torch.Tensor, rows: torch.Tensor, dtype: torch.dtype
    ) -> torch.Tensor:
        """Rows ``rows`` of the preloaded array ``a`` (modality ``m``, array ``k``) in ``dtype``
        (float arrays; others keep theirs), from its converted copy where there is one."""
        if not a.is_floating_point() or dtype == a.dtype:
            return a.index_select(0, rows)
        copy = self.converted.get((m, k))
        if copy is None or copy.dtype != dtype:
            copy = self._convert(m, k, a, dtype)
        if copy is None:
            return a.index_select(0, rows).to(dtype)
        picked = copy.index_select(0, rows)
        return picked.permute(0, 3, 1, 2) if a.dim() == 4 else picked

    def _convert(self, m: str, k: str, a: torch.Tensor, dtype: torch.dtype) -> torch.Tensor | None:
        """``a`` converted to ``dtype`` once (channels-last in memory for 4-D maps), when
        ``dtype`` is no wider than ``a``'s and the copy fits the budget; else None."""
        if k != "features" or dtype.itemsize > a.dtype.itemsize:
            return None
        old = self.converted.pop((m, k), None)
        if old is not None:
            self.convert_budget += old.nbytes
        need = a.numel() * dtype.itemsize
        if need > self.convert_budget:
            return None
        self.convert_budget -= need
        src = a.permute(0, 2, 3, 1) if a.dim() == 4 else a
        copy = src.to(dtype).contiguous()
        self.converted[(m, k)] = copy
        return copy

    def drop_converted(self) -> None:
        """Free the converted copies (a later gather in their dtype converts again)."""
        self.convert_budget += sum(c.nbytes for c in self.converted.values())
        self.converted.clear()

    def _samples(self, states: torch.Tensor) -> torch.Tensor | int | None:
        """The appearance sample each state is read under (None: the only one)."""
        if self.appearances == 1:
            return None
        if self.appearance is not None:
            return self.appearance
        return torch.randint(self.appearances, states.shape, device=states.device)


def _dtype(array: str, features: torch.dtype) -> torch.dtype:
    return features if array == "features" else torch.float32
