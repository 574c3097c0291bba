"""The featurize stage: frames -> encoder -> one cache per (split, modality), resumable.

Rows are the frame source's distinct (scene, state) items in sorted order, cut into shards of
``shard_size`` rows. Each finished shard is saved (atomically) under ``OUT.partial/`` with a
record of what it holds: the plan it belongs to (a fingerprint of encoder, settings, numeric
path and frames), its row range and a checksum of its arrays. A re-run verifies every shard
there and keeps only those that match this plan and range; one that does not (another plan's,
torn, edited) is made again, so an interrupted run resumes where it stopped. Batches never
straddle two shards, so a resumed cache is identical to an uninterrupted one. At the end the
shards are joined into the cache (``featurize.cache.write_cache``: atomic, NaN/Inf refused,
checksummed) and ``OUT.partial`` goes. One process at a time writes an output: a second run on
the same cache is refused (``pipeline.outputs.output_lock``).

Modules: ``expected`` (cache paths, numeric paths, what a cache must record), ``shards`` (shard
files, their records and row batches), ``compute`` (true float32, prefetched batches); here, the
run: one split into its cache, under ``torchrun`` or not, and the stage over every split.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch

from featurize import registry
from featurize.cache import CacheError, write_cache
from featurize.compute import float32_compute, prefetched
from featurize.config import FeaturizeConfig, settings_record
from featurize.encoders import Encoder, storage_dtype, to_storage
from featurize.expected import (
    DEFAULT_OUT,
    DEFAULT_ROLLOUTS,
    cache_path,
    expected_for,
    numeric_meta,
    spec_record,
)
from featurize.frames import FrameSource
from featurize.shards import BadShard, read_shard, save_shard, shard_batches, shard_file
from pipeline.config import dumps
from pipeline.outputs import clean_stale_temporaries, output_lock, write_text


def _worker_init(_):
    torch.set_num_threads(1)  # decoding workers must not compete with the encoder's threads


def _check_finite(name: str, a: torch.Tensor, rows: np.ndarray, frames: FrameSource, modality: str):
    if a.dtype.is_floating_point:
        bad = (~torch.isfinite(a.reshape(len(a), -1)).all(1)).numpy()
        if bad.any():
            where = [frames.items[int(r)] for r in rows[bad][:5]]
            raise CacheError(f"{modality}: NaN or Inf in {name!r} at (scene, state) {where}")


def _prepare_partial(partial: Path, plan: dict) -> None:
    """Keep ``partial`` only if it belongs to ``plan``; drop temporaries a killed run left (the
    caller holds the output's lock, so no live process writes here)."""
    plan_file = partial / "plan.json"
    if partial.exists():
        try:
            same = json.loads(plan_file.read_text()) == plan
        except (OSError, ValueError):
            same = False
        if not same:
            shutil.rmtree(partial)  # left by a run under other settings: useless
    partial.mkdir(parents=True, exist_ok=True)
    for p in partial.iterdir():
        if p.name.endswith((".tmp", ".tmp.npz")):
            p.unlink()
    write_text(plan_file, json.dumps(plan, sort_keys=True))


def featurize_split(
    frames: FrameSource,
    encoder: Encoder,
    out: Path,
    fcfg: FeaturizeConfig,
    meta: dict | None = None,
    on_shard: Callable[[int], None] | None = None,
    progress: bool = True,
) -> Path:
    """Encode every row of ``frames`` into the cache at ``out`` (resuming from ``out.partial``).
    Refuses (OutputBusyError) while another process writes ``out``.

    Under ``torch.distributed`` (``torchrun``) every rank calls this with the same arguments:
    rank r makes shards r, r + W, r + 2W... of the W ranks into the shared ``out.partial``,
    and rank 0 (holding the output's lock) joins them into the cache once all are made, so the
    cache is the same bytes as a single process's: batches never straddle shards and shards do
    not depend on who made them. The folder must be on storage every rank sees."""
    out = Path(out)
    rank, world = distributed_rank()
    if world == 1:
        with output_lock(out, what=f"featurize {encoder.modality}"):
            clean_stale_temporaries(out)
            return _featurize_locked(frames, encoder, out, fcfg, meta, on_shard, progress)
    with contextlib.ExitStack() as stack:
        if rank == 0:
            stack.enter_context(output_lock(out, what=f"featurize {encoder.modality}"))
            clean_stale_temporaries(out)
        return _featurize_locked(
            frames, encoder, out, fcfg, meta, on_shard, progress and rank == 0, (rank, world)
        )


def distributed_rank() -> tuple[int, int]:
    """(rank, world size) of this process: (0, 1) unless a process group is initialised."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _barrier(world: int) -> None:
    if world > 1:
        import torch.distributed as dist

        dist.barrier()


def _featurize_locked(
    frames, encoder, out, fcfg, meta, on_shard, progress, rank_world=(0, 1)
) -> Path:
    from tqdm import tqdm

    rank, world = rank_world
    rows = len(frames)
    if rows == 0:
        raise ValueError(f"{out}: the frame source has no frames")
    dtypes = {k: storage_dtype(d, fcfg.dtype) for k, (_, d) in encoder.outputs.items()}
    outputs = {k: (tuple(s), dtypes[k]) for k, (s, _) in encoder.outputs.items()}
    desc = encoder.describe()
    plan = {
        "encoder": desc,
        "spec": spec_record(encoder.spec),
        **numeric_meta(fcfg, encoder.spec.precision),
        "dataset_fingerprint": frames.fingerprint(),
        "items": hashlib.sha256(dumps(frames.items).encode()).hexdigest(),
        "inputs": frames.inputs(),
        "shard_size": fcfg.shard_size,
        "batch_size": fcfg.batch_size,
        "dtypes": {k: str(v) for k, v in dtypes.items()},
    }
    plan_id = hashlib.sha256(dumps(plan).encode()).hexdigest()[:16]
    partial = out.with_name(out.name + ".partial")
    if rank == 0:
        _prepare_partial(partial, plan)
    _barrier(world)  # the partial folder is this plan's before any rank writes a shard there

    nshards = -(-rows // fcfg.shard_size)
    span = [(k * fcfg.shard_size, min((k + 1) * fcfg.shard_size, rows)) for k in range(nshards)]
    mine = [k for k in range(nshards) if k % world == rank]
    done = set()
    for k in mine:
        f = shard_file(partial, k)
        if not f.exists():
            continue
        try:
            read_shard(f, plan_id, span[k], outputs)
            done.add(k)
        except BadShard as e:
            print(f"featurize: {f}: {e}; making it again", file=sys.stderr)
            f.unlink()
    todo = [k for k in mine if k not in done]
    batches = shard_batches(todo, rows, fcfg.shard_size, fcfg.batch_size)
    share = sum(span[k][1] - span[k][0] for k in mine)
    bar = tqdm(total=share, initial=share - sum(map(len, batches)), file=sys.stderr,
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
        for batch in loader if fcfg.workers else prefetched(loader):
            row = batch.pop("row").numpy()
            k = int(row[0]) // fcfg.shard_size
            if shard is None:
                shard = k
            with float32_compute():
                result = encoder(batch)
            for name, (shape, _) in encoder.outputs.items():
                a = result[name]
                if a.shape[1:] != tuple(shape):
                    raise RuntimeError(
                        f"{encoder.name} gave {name} of shape {tuple(a.shape[1:])}, declared "
                        f"{shape}"
                    )
                _check_finite(name, a, row, frames, encoder.modality)
                pending[name].append(to_storage(a, dtypes[name]))
            filled += len(row)
            bar.update(len(row))
            if filled == span[shard][1] - span[shard][0]:
                arrays = {n: np.concatenate(v) for n, v in pending.items()}
                save_shard(shard_file(partial, shard), plan_id, span[shard], arrays)
                pending = {n: [] for n in dtypes}
                if on_shard is not None:
                    on_shard(shard)
                filled, shard = 0, None
    bar.close()
    _barrier(world)  # every rank's shards are written
    if rank != 0:
        _barrier(world)  # rank 0 has joined them into the cache
        return out

    arrays = {}
    for name, (shape, dtype) in outputs.items():
        arrays[name] = np.lib.format.open_memmap(
            partial / f"joined-{name}.npy", mode="w+", dtype=dtype, shape=(rows, *shape)
        )
    for k in range(nshards):
        f = shard_file(partial, k)
        try:
            got = read_shard(f, plan_id, span[k], outputs)
        except BadShard as e:  # changed since it was verified: nothing to join safely
            f.unlink(missing_ok=True)
            raise CacheError(f"{f}: {e}; run `dvc repro featurize@{encoder.modality}` again "
                             f"(that shard is made again)") from None  # fmt: skip
        for name, a in got.items():
            arrays[name][span[k][0] : span[k][1]] = a
    full_meta = {
        **{k: desc[k] for k in ("modality", "source", "encoder", "weights_fingerprint")},
        "input_size": desc["input_size"],
        "dataset_fingerprint": plan["dataset_fingerprint"],
        **numeric_meta(fcfg, encoder.spec.precision),
        "spec": plan["spec"],
        "split": out.parent.name,
        **plan["inputs"],
        **frames.row_meta(),
        "shard_size": fcfg.shard_size,
        **(meta or {}),
    }
    saved = {name: partial / f"joined-{name}.npy" for name in outputs}
    write_cache(out, arrays, frames.index(), full_meta, saved=saved)
    del arrays
    shutil.rmtree(partial)
    _barrier(world)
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
    """The DVC stage ``featurize@MODALITY``: one cache per split of ``featurize.splits``.

    Started by ``torchrun`` (``WORLD_SIZE`` > 1) it joins the process group (NCCL on CUDA
    devices, each rank on ``cuda:LOCAL_RANK``; gloo on CPUs) and every rank makes its share
    of each split's shards (``featurize_split``)."""
    from featurize.config import featurize_config
    from pipeline.rollouts.layout import ROLLOUTS_META
    from pipeline.savn_import.switch import rgb_uses_release

    if modality == "rgb" and rgb_uses_release(cfg):  # SAVN's own maps: imported, not encoded
        from pipeline.savn_import.features import rgb_stage

        return rgb_stage(cfg, rollouts, out)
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
    device = device or fcfg.device
    with joined_process_group(device) as device:
        return _run_splits(cfg, fcfg, modality, spec, rollouts, out, device, on_shard, progress)


@contextlib.contextmanager
def joined_process_group(device: str) -> Iterator[str]:
    """Join the ``torchrun`` process group for the block (left again after it), when this
    process was started by one and none is joined yet; gives the device this rank uses."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1 or dist.is_initialized():
        yield device
        return
    cuda = device.startswith("cuda")
    if cuda:
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    dist.init_process_group("nccl" if cuda else "gloo")
    try:
        yield device
    finally:
        dist.destroy_process_group()


def _run_splits(cfg, fcfg, modality, spec, rollouts, out, device, on_shard, progress) -> list[Path]:
    from featurize.encoders import build_encoder
    from featurize.frames import RolloutFrames
    from pipeline.hardware import warn_slow_bfloat16
    from pipeline.provenance import execution_keys, file_fingerprint, provenance
    from pipeline.rollouts.layout import ROLLOUTS_META

    roots = {s: Path(rollouts) / s for s in fcfg.splits}
    encoder = build_encoder(modality, spec, device)
    if spec.precision == "bfloat16":
        warn_slow_bfloat16([f"featurize.{modality}.precision"], device)
    reads = registry.cache_inputs(modality, fcfg)
    if set(reads) - {"rgb"} or ("rgb" in reads) != ("rgb_map" in encoder.needs):
        raise ValueError(
            f"featurize.{modality}: reads the caches {list(reads)}, its encoder needs "
            f"{list(encoder.needs)}; frame sources give only the rgb cache's map (rgb_map)"
        )
    rgb_caches = {}
    if reads:  # every split's rgb cache checked before any work
        rgb_caches = {s: open_rgb_cache(cfg, out, s, rollouts) for s in roots}
    skip = {*execution_keys("featurize"), "modalities", "modality_settings"}
    own = {k: v for k, v in dataclasses.asdict(fcfg).items() if k not in skip}
    settings = {m: settings_record(fcfg.settings(m)) for m in (modality, *reads)}
    paths = []
    for split, root in roots.items():
        frames = RolloutFrames(root, encoder.needs, fcfg.max_frames)
        if split in rgb_caches:
            frames.use_rgb_cache(rgb_caches[split])
        inputs = {str(root / ROLLOUTS_META): file_fingerprint(root / ROLLOUTS_META)}
        meta = {
            # Loader processes change how fast frames are decoded, not what: leaving their
            # number out keeps the bytes of a cache the same however many a run used.
            # Only this modality's settings (and those of the caches it reads), so another
            # modality's settings never change this cache's bytes.
            "featurize": {**own, "settings": settings},
            "provenance": provenance(cfg, stage=f"featurize@{modality}", inputs=inputs),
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
