"""The featurize stage: frames -> encoder -> one cache per (split, modality), resumable.

Rows are the frame source's distinct (scene, state) items in sorted order, cut into shards of
``shard_size`` rows. Each finished shard is saved (atomically) under ``OUT.partial/`` with the
plan it belongs to; a re-run with the same plan skips the shards that are there, so an
interrupted run resumes where it stopped. Batches never straddle two shards, so a resumed
cache is identical to an uninterrupted one. At the end the shards are joined into the cache
(``featurize.cache.write_cache``: atomic, NaN/Inf refused) and ``OUT.partial`` goes.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from featurize.cache import CacheError, write_cache
from featurize.config import FeaturizeConfig
from featurize.encoders import Encoder, storage_dtype
from featurize.frames import FrameSource
from pipeline.config import dumps

DEFAULT_ROLLOUTS = Path("datasets/rollouts")
DEFAULT_OUT = Path("datasets/features")


def cache_path(out: Path, split: str, modality: str) -> Path:
    return Path(out) / split / modality


def expected_meta(encoder_cls_or_enc, spec, dataset_fingerprint: str) -> dict:
    """What ``open_cache(expect=...)`` should ask of a cache made under ``spec``."""
    return {
        "modality": encoder_cls_or_enc.modality,
        "source": encoder_cls_or_enc.source,
        "encoder": encoder_cls_or_enc.name,
        "weights_fingerprint": encoder_cls_or_enc.fingerprint(spec),
        "dataset_fingerprint": dataset_fingerprint,
    }


def shard_batches(
    shards: list[int], rows: int, shard_size: int, batch_size: int
) -> list[list[int]]:
    """Row batches of the given shards, in order; none crosses a shard boundary."""
    out = []
    for k in shards:
        lo, hi = k * shard_size, min((k + 1) * shard_size, rows)
        out += [list(range(i, min(i + batch_size, hi))) for i in range(lo, hi, batch_size)]
    return out


def _worker_init(_):
    torch.set_num_threads(1)  # decoding workers must not compete with the encoder's threads


def _save_shard(partial: Path, k: int, arrays: dict[str, np.ndarray]) -> None:
    tmp = partial / f"shard-{k:05d}.tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, partial / f"shard-{k:05d}.npz")


def _check_finite(name: str, a: np.ndarray, rows: np.ndarray, frames: FrameSource, modality: str):
    if np.issubdtype(a.dtype, np.floating):
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(1)
        if bad.any():
            where = [frames.items[int(r)] for r in rows[bad][:5]]
            raise CacheError(f"{modality}: NaN or Inf in {name!r} at (scene, state) {where}")


def featurize_split(
    frames: FrameSource,
    encoder: Encoder,
    out: Path,
    fcfg: FeaturizeConfig,
    meta: dict | None = None,
    on_shard: Callable[[int], None] | None = None,
    progress: bool = True,
) -> Path:
    """Encode every row of ``frames`` into the cache at ``out`` (resuming from ``out.partial``)."""
    from tqdm import tqdm

    out = Path(out)
    rows = len(frames)
    if rows == 0:
        raise ValueError(f"{out}: the frame source has no frames")
    dtypes = {k: storage_dtype(d, fcfg.dtype) for k, (_, d) in encoder.outputs.items()}
    desc = encoder.describe()
    plan = {
        "encoder": desc,
        "dataset_fingerprint": frames.fingerprint(),
        "items": hashlib.sha256(dumps(frames.items).encode()).hexdigest(),
        "inputs": frames.inputs(),
        "shard_size": fcfg.shard_size,
        "batch_size": fcfg.batch_size,
        "dtypes": {k: str(v) for k, v in dtypes.items()},
    }
    partial = out.with_name(out.name + ".partial")
    plan_file = partial / "plan.json"
    if partial.exists() and (not plan_file.exists() or json.loads(plan_file.read_text()) != plan):
        shutil.rmtree(partial)  # left by a run under other settings: useless
    partial.mkdir(parents=True, exist_ok=True)
    plan_file.write_text(json.dumps(plan))

    nshards = -(-rows // fcfg.shard_size)
    done = {k for k in range(nshards) if (partial / f"shard-{k:05d}.npz").exists()}
    todo = [k for k in range(nshards) if k not in done]
    batches = shard_batches(todo, rows, fcfg.shard_size, fcfg.batch_size)
    bar = tqdm(total=rows, initial=rows - sum(map(len, batches)), file=sys.stderr,
               desc=f"featurize {encoder.modality} {out.parent.name}", disable=not progress)  # fmt: skip
    if batches:
        loader = torch.utils.data.DataLoader(
            frames,
            batch_sampler=batches,
            num_workers=fcfg.workers,
            worker_init_fn=_worker_init if fcfg.workers else None,
            prefetch_factor=4 if fcfg.workers else None,
        )
        pending: dict[str, list[np.ndarray]] = {k: [] for k in dtypes}
        filled, shard = 0, None
        for batch in loader:
            row = batch.pop("row").numpy()
            k = int(row[0]) // fcfg.shard_size
            if shard is None:
                shard = k
            result = encoder(batch)
            for name, (shape, _) in encoder.outputs.items():
                a = result[name].numpy()
                if a.shape[1:] != tuple(shape):
                    raise RuntimeError(
                        f"{encoder.name} gave {name} of shape {a.shape[1:]}, declared {shape}"
                    )
                _check_finite(name, a, row, frames, encoder.modality)
                pending[name].append(a.astype(dtypes[name]))
            filled += len(row)
            bar.update(len(row))
            if filled == min((shard + 1) * fcfg.shard_size, rows) - shard * fcfg.shard_size:
                _save_shard(partial, shard, {n: np.concatenate(v) for n, v in pending.items()})
                pending = {n: [] for n in dtypes}
                if on_shard is not None:
                    on_shard(shard)
                filled, shard = 0, None
    bar.close()

    arrays = {}
    for name, (shape, _) in encoder.outputs.items():
        a = np.lib.format.open_memmap(
            partial / f"joined-{name}.npy", mode="w+", dtype=dtypes[name], shape=(rows, *shape)
        )
        for k in range(nshards):
            with np.load(partial / f"shard-{k:05d}.npz") as z:
                a[k * fcfg.shard_size : k * fcfg.shard_size + len(z[name])] = z[name]
        arrays[name] = a
    full_meta = {
        **{k: desc[k] for k in ("modality", "source", "encoder", "weights_fingerprint")},
        "input_size": desc["input_size"],
        "dataset_fingerprint": plan["dataset_fingerprint"],
        "split": out.parent.name,
        **plan["inputs"],
        **frames.row_meta(),
        "shard_size": fcfg.shard_size,
        **(meta or {}),
    }
    write_cache(out, arrays, frames.index(), full_meta)
    del arrays
    shutil.rmtree(partial)
    return out


def run_featurize(
    cfg,
    modality: str,
    rollouts: Path = DEFAULT_ROLLOUTS,
    out: Path = DEFAULT_OUT,
    device: str | None = None,
    workers: int | None = None,
    on_shard: Callable[[int], None] | None = None,
    progress: bool = True,
) -> list[Path]:
    """The DVC stage ``featurize@MODALITY``: one cache per split of ``featurize.splits``."""
    import dataclasses

    from featurize.config import featurize_config
    from featurize.encoders import build_encoder
    from featurize.frames import RolloutFrames
    from pipeline.provenance import file_fingerprint, provenance
    from pipeline.rollouts.writer import ROLLOUTS_META

    fcfg = featurize_config(cfg)
    if workers is not None:
        fcfg = dataclasses.replace(fcfg, workers=workers)
    spec = fcfg.modality(modality)
    roots = {s: Path(rollouts) / s for s in fcfg.splits}
    for root in roots.values():
        if not (root / ROLLOUTS_META).exists():
            raise FileNotFoundError(
                f"{root} is not a finished rollout dataset: run `dvc repro rollouts` first"
            )
    if fcfg.threads:
        torch.set_num_threads(fcfg.threads)
    encoder = build_encoder(modality, spec, device or fcfg.device)
    rgb_caches = {}
    if "rgb_map" in encoder.needs:  # every split's rgb cache checked before any work
        rgb_caches = {s: open_rgb_cache(cfg, out, s, rollouts) for s in roots}
    paths = []
    for split, root in roots.items():
        frames = RolloutFrames(root, encoder.needs, fcfg.max_frames)
        if split in rgb_caches:
            frames.use_rgb_cache(rgb_caches[split])
        inputs = {str(root / ROLLOUTS_META): file_fingerprint(root / ROLLOUTS_META)}
        meta = {
            "featurize": dataclasses.asdict(fcfg),
            "provenance": provenance(cfg, stage="featurize", inputs=inputs),
        }
        path = cache_path(out, split, modality)
        paths.append(featurize_split(frames, encoder, path, fcfg, meta, on_shard, progress))
    return paths


def open_rgb_cache(cfg, out: Path, split: str, rollouts: Path = DEFAULT_ROLLOUTS):
    """The rgb cache of ``split`` that the region sensor pools from (``backbone: cache``),
    refused (CacheError naming ``featurize@rgb``) when it is missing or was made from another
    dataset, subset, encoder, weights or input size than ``featurize.rgb`` asks for now."""
    from featurize.cache import open_cache

    path = cache_path(out, split, "rgb")
    try:
        return open_cache(path, expect=expected_for(cfg, "rgb", split, rollouts))
    except CacheError as e:
        raise CacheError(
            f"the region features are pooled from the rgb cache (featurize.region.backbone: "
            f"cache), and it is not usable: {e}"
        ) from None


def expected_for(cfg, modality: str, split: str, rollouts: Path = DEFAULT_ROLLOUTS) -> dict:
    """``open_cache(path, expect=expected_for(cfg, modality, split))`` for training: refuses a
    cache made with another encoder, weights, input size or dataset than ``cfg`` asks for."""
    from featurize.config import featurize_config
    from featurize.encoders import ENCODERS, encoder_name
    from featurize.frames import dataset_fingerprint
    from pipeline.provenance import file_fingerprint
    from pipeline.rollouts.writer import ROLLOUTS_META

    fcfg = featurize_config(cfg)
    spec = fcfg.modality(modality)
    cls = ENCODERS[(modality, spec.source, encoder_name(modality, spec))]
    ds = dataset_fingerprint(
        file_fingerprint(Path(rollouts) / split / ROLLOUTS_META), fcfg.max_frames
    )
    return {**expected_meta(cls, spec, ds), "input_size": cls.input_size_of(spec)}
