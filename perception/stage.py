"""The perception stage: train each network on the training split's frames, score it on the
validation and test scenes, write its checkpoint, the metrics and pictures.

Outputs (``python -m pipeline perception``):

- ``OUT/TASK.pt``: the checkpoint (``perception.models.save``), whose ``record`` holds the
  settings it was trained under and the training split's fingerprint;
- the metrics file: per task and split, segmentation mIoU and pixel accuracy, depth AbsRel,
  RMSE and delta < 1.25, detection mAP@0.5 and mAP@[.5:.95] (torchmetrics; the COCO
  evaluation of pycocotools), and each network's training loss at the end;
- ``PLOTS/TASK.png``: predictions beside the ground truth on test frames; ``PLOTS/losses.png``.

A network finished before an interruption is kept in ``OUT.partial/`` with the settings and
data it was trained from, and a rerun on the same ones takes it instead of training it again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from perception import models
from perception.config import TASKS, PerceptionConfig
from perception.data import Frames, augment, detection_targets, flip_targets, read_frames
from pipeline.constants import CLASSES
from pipeline.hardware import warn_slow_bfloat16

EVAL_BATCH = 32
PICTURE_FRAMES = 4


def new_network(cfg: PerceptionConfig, task: str, size: tuple[int, int]) -> torch.nn.Module:
    torch.manual_seed(cfg.seed)
    if task == "detection":
        return models.detector(
            size=max(size), detections=cfg.detections, weights=cfg.backbone_weights
        )
    return models.build(task, {}, cfg.backbone_weights)


def loss_of(task: str, net, x: torch.Tensor, frames: Frames, idx, flips, cfg) -> torch.Tensor:
    if task == "segmentation":
        y = frames.semantic[idx].long()
        y = torch.where(flips[:, None, None], y.flip(-1), y)
        return F.cross_entropy(net(x).float(), y)
    if task == "depth":
        y = frames.depth[idx]
        y = torch.where(flips[:, None, None], y.flip(-1), y)[:, None]
        valid = y > 0
        pred = net(x).float()
        return (pred.clamp(min=1e-3).log() - y.clamp(min=1e-3).log()).abs()[valid].mean()
    targets = flip_targets(detection_targets(frames, idx, cfg.min_box_pixels), flips, x.shape[-1])
    losses = net(list(x), targets)
    return sum(v.float() for v in losses.values())


def fit(task: str, frames: Frames, cfg: PerceptionConfig, device: torch.device):
    """The trained network and its loss per step."""
    net = new_network(cfg, task, tuple(frames.rgb.shape[-2:])).to(device).train()
    steps = cfg.steps_of(task)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    warm = max(1, steps // 20)

    def rate(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        return 0.5 * (1 + math.cos(math.pi * (step - warm) / max(1, steps - warm)))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, rate)
    g = torch.Generator().manual_seed(cfg.seed)
    bf16 = cfg.precision == "bfloat16"
    warn_slow_bfloat16(["perception.precision"] if bf16 else [], device)
    losses = []
    for _ in tqdm(range(steps), desc=f"train {task}", unit="step"):
        idx = torch.randint(len(frames), (cfg.batch_size,), generator=g)
        flips = torch.rand(cfg.batch_size, generator=g) < 0.5 if cfg.flip else (
            torch.zeros(cfg.batch_size, dtype=torch.bool))  # fmt: skip
        factors = 1 + cfg.jitter * (2 * torch.rand(cfg.batch_size, 3, generator=g) - 1)
        x = augment(frames.rgb[idx], flips, factors).to(device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = loss_of(task, net, x, frames, idx, flips.to(device), cfg)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"perception {task}: the training loss is {float(loss)} at step {len(losses)}; "
                "lower perception.lr or use perception.precision: float32"
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
    return net.eval(), losses


# --- Scoring -----------------------------------------------------------------------------------


@torch.no_grad()
def predict(task: str, net, frames: Frames, device: torch.device, rows=None) -> list:
    """Per batch of ``rows`` (default all): segmentation labels, depth maps or detections."""
    rows = torch.arange(len(frames)) if rows is None else torch.as_tensor(rows)
    out = []
    for i in range(0, len(rows), EVAL_BATCH):
        idx = rows[i : i + EVAL_BATCH]
        x = frames.rgb[idx].float().div(255.0).to(device)
        if task == "segmentation":
            out.append(net(x).argmax(1).cpu())
        elif task == "depth":
            out.append(net(x)[:, 0].cpu())
        else:
            out.append([{k: v.cpu() for k, v in d.items()} for d in net(list(x))])
    return out


def score(task: str, net, frames: Frames, cfg: PerceptionConfig, device) -> dict[str, float]:
    """The metrics of ``net`` on ``frames`` (torchmetrics)."""
    preds = predict(task, net, frames, device)
    if task == "segmentation":
        from torchmetrics.classification import MulticlassAccuracy, MulticlassJaccardIndex

        n = len(CLASSES)
        iou = MulticlassJaccardIndex(num_classes=n, average="none")
        acc = MulticlassAccuracy(num_classes=n, average="micro")
        support = torch.zeros(n, dtype=torch.long)
        for p, i in zip(preds, range(0, len(frames), EVAL_BATCH), strict=True):
            y = frames.semantic[i : i + len(p)].long()
            iou.update(p, y)
            acc.update(p, y)
            support += torch.bincount(y.flatten(), minlength=n)
        per_class = iou.compute()
        present = support > 0  # mIoU over the classes the frames show
        return {
            "miou": float(per_class[present].mean()),
            "pixel_accuracy": float(acc.compute()),
            "classes_present": int(present.sum()),
        }
    if task == "depth":
        from torchmetrics.regression import MeanAbsolutePercentageError, MeanSquaredError

        absrel, rmse = MeanAbsolutePercentageError(), MeanSquaredError(squared=False)
        within, total = 0, 0
        for p, i in zip(preds, range(0, len(frames), EVAL_BATCH), strict=True):
            y = frames.depth[i : i + len(p)]
            valid = y > 0
            p, y = p[valid], y[valid]
            absrel.update(p, y)  # mean |p - y| / |y|: AbsRel
            rmse.update(p, y)
            within += int((torch.maximum(p / y, y / p) < 1.25).sum())
            total += len(y)
        return {
            "absrel": float(absrel.compute()),
            "rmse": float(rmse.compute()),
            "delta_1.25": within / max(1, total),
        }
    from torchmetrics.detection import MeanAveragePrecision

    m = MeanAveragePrecision(iou_type="bbox", backend="pycocotools")
    for p, i in zip(preds, range(0, len(frames), EVAL_BATCH), strict=True):
        idx = torch.arange(i, i + len(p))
        m.update(p, detection_targets(frames, idx, cfg.min_box_pixels))
    r = m.compute()
    return {"map_50": float(r["map_50"]), "map": float(r["map"]), "mar_100": float(r["mar_100"])}


# --- Pictures ----------------------------------------------------------------------------------


def palette(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    colours = rng.integers(40, 255, size=(n, 3)).astype(np.uint8)
    colours[0] = 0
    return colours


def picture(task: str, net, frames: Frames, device, path: Path) -> None:
    """Predictions beside the ground truth on a few frames (unseen scenes) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from pipeline.outputs import write_bytes

    rows = np.unique(np.linspace(0, len(frames) - 1, PICTURE_FRAMES).round().astype(int))
    pred = predict(task, net, frames, device, rows)[0]
    fig, axes = plt.subplots(len(rows), 3, figsize=(7.5, 2.5 * len(rows)), squeeze=False)
    colours = palette(len(CLASSES))
    for r, i in enumerate(rows):
        rgb = frames.rgb[i].permute(1, 2, 0).numpy()
        axes[r, 0].imshow(rgb)
        if task == "segmentation":
            axes[r, 1].imshow(colours[frames.semantic[i].numpy()])
            axes[r, 2].imshow(colours[pred[r].numpy()])
        elif task == "depth":
            vmax = float(frames.depth[i].max())
            axes[r, 1].imshow(frames.depth[i].numpy(), vmin=0, vmax=vmax, cmap="viridis")
            axes[r, 2].imshow(pred[r].numpy(), vmin=0, vmax=vmax, cmap="viridis")
        else:
            gt = detection_targets(frames, torch.tensor([int(i)]), 0)[0]
            for ax, boxes, labels, colour in (
                (axes[r, 1], gt["boxes"], gt["labels"], "lime"),
                (axes[r, 2], pred[r]["boxes"][:7], pred[r]["labels"][:7], "red"),
            ):
                ax.imshow(rgb)
                for (x0, y0, x1, y1), lab in zip(boxes.tolist(), labels.tolist(), strict=True):
                    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color=colour))
                    name = models.DETECTION_CLASSES[lab - 1]
                    ax.text(x0, y0, name, color=colour, fontsize=5, va="bottom")
        for c, title in enumerate(("RGB", "ground truth", "predicted")):
            axes[r, c].set_axis_off()
            if r == 0:
                axes[r, c].set_title(title, fontsize=9)
    fig.suptitle(f"{task}: test scenes (never trained on)", fontsize=10)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def loss_picture(curves: dict[str, list[float]], path: Path) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.outputs import write_bytes

    fig, axes = plt.subplots(1, len(curves), figsize=(3.5 * len(curves), 3), squeeze=False)
    for ax, (task, losses) in zip(axes[0], curves.items(), strict=True):
        k = max(1, len(losses) // 50)
        smooth = np.convolve(losses, np.ones(k) / k, mode="valid")
        ax.plot(losses, alpha=0.3)
        ax.plot(np.arange(len(smooth)) + k - 1, smooth)
        ax.set_title(f"{task} training loss", fontsize=9)
        ax.set_xlabel("step")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    write_bytes(path, buf.getvalue())


# --- The stage ---------------------------------------------------------------------------------


def task_record(cfg: PerceptionConfig, task: str, provenance: dict, train: Frames) -> dict:
    """What a checkpoint of ``task`` records: the settings that shaped it, the size of the
    frames it learnt from and their fingerprint."""
    settings = dataclasses.asdict(cfg)
    for other in TASKS:
        if other != task:
            settings.pop(f"{other}_steps")
    settings.pop("tasks")
    return {
        "task": task,
        "settings": settings,
        "input_size": list(train.rgb.shape[-2:]),
        "train_fingerprint": train.fingerprint,
        **provenance,
    }


def record_key(record: dict) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()


def run_stage(
    cfg: PerceptionConfig,
    rollouts: Path,
    out: Path,
    metrics_path: Path,
    plots: Path,
    provenance: dict,
) -> dict[str, Any]:
    from pipeline.outputs import output_lock, write_bytes, write_text, writing_folder

    device = torch.device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    with output_lock(out, "perception"):
        train = read_frames(rollouts / "train", cfg.train_frames, cfg.input_size, "train")
        held = {
            s: read_frames(rollouts / s, cfg.eval_frames, cfg.input_size, s)
            for s in ("val", "test")
        }
        partial = out.with_name(out.name + ".partial")
        partial.mkdir(parents=True, exist_ok=True)
        metrics: dict[str, Any] = {}
        curves: dict[str, list[float]] = {}
        for task in cfg.tasks:
            record = task_record(cfg, task, provenance, train)
            done = partial / f"{task}.pt"
            done_key = partial / f"{task}.key"
            if done.exists() and done_key.exists() and done_key.read_text() == record_key(record):
                net = models.load(done, task, cfg.device)
                losses = json.loads((partial / f"{task}.losses.json").read_text())
                print(f"perception {task}: trained before an interruption, taken from {partial}")
            else:
                net, losses = fit(task, train, cfg, device)
                write_text(partial / f"{task}.losses.json", json.dumps(losses))
                write_bytes(done, models.save(net, record))
                write_text(done_key, record_key(record))
            curves[task] = losses
            tail = losses[-max(1, len(losses) // 20) :]
            metrics[task] = {
                "train_loss_end": float(np.mean(tail)),
                "steps": len(losses),
                **{s: score(task, net, f, cfg, device) for s, f in held.items()},
            }
            picture(task, net, held["test"], device, plots / f"{task}.png")
        loss_picture(curves, plots / "losses.png")
        with writing_folder(out) as tmp:
            for task in cfg.tasks:
                shutil.copyfile(partial / f"{task}.pt", tmp / f"{task}.pt")
            meta = {"tasks": list(cfg.tasks), "train_frames": len(train),
                    "eval_frames": {s: len(f) for s, f in held.items()}, **provenance}  # fmt: skip
            (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        write_text(metrics_path, json.dumps(metrics, indent=2, sort_keys=True) + "\n")
        shutil.rmtree(partial, ignore_errors=True)
    return metrics
