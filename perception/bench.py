"""``python -m pipeline bench perception``: the perception networks' speed, float32 against
bfloat16 autocast side by side in one run.

- Training: optimiser steps per second of each network on batches of ``perception.batch_size``
  random frames at the profile's render size (the detector with three boxes a frame).
- Featurize: frames per second of each estimated modality's encoder (a randomly initialised
  network of the same architecture), bare forward on frames already in memory, batch
  ``featurize.batch_size``.

The last JSON object holds ``TASK_steps_per_s_float32``, ``TASK_steps_per_s_bfloat16``,
``TASK_train_speedup``, ``detection_roi_align_speedup`` (bfloat16 steps with
``models.SeparableRoIAlign`` over those with torchvision's RoIAlign, side by side),
``MODALITY_frames_per_s_float32`` / ``_bfloat16`` and
``MODALITY_encode_speedup``.
"""

from __future__ import annotations

import time

import torch

from pipeline.bench import benchmark

TASK_OF = {"est_segmentation": "segmentation", "est_depth": "depth", "est_region": "detection"}


def _batch(n: int, h: int, w: int, g: torch.Generator) -> dict:
    rgb = torch.randint(0, 256, (n, 3, h, w), dtype=torch.uint8, generator=g)
    box = torch.tensor(
        [[4.0, 4, w / 2, h / 2], [w / 3, h / 3, w - 2, h - 2], [2, h / 2, w / 4, h - 1]]
    )
    return {"rgb": rgb, "boxes": box}


def _train_rate(task: str, cfg, precision: str, size, repeats: int, roi_align="") -> float:
    """Training steps per second; for the detector, ``roi_align: torchvision`` swaps its
    RoIAlign for torchvision's own (the reference of ``models.SeparableRoIAlign``)."""
    import dataclasses

    from perception import stage
    from perception.data import Frames

    cfg = dataclasses.replace(cfg, precision=precision, backbone_weights="random")
    g = torch.Generator().manual_seed(0)
    n, (h, w) = cfg.batch_size, size
    b = _batch(n, h, w, g)
    frames = Frames(
        rgb=b["rgb"],
        semantic=torch.randint(0, 50, (n, h, w), dtype=torch.uint8, generator=g),
        depth=torch.rand(n, h, w, generator=g) * 4 + 0.5,
        cls=torch.tensor([[30, 40, 45]] * n),
        box=b["boxes"].expand(n, 3, 4).clone(),
        pixels=torch.full((n, 3), 500),
        fingerprint="bench",
    )
    net = stage.new_network(cfg, task, (h, w)).train()
    if roi_align == "torchvision":
        from torchvision.ops import MultiScaleRoIAlign

        net.roi_heads.box_roi_pool = MultiScaleRoIAlign(["0"], output_size=7, sampling_ratio=2)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    idx, flips = torch.arange(n), torch.zeros(n, dtype=torch.bool)

    def step() -> None:
        x = frames.rgb.float() / 255
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bfloat16"):
            loss = stage.loss_of(task, net, x, frames, idx, flips, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()  # warm-up: kernel selection, allocations
    t = time.perf_counter()
    for _ in range(repeats):
        step()
    return repeats / (time.perf_counter() - t)


def _encode_rate(modality: str, fcfg, precision: str, size, batch: int, repeats: int) -> float:
    import dataclasses

    from featurize.encoders import build_encoder

    spec = dataclasses.replace(
        fcfg.settings(modality), weights="random", precision=precision, input_size=tuple(size)
    )
    enc = build_encoder(modality, spec)
    rgb = torch.randint(0, 256, (batch, *size, 3), dtype=torch.uint8)
    enc({"rgb": rgb})
    t = time.perf_counter()
    for _ in range(repeats):
        enc({"rgb": rgb})
    return repeats * batch / (time.perf_counter() - t)


@benchmark("perception")
def bench_perception(args) -> dict:
    from featurize.config import featurize_config
    from perception.config import perception_config
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    pcfg, fcfg = perception_config(cfg), featurize_config(cfg)
    size = tuple(pcfg.input_size) or (cfg.render.height, cfg.render.width)
    torch.set_num_threads(pcfg.threads or torch.get_num_threads())
    repeats = 1 if args.quick else 5
    figures: dict[str, float | int] = {"threads": torch.get_num_threads(),
                                       "batch_size": pcfg.batch_size}  # fmt: skip
    for task in pcfg.tasks:
        for precision in ("float32", "bfloat16"):
            rate = _train_rate(task, pcfg, precision, size, repeats)
            figures[f"{task}_steps_per_s_{precision}"] = round(rate, 3)
            print(f"train {task} {precision}: {rate:.2f} steps/s")
        figures[f"{task}_train_speedup"] = round(
            figures[f"{task}_steps_per_s_bfloat16"] / figures[f"{task}_steps_per_s_float32"], 3
        )
    if "detection" in pcfg.tasks:  # the RoIAlign as matrix products against torchvision's
        rate = _train_rate("detection", pcfg, "bfloat16", size, repeats, "torchvision")
        figures["detection_steps_per_s_torchvision_roi_align"] = round(rate, 3)
        print(f"train detection bfloat16, torchvision's RoIAlign: {rate:.2f} steps/s")
        figures["detection_roi_align_speedup"] = round(
            figures["detection_steps_per_s_bfloat16"] / rate, 3
        )
    for modality in TASK_OF:
        for precision in ("float32", "bfloat16"):
            rate = _encode_rate(modality, fcfg, precision, size, fcfg.batch_size, 2 * repeats)
            figures[f"{modality}_frames_per_s_{precision}"] = round(rate, 1)
            print(f"featurize {modality} {precision}: {rate:.1f} frames/s")
        figures[f"{modality}_encode_speedup"] = round(
            figures[f"{modality}_frames_per_s_bfloat16"]
            / figures[f"{modality}_frames_per_s_float32"],
            3,
        )
    return figures
