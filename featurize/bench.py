"""``python -m pipeline bench featurize``: frames/s of every encoder of the profile, end to end.

For each encoder, side by side on the same frames and batch size: decoding alone (LeRobot,
pyav), the bare forward pass on batches already in memory, and the whole stage
(``featurize_split``: decode, encode, shard, write) with no loader workers and with
``featurize.workers`` workers (decoding overlapping the forward pass). The ratio the issue asks
for is end-to-end over bare forward (goal >= 0.85). Also the cache's disk size per 1000 frames.

Frames come from ``datasets/rollouts/train`` when it is there, else from a small random-policy
split recorded here at the profile's render size.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import torch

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


def bench_encoder(
    frames_root: Path, modality: str, spec, fcfg, out: Path, limit: int, rgb_cache=None
) -> dict:
    from featurize.cache import open_cache
    from featurize.encoders import build_encoder
    from featurize.frames import RolloutFrames
    from featurize.stage import featurize_split

    enc = build_encoder(modality, spec, fcfg.device)
    frames = RolloutFrames(frames_root, enc.needs, limit)
    if "rgb_map" in enc.needs:  # region pooled from the rgb cache the rgb bench just wrote
        if rgb_cache is None:
            raise ValueError(f"{modality} pools from the rgb cache: bench rgb first")
        frames.use_rgb_cache(open_cache(rgb_cache))
    n = len(frames)
    res = {"frames": n}
    for size in {fcfg.batch_size, n % fcfg.batch_size or fcfg.batch_size}:
        enc(synthetic_batch(frames, size))  # warm-up: kernels for both batch shapes, no decoding
    # Forked loader workers first: LeRobot warns that decoding video in the parent process
    # before forking workers can crash them.
    if fcfg.threads:
        torch.set_num_threads(fcfg.threads)
    for workers in sorted({0, max(fcfg.workers, 1)}, reverse=True):
        cfg_w = dataclasses.replace(fcfg, workers=workers)
        path = out / f"w{workers}" / "train" / modality
        t = time.perf_counter()
        featurize_split(frames, enc, path, cfg_w, progress=False)
        res[f"end_to_end_fps_workers{workers}"] = round(n / (time.perf_counter() - t), 2)
        res["mb_per_1000_frames"] = round(_dir_bytes(path) / n * 1000 / 2**20, 2)
    loader = torch.utils.data.DataLoader(frames, batch_size=fcfg.batch_size, num_workers=0)
    t = time.perf_counter()
    batches = [{k: v for k, v in b.items() if k != "row"} for b in loader]
    res["decode_fps"] = round(n / (time.perf_counter() - t), 2)
    t = time.perf_counter()
    for b in batches:
        enc(b)
    bare = n / (time.perf_counter() - t)
    res["forward_fps"] = round(bare, 2)
    for k in [k for k in res if k.startswith("end_to_end_fps_workers")]:
        res[k.replace("end_to_end_fps", "ratio")] = round(res[k] / bare, 3)
    return res


@benchmark("featurize")
def bench_featurize(args) -> dict:
    from featurize.config import featurize_config
    from featurize.encoders import encoder_name
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    fcfg = featurize_config(cfg)
    if fcfg.threads:
        torch.set_num_threads(fcfg.threads)
    limit = 16 if args.quick else 96
    tmp = Path(tempfile.mkdtemp(prefix="bench-featurize-"))
    try:
        root = Path("datasets/rollouts/train")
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
        return figures
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
