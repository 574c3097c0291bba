"""``python -m pipeline bench featurize``: frames/s of every encoder of the profile, end to end.

For each encoder, side by side on the same frames and batch size: decoding alone (LeRobot,
pyav), the bare forward pass on batches already in memory, and the whole stage
(``featurize_split``: decode, encode, shard, write) with no loader processes (decoding in a
thread ahead of the encoder) and with one (``workers1``). Also the cache's disk
size per 1000 frames.

Then the rgb encoder's numeric paths side by side (``bench_rgb_paths``): float32 with
per-frame decoding (the stage as it was), float32 with batched decoding, the fast path (the
profile's ``precision``, ``openvino_bfloat16`` if that is float32) and torch's bfloat16
autocast when the fast path is another one, each end to end and bare, and their features
against float32's. The last JSON object holds ``fp32_frames_per_s``,
``frames_per_s``, ``speedup_vs_fp32``, ``end_to_end_over_bare`` and ``cosine_vs_fp32``, and
``end_to_end_ceiling_over_bare``: what end to end could reach at best with decoding and the
encoder sharing the machine's cores (``ceiling_over_bare``), from the measured decoding and
forward rates.

Frames come from ``datasets/rollouts/val`` when it is there (the validation split), else from
a random-policy split recorded here at the profile's render size.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from featurize.compute import float32_compute
from featurize.stage import featurize_split
from pipeline.bench import benchmark


def _record(cfg, root: Path, frames: int) -> Path:
    from pipeline.rollouts.config import rollouts_config
    from pipeline.rollouts.writer import write_rollouts
    from pipeline.sim.scene import generate_scene
    from pipeline.sim.store import save_scene

    sid = "FloorPlan1"
    save_scene(generate_scene(sid, cfg), root / "scenes", cfg)
    rcfg = dataclasses.replace(
        rollouts_config(cfg), policy="random", random_steps=frames, scenes=(sid,),
        splits=("train",), workers=1,
    )  # fmt: skip
    write_rollouts(cfg, rcfg, root / "scenes", root / "rollouts", progress=False)
    return root / "rollouts" / "train"


def _dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def synthetic_batch(frames, size: int) -> dict[str, torch.Tensor]:
    """Zeros shaped like a batch of ``frames`` (render size and object slots from its meta)."""
    meta = frames.dataset.meta
    h, w, k = meta["render"]["height"], meta["render"]["width"], meta["rollouts"]["max_objects"]
    full = {
        "image_size": torch.tensor([[h, w]] * size),
        "rgb": torch.zeros(size, h, w, 3, dtype=torch.uint8),
        "depth": torch.ones(size, h, w),
        "semantic": torch.zeros(size, h, w, dtype=torch.uint8),
        "objects.class": torch.full((size, k), -1, dtype=torch.int32),
        "objects.box": torch.full((size, k, 4), -1, dtype=torch.int32),
        "objects.pixels": torch.zeros(size, k, dtype=torch.int32),
        "objects.distance": torch.full((size, k), -1.0),
    }
    if frames.rgb_cache is not None:
        full["rgb_map"] = torch.zeros(size, *frames.rgb_cache.shape, dtype=torch.float16)
    return {key: full[key] for key in frames.keys}


def _end_to_end(frames, enc, fcfg, path: Path) -> float:
    """Frames/s of the whole stage (decode, encode, shard, join, write) into a fresh ``path``."""
    shutil.rmtree(path.parent.parent, ignore_errors=True)
    t = time.perf_counter()
    featurize_split(frames, enc, path, fcfg, progress=False)
    return len(frames) / (time.perf_counter() - t)


def _bare(enc, batches) -> float:
    """Frames/s of the encoder alone on batches already in memory."""
    with float32_compute():
        t = time.perf_counter()
        for b in batches:
            enc(b)
    return sum(len(next(iter(b.values()))) for b in batches) / (time.perf_counter() - t)


def bench_encoder(
    frames_root: Path, modality: str, spec, fcfg, out: Path, limit: int, rgb_cache=None
) -> dict:
    from featurize.cache import open_cache
    from featurize.encoders import build_encoder
    from featurize.frames import RolloutFrames

    enc = build_encoder(modality, spec, fcfg.device)
    frames = RolloutFrames(frames_root, enc.needs, limit)
    if "rgb_map" in enc.needs:  # region pooled from the rgb cache the rgb bench just wrote
        if rgb_cache is None:
            raise ValueError(f"{modality} pools from the rgb cache: bench rgb first")
        frames.use_rgb_cache(open_cache(rgb_cache))
    n = len(frames)
    res = {"frames": n, "precision": spec.precision}
    _warm_up(enc, frames, fcfg)
    # Forked loader workers first: LeRobot warns that decoding video in the parent process
    # before forking workers can crash them.
    for workers in sorted({0, max(fcfg.workers, 1)}, reverse=True):
        path = out / f"w{workers}" / "train" / modality
        fps = _end_to_end(frames, enc, dataclasses.replace(fcfg, workers=workers), path)
        res[f"end_to_end_fps_workers{workers}"] = round(fps, 2)
        res["mb_per_1000_frames"] = round(_dir_bytes(path) / n * 1000 / 2**20, 2)
    loader = torch.utils.data.DataLoader(frames, batch_size=fcfg.batch_size, num_workers=0)
    t = time.perf_counter()
    batches = [{k: v for k, v in b.items() if k != "row"} for b in loader]
    res["decode_fps"] = round(n / (time.perf_counter() - t), 2)
    bare = _bare(enc, batches)
    res["forward_fps"] = round(bare, 2)
    for k in [k for k in res if k.startswith("end_to_end_fps_workers")]:
        res[k.replace("end_to_end_fps", "ratio")] = round(res[k] / bare, 3)
    return res


def _warm_up(enc, frames, fcfg) -> None:
    """Kernels for both batch shapes the run will see (no decoding)."""
    n = len(frames)
    with float32_compute():
        for size in {fcfg.batch_size, n % fcfg.batch_size or fcfg.batch_size}:
            enc(synthetic_batch(frames, size))


def fidelity(a: np.ndarray, ref: np.ndarray) -> dict:
    """Per-row cosine similarity (mean, min) and relative error ||a - ref|| / ||ref|| of
    features ``a`` against ``ref`` (float32 maths on the stored values)."""
    a = np.asarray(a, np.float32).reshape(len(a), -1)
    ref = np.asarray(ref, np.float32).reshape(len(ref), -1)
    cos = (a * ref).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(ref, axis=1) + 1e-12)
    return {
        "cosine_mean": round(float(cos.mean()), 5),
        "cosine_min": round(float(cos.min()), 5),
        "relative_error": round(float(np.linalg.norm(a - ref) / np.linalg.norm(ref)), 5),
    }


def ceiling_over_bare(forward_fps: float, decode_fps: float, threads: int, cpus: int) -> float:
    """The most end to end can reach of the bare forward when decoding (one thread, at
    ``decode_fps``) and the encoder (``threads`` threads, at ``forward_fps``) share ``cpus``
    cores: the encoder's pass and the decoding need ``threads / forward_fps + 1 / decode_fps``
    core-seconds a frame, done at best on ``min(cpus, threads + 1)`` cores at once, and never
    faster than the forward alone or the one decoding thread."""
    work = threads / forward_fps + 1 / decode_fps
    fps = min(forward_fps, decode_fps, min(cpus, threads + 1) / work)
    return fps / forward_fps


def bench_rgb_paths(frames_root: Path, spec, fcfg, out: Path, limit: int, repeats: int) -> dict:
    """The rgb encoder's float32 path as it was (per-frame decoding) against the fast path
    (``spec``'s precision, a batch's frames decoded in one pass), side by side: end to end
    with ``featurize.workers`` loader processes and the bare forward pass of each, alternated
    ``repeats`` times (best of each kept: the machine is shared), and the stored features'
    fidelity against float32."""
    from featurize.cache import open_cache
    from featurize.encoders import build_encoder
    from featurize.frames import RolloutFrames

    fast_spec = spec if spec.precision != "float32" else dataclasses.replace(
        spec, precision="openvino_bfloat16")  # fmt: skip
    paths = {
        "fp32": (dataclasses.replace(spec, precision="float32"), False),
        "fp32_batch_decode": (dataclasses.replace(spec, precision="float32"), True),
        "fast": (fast_spec, True),
    }
    if fast_spec.precision != "bfloat16":
        paths["torch_bf16"] = (dataclasses.replace(spec, precision="bfloat16"), True)
    encs = {k: build_encoder("rgb", s, fcfg.device) for k, (s, _) in paths.items()}
    frames = {}
    for k, (_, batched) in paths.items():
        frames[k] = RolloutFrames(frames_root, encs[k].needs, limit)
        frames[k].batch_decode = batched
    n = len(frames["fp32"])
    for k in paths:
        _warm_up(encs[k], frames[k], fcfg)
    e2e = {k: 0.0 for k in paths}
    for _ in range(repeats):
        for k in paths:
            path = out / k / "train" / "rgb"
            e2e[k] = max(e2e[k], _end_to_end(frames[k], encs[k], fcfg, path))
    # Decoding alone, as the fast path decodes (a batch's frames in one pass per video file).
    loader = torch.utils.data.DataLoader(frames["fast"], batch_size=fcfg.batch_size)
    decode_fps = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        batches = [{k: v for k, v in b.items() if k != "row"} for b in loader]
        decode_fps = max(decode_fps, n / (time.perf_counter() - t))
    bare = {k: 0.0 for k in ("fp32", "fast", "torch_bf16") if k in paths}
    for _ in range(repeats):
        for k in bare:
            bare[k] = max(bare[k], _bare(encs[k], batches))
    # The caches of the last repeats are the stage's own output (float16 storage).
    ref = open_cache(out / "fp32" / "train" / "rgb").features
    got = open_cache(out / "fast" / "train" / "rgb").features
    same = open_cache(out / "fp32_batch_decode" / "train" / "rgb").features
    fid = fidelity(got, ref)
    torch_bf16 = {}
    if "torch_bf16" in paths:
        tb = open_cache(out / "torch_bf16" / "train" / "rgb").features
        torch_bf16 = {
            "torch_bf16_frames_per_s": round(e2e["torch_bf16"], 2),
            "torch_bf16_forward_fps": round(bare["torch_bf16"], 2),
            "torch_bf16_cosine_vs_fp32": fidelity(tb, ref)["cosine_mean"],
        }
    return {
        "frames": n,
        "repeats": repeats,
        "workers": fcfg.workers,
        "batch_size": fcfg.batch_size,
        "precision": fast_spec.precision,
        "fp32_frames_per_s": round(e2e["fp32"], 2),
        "fp32_batch_decode_frames_per_s": round(e2e["fp32_batch_decode"], 2),
        "frames_per_s": round(e2e["fast"], 2),
        "speedup_vs_fp32": round(e2e["fast"] / e2e["fp32"], 3),
        "fp32_forward_fps": round(bare["fp32"], 2),
        "forward_fps": round(bare["fast"], 2),
        "forward_speedup_vs_fp32": round(bare["fast"] / bare["fp32"], 3),
        "fp32_end_to_end_over_bare": round(e2e["fp32"] / bare["fp32"], 3),
        "end_to_end_over_bare": round(e2e["fast"] / bare["fast"], 3),
        "decode_fps": round(decode_fps, 2),
        "end_to_end_ceiling_over_bare": round(
            ceiling_over_bare(
                bare["fast"], decode_fps, torch.get_num_threads(), len(os.sched_getaffinity(0))
            ),
            3,
        ),
        "cosine_vs_fp32": fid["cosine_mean"],
        "cosine_min_vs_fp32": fid["cosine_min"],
        "relative_error_vs_fp32": fid["relative_error"],
        "batch_decode_same_features": bool(np.array_equal(same, ref)),
        **torch_bf16,
    }


@benchmark("featurize")
def bench_featurize(args) -> dict:
    from featurize.config import featurize_config
    from featurize.encoders import encoder_name
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    fcfg = featurize_config(cfg)
    if fcfg.threads:
        torch.set_num_threads(fcfg.threads)
    limit = 16 if args.quick else 320
    tmp = Path(tempfile.mkdtemp(prefix="bench-featurize-"))
    try:
        root = Path("datasets/rollouts/val")
        if not (root / "meta" / "rollouts.json").exists():
            root = _record(cfg, tmp, limit)
        figures = {
            "profile": cfg.profile,
            "device": fcfg.device,
            "torch_threads": torch.get_num_threads(),
            "batch_size": fcfg.batch_size,
            "workers": fcfg.workers,
            "render": f"{cfg.render.width}x{cfg.render.height}",
            "dataset": str(root) if tmp not in root.parents else "recorded here (random policy)",
        }
        rgb_cache = None
        for m in sorted(fcfg.modalities, key=lambda m: m != "rgb"):  # rgb first: region uses it
            spec = fcfg.modality(m)
            key = f"{m}/{spec.source}/{encoder_name(m, spec)}"
            r = bench_encoder(root, m, spec, fcfg, tmp / "features" / m, limit, rgb_cache)
            if m == "rgb":
                rgb_cache = tmp / "features" / m / "w0" / "train" / m
            print(key, r, flush=True)
            figures[key] = r
        spec = fcfg.modality("rgb")
        if spec.source == "model":
            rgb = bench_rgb_paths(root, spec, fcfg, tmp / "paths", limit, 1 if args.quick else 3)
            print(f"rgb/model/{encoder_name('rgb', spec)} paths", rgb, flush=True)
            figures.update(rgb)
        return figures
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
