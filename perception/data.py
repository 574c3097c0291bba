"""Frames with their ground truth, held in memory: what the perception networks learn from and
are scored on, read from a recorded split (``featurize.frames.RolloutFrames``: one frame per
distinct state and appearance sample)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from perception.models import DETECTION_LABEL

KEYS = ("rgb", "depth", "semantic", "objects.class", "objects.box", "objects.pixels")
READ_BATCH = 64


@dataclass
class Frames:
    """``rgb`` (N, 3, H, W) uint8, ``semantic`` (N, H, W) uint8, ``depth`` (N, H, W) float32
    metres (0: no depth), object ``cls`` (N, K) int64 (-1: padding), ``box`` (N, K, 4) float32
    x0, y0, x1, y1 (exclusive pixels), ``pixels`` (N, K) visible pixels; ``fingerprint``
    identifies the recorded split and the subset taken."""

    rgb: torch.Tensor
    semantic: torch.Tensor
    depth: torch.Tensor
    cls: torch.Tensor
    box: torch.Tensor
    pixels: torch.Tensor
    fingerprint: str

    def __len__(self) -> int:
        return len(self.rgb)


def read_frames(root: Path | str, limit: int, size: tuple[int, ...], what: str = "") -> Frames:
    """At most ``limit`` frames (0: all) of the split at ``root``, spread evenly, at ``size``
    (empty: as recorded)."""
    from featurize.frames import RolloutFrames

    src = RolloutFrames(root, keys=KEYS, max_frames=limit)
    if not len(src):
        raise ValueError(f"{root}: the split holds no frames; re-run `dvc repro rollouts`")
    items = []
    rows = list(range(len(src)))
    for i in tqdm(range(0, len(rows), READ_BATCH), desc=f"read {what or root}", unit="batch"):
        items += src.__getitems__(rows[i : i + READ_BATCH])

    def stack(key, dtype=None):
        return torch.from_numpy(np.stack([it[key] for it in items])).to(dtype)

    rgb = stack("rgb").permute(0, 3, 1, 2).contiguous()
    semantic, depth = stack("semantic"), stack("depth", torch.float32)
    box = stack("objects.box", torch.float32)
    box[..., 2:] += 1  # the simulator's boxes are inclusive
    h, w = rgb.shape[-2:]
    size = tuple(size) or (h, w)
    if (h, w) != size:
        rgb = F.interpolate(rgb.float(), size=size, mode="bilinear", antialias=True)
        rgb = rgb.round().clamp(0, 255).to(torch.uint8)
        semantic = F.interpolate(semantic[:, None].float(), size=size, mode="nearest")[:, 0]
        semantic = semantic.to(torch.uint8)
        depth = F.interpolate(depth[:, None], size=size, mode="nearest")[:, 0]
        box = box * box.new_tensor([size[1] / w, size[0] / h, size[1] / w, size[0] / h])
    return Frames(
        rgb=rgb,
        semantic=semantic,
        depth=depth,
        cls=stack("objects.class", torch.long),
        box=box,
        pixels=stack("objects.pixels", torch.long),
        fingerprint=src.fingerprint(),
    )


def detection_targets(frames: Frames, idx: torch.Tensor, min_pixels: int) -> list[dict]:
    """Faster R-CNN targets of frames ``idx``: boxes and detector labels of the instances of a
    detected class with at least ``min_pixels`` visible pixels."""
    out = []
    for i in idx.tolist():
        cls = frames.cls[i]
        label = torch.where(cls >= 0, DETECTION_LABEL[cls.clamp(min=0)], -1)
        box = frames.box[i]
        keep = (label > 0) & (frames.pixels[i] >= min_pixels)
        keep &= (box[:, 2] > box[:, 0]) & (box[:, 3] > box[:, 1])
        out.append({"boxes": box[keep].clone(), "labels": label[keep].clone()})
    return out


def augment(rgb: torch.Tensor, flips: torch.Tensor, factors: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) uint8 -> float in [0, 1], mirrored where ``flips`` and with brightness,
    contrast and saturation scaled by ``factors`` (B, 3)."""
    x = rgb.float().div_(255.0)
    x = torch.where(flips[:, None, None, None], x.flip(-1), x)
    b, c, s = (factors[:, i, None, None, None] for i in range(3))
    x = x * b
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * c + mean
    grey = x.mean(dim=1, keepdim=True)
    x = (x - grey) * s + grey
    return x.clamp_(0.0, 1.0)


def flip_targets(targets: list[dict], flips: torch.Tensor, width: int) -> list[dict]:
    """Boxes mirrored left to right where ``flips``."""
    out = []
    for t, f in zip(targets, flips.tolist(), strict=True):
        if f and len(t["boxes"]):
            b = t["boxes"].clone()
            b[:, 0], b[:, 2] = width - t["boxes"][:, 2], width - t["boxes"][:, 0]
            t = {**t, "boxes": b}
        out.append(t)
    return out
