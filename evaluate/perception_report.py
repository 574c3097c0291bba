"""The report's section on the perception networks (the estimated modalities' inputs)."""

from __future__ import annotations

import json
from pathlib import Path

from evaluate.evaluations import numbers_only
from pipeline.errors import UserError

PERCEPTION_FIGURES = {
    "segmentation": (("miou", "mIoU"), ("pixel_accuracy", "pixel accuracy")),
    "depth": (("absrel", "AbsRel"), ("rmse", "RMSE (m)"), ("delta_1.25", "delta < 1.25")),
    "detection": (("map_50", "mAP@0.5"), ("map", "mAP@[.5:.95]"), ("mar_100", "AR@100")),
}


def read_perception(root: Path | None) -> dict | None:
    """The perception stage's metrics (``ROOT/metrics.json``), checked; None without a root."""
    if root is None:
        return None
    path = root / "metrics.json"
    rerun = "re-run `dvc repro perception`"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path} is missing; {rerun}") from None
    except json.JSONDecodeError as e:
        raise UserError(f"{path} is not JSON ({e}); {rerun}") from None
    ok = isinstance(data, dict) and numbers_only(data)
    bad = [t for t in data if t not in PERCEPTION_FIGURES] if ok else []
    ok = (
        ok
        and not bad
        and all(
            {"val", "test", "steps"} <= set(data[t])
            and all(
                {k for k, _ in PERCEPTION_FIGURES[t]} <= set(data[t][s]) for s in ("val", "test")
            )
            for t in data
        )
    )
    if not ok:
        what = f" (unknown tasks {bad})" if bad else ""
        raise UserError(f"{path}: not the perception stage's metrics{what}; {rerun}")
    return data


def perception_markdown(data: dict, root: Path) -> str:
    """The estimated modalities' quality on unseen scenes, and their pictures."""
    lines = [
        "",
        "## Perception: the estimated modalities on unseen scenes",
        "",
        "The networks behind the est_ rows, trained on the training scenes' ground truth "
        "(`reports/perception/metrics.json`; torchmetrics, COCO mAP by pycocotools).",
        "",
        "| network | figure | validation | test |",
        "|---|---|---|---|",
    ]
    for task, figures in PERCEPTION_FIGURES.items():
        if task not in data:
            continue
        for key, name in figures:
            v, t = data[task]["val"][key], data[task]["test"][key]
            lines.append(f"| {task} ({data[task]['steps']} steps) | {name} | {v:.3f} | {t:.3f} |")
    lines.append("")
    for task in data:
        if (root / f"{task}.png").exists():
            lines += [f"![{task}: predicted against ground truth](perception_{task}.png)", ""]
    return "\n".join(lines) + "\n"
