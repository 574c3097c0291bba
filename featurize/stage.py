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
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import queue
import shutil
import sys
import threading
import zipfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np
import torch

from featurize import openvino, registry
from featurize.cache import CacheError, write_cache
from featurize.config import FeaturizeConfig, ModalityConfig, settings_record
from featurize.encoders import Encoder, storage_dtype
from featurize.frames import FrameSource
from pipeline.config import dumps
from pipeline.outputs import clean_stale_temporaries, output_lock, write_bytes, write_text

DEFAULT_ROLLOUTS = Path("datasets/rollouts")
DEFAULT_OUT = Path("datasets/features")
COMPUTE_PATHS = {
    "float32": "float32; autocast and TF32 off",
    "bfloat16": "float32 pre-processing; network under torch.autocast(bfloat16), channels_last",
}
"""What an encoder computes in, by ``ModalityConfig.precision``. Either way the stage runs it
inside ``float32_compute`` (autocast and TF32 off), so a cache's numbers depend on its weights,
inputs and this setting, not on global torch flags a process happened to set; the bfloat16
path turns autocast on around the network's forward pass only (``RGBMapEncoder``). A cache
records ``compute_precision`` and ``compute_path``; ``expected_for`` asks for both."""
SHARD_RECORD = "__shard__"
"""Key of a shard's own record (plan, row range, checksums) inside its ``.npz``."""


def cache_path(out: Path, split: str, modality: str) -> Path:
    return Path(out) / split / modality


def spec_record(spec: ModalityConfig) -> dict:
    """A modality's resolved settings as meta.json holds them (every key the encoder takes)."""
    return settings_record(spec)


def numeric_meta(fcfg: FeaturizeConfig, precision: str) -> dict:
    """The numeric path of a cache: float storage type and the encoder's compute precision."""
    # OpenVINO's path names its version, the precision it runs and this machine's CPU.
    ov = precision == openvino.PRECISION
    path = openvino.compute_path() if ov else COMPUTE_PATHS[precision]
    return {"storage_dtype": fcfg.dtype, "compute_precision": precision, "compute_path": path}


def expected_meta(encoder_cls_or_enc, spec, dataset_fingerprint: str) -> dict:
    """What ``open_cache(expect=...)`` should ask of a cache made under ``spec``."""
    return {
        "modality": encoder_cls_or_enc.modality,
        "source": encoder_cls_or_enc.source,
        "encoder": encoder_cls_or_enc.name,
        "weights_fingerprint": encoder_cls_or_enc.fingerprint(spec),
        "dataset_fingerprint": dataset_fingerprint,
    }


@contextlib.contextmanager
def float32_compute() -> Iterator[None]:
    """Run the block in true float32: no autocast, no TF32 (CUDA convolutions and matmuls
    default to or may be set to TF32, which changes the features at the 1e-3 level)."""
    matmul, cudnn = torch.get_float32_matmul_precision(), torch.backends.cudnn.allow_tf32
    torch.set_float32_matmul_precision("highest")
    torch.backends.cudnn.allow_tf32 = False
    try:
        with contextlib.ExitStack() as stack:
            stack.enter_context(torch.autocast("cpu", enabled=False))
            if torch.cuda.is_available():
                stack.enter_context(torch.autocast("cuda", enabled=False))
            yield
    finally:
        torch.set_float32_matmul_precision(matmul)
        torch.backends.cudnn.allow_tf32 = cudnn


def shard_batches(
    shards: list[int], rows: int, shard_size: int, batch_size: int
) -> list[list[int]]:
    """Row batches of the given shards, in order; none crosses a shard boundary."""
    out = []
    for k in shards:
        lo, hi = k * shard_size, min((k + 1) * shard_size, rows)
        out += [list(range(i, min(i + batch_size, hi))) for i in range(lo, hi, batch_size)]
    return out


def prefetched(items: Iterable, depth: int = 2) -> Iterator:
    """``items`` produced by a background thread up to ``depth`` ahead of the consumer: with no
    loader processes, decoding the next batch (PyAV decodes without the GIL) overlaps the
    encoder's pass over this one (torch and OpenVINO also run without it). An exception in the
    producer is raised here; a consumer that stops early stops the producer."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(entry) -> bool:
        """Queue ``entry`` unless the consumer has stopped (then it never takes one again)."""
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce():
        try:
            for item in items:
                if not put((item, None)):
                    return
            put((done, None))
        except BaseException as e:  # noqa: BLE001 - re-raised in the consumer
            put((done, e))

    thread = threading.Thread(target=produce, name="featurize-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item, error = q.get()
            if item is done:
                if error is not None:
                    raise error
                return
            yield item
    finally:
        stop.set()
        thread.join()


def _worker_init(_):
    torch.set_num_threads(1)  # decoding workers must not compete with the encoder's threads


# --- Shards --------------------------------------------------------------------------------------


class BadShard(Exception):
    """A shard file that does not hold what this run's plan needs at its place."""


def shard_file(partial: Path, k: int) -> Path:
    return Path(partial) / f"shard-{k:05d}.npz"


def array_sha256(a: np.ndarray) -> str:
    """Checksum of an array's type, shape and values."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.reshape(-1).view(np.uint8).data)
    return h.hexdigest()


def save_shard(path: Path, plan_id: str, rows: tuple[int, int], arrays: dict[str, np.ndarray]):
    """Write a shard and its record atomically, through a temporary unique to this process."""
    record = {
        "plan": plan_id,
        "rows": list(rows),
        "arrays": {n: {"shape": list(a.shape), "dtype": str(a.dtype), "sha256": array_sha256(a)}
                   for n, a in arrays.items()},
    }  # fmt: skip
    buf = io.BytesIO()  # a file object: np.savez would append .npz to a name
    np.savez(buf, **arrays, **{SHARD_RECORD: np.array(json.dumps(record, sort_keys=True))})
    write_bytes(path, buf.getvalue())


def read_shard(
    path: Path, plan_id: str, rows: tuple[int, int], outputs: dict[str, tuple[tuple, np.dtype]]
) -> dict[str, np.ndarray]:
    """The arrays of a shard, verified against its record and what ``plan_id`` puts at
    ``rows``; raises BadShard saying what is wrong (torn, another plan's, other rows, edited)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            record = json.loads(str(z[SHARD_RECORD][()]))
            if not isinstance(record, dict) or not isinstance(record.get("arrays"), dict):
                raise BadShard("its record is not one this stage writes")
            if record.get("plan") != plan_id:
                raise BadShard(f"it was made under another plan ({record.get('plan')})")
            if record.get("rows") != list(rows):
                raise BadShard(f"it holds rows {record.get('rows')}, not {list(rows)}")
            arrays = {n: z[n] for n in outputs}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as e:
        raise BadShard(f"it is torn or unreadable ({type(e).__name__}: {e})") from None
    for n, (shape, dtype) in outputs.items():
        a, want = arrays[n], record["arrays"].get(n, {})
        if a.shape != (rows[1] - rows[0], *shape) or a.dtype != dtype:
            raise BadShard(f"its {n!r} is {a.shape} {a.dtype}, not {(rows[1] - rows[0], *shape)}")
        if array_sha256(a) != want.get("sha256"):
            raise BadShard(f"its {n!r} does not match its checksum")
    return arrays


def _check_finite(name: str, a: np.ndarray, rows: np.ndarray, frames: FrameSource, modality: str):
    if np.issubdtype(a.dtype, np.floating):
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(1)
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
                a = result[name].numpy()
                if a.shape[1:] != tuple(shape):
                    raise RuntimeError(
                        f"{encoder.name} gave {name} of shape {a.shape[1:]}, declared {shape}"
                    )
                _check_finite(name, a, row, frames, encoder.modality)
                pending[name].append(a.astype(dtypes[name]))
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
    write_cache(out, arrays, frames.index(), full_meta)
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
    from pipeline.provenance import file_fingerprint, provenance
    from pipeline.rollouts.layout import ROLLOUTS_META

    roots = {s: Path(rollouts) / s for s in fcfg.splits}
    encoder = build_encoder(modality, spec, device)
    reads = registry.cache_inputs(modality, fcfg)
    if set(reads) - {"rgb"} or ("rgb" in reads) != ("rgb_map" in encoder.needs):
        raise ValueError(
            f"featurize.{modality}: reads the caches {list(reads)}, its encoder needs "
            f"{list(encoder.needs)}; frame sources give only the rgb cache's map (rgb_map)"
        )
    rgb_caches = {}
    if reads:  # every split's rgb cache checked before any work
        rgb_caches = {s: open_rgb_cache(cfg, out, s, rollouts) for s in roots}
    skip = ("workers", "modalities", "modality_settings")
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


def expected_for(cfg, modality: str, split: str, rollouts: Path = DEFAULT_ROLLOUTS) -> dict:
    """``open_cache(path, expect=expected_for(cfg, modality, split))`` for training and
    evaluation: refuses a cache made with another encoder, source, weights, input size, encoder
    setting (``spec``), dataset or subset of it, float storage type or compute precision than
    ``cfg`` asks for."""
    from featurize.config import featurize_config
    from featurize.encoders import encoder_class
    from featurize.frames import dataset_fingerprint
    from pipeline.provenance import file_fingerprint
    from pipeline.rollouts.layout import ROLLOUTS_META

    fcfg = featurize_config(cfg)
    spec = fcfg.modality(modality)
    cls = encoder_class(modality, spec)
    ds = dataset_fingerprint(
        file_fingerprint(Path(rollouts) / split / ROLLOUTS_META), fcfg.max_frames
    )
    return {
        **expected_meta(cls, spec, ds),
        "input_size": cls.input_size_of(spec),
        **numeric_meta(fcfg, cls.compute_precision_of(spec)),
        "spec": spec_record(spec),  # after the numeric path: a refusal names that setting
    }
