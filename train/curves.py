"""Training curves: one point per validation, the reports written at the end, and the
wall-clock timing kept beside (not inside) the outputs DVC hashes.

``curves.json`` holds per validation: update, episodes, env steps, train reward and success
(null at the pretraining point, where no episode ran), loss, phase and the validation's
success, SPL, reward and length.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pipeline.outputs import replace, temporary_path, write_text

TIMING = "timing.json"
"""Wall-clock seconds of a training run, beside (not inside) the outputs DVC hashes."""


def curve_point(
    state: dict, episodes: int, phase: str, losses: list, window: list[dict], val: dict
) -> dict:
    """The curve point of a validation after ``window`` (the updates since the last point;
    none after pretraining, whose train reward and success are then null, not zero)."""

    def mean(key):
        return float(np.mean([w[key] for w in window])) if window else None

    return {
        "update": state["update"],
        "episodes": episodes,
        "env_steps": state["env_steps"],
        "train_reward": mean("reward"),
        "train_success": mean("success"),
        "loss": float(np.mean(losses)),
        "phase": phase,
        **{f"val_{k}": v for k, v in val.items()},
    }


def write_timing(out: Path, state: dict, timing: dict) -> None:
    write_text(out / TIMING, json.dumps({**timing, "update": state["update"]}, indent=1))


def read_timing(out: Path, state: dict) -> dict:
    """The timing of the run being resumed (zeros when it is missing or from another run)."""
    try:
        t = json.loads((out / TIMING).read_text())
        if t.get("update") == state["update"] and len(t["curve_seconds"]) == len(state["curves"]):
            return {"seconds": float(t["seconds"]), "curve_seconds": list(t["curve_seconds"])}
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return {"seconds": 0.0, "curve_seconds": [None] * len(state["curves"])}


def write_reports(out: Path, variant: str, state: dict, resolved: dict) -> None:
    """``curves.json``, ``metrics.json`` and ``curves.png`` of a finished run."""
    curves, end = state["curves"], state["curves"][-1] if state["curves"] else {}
    write_text(out / "curves.json", json.dumps(curves, indent=1))
    # Numbers only (DVC's metrics table): what made the run is in the checkpoint's config.
    metrics = numbers({
        "world_size": resolved["world_size"],
        "updates": state["update"],
        "env_steps": state["env_steps"],
        "best_val_success": state["best_success"],
        "random_val_success": state.get("random_val", {}).get("success"),
        "random_val_spl": state.get("random_val", {}).get("spl"),
        "final": end,
    })  # fmt: skip
    write_text(out / "metrics.json", json.dumps(metrics, indent=1))
    plot_curves(curves, out / "curves.png", variant, state.get("random_val"))


def numbers(d: dict) -> dict:
    """``d`` with only its numeric entries (nested dicts kept, booleans and None dropped)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = numbers(v)
        elif isinstance(v, int | float) and not isinstance(v, bool):
            out[k] = v
    return out


def plot_curves(curves: list[dict], path: Path, title: str, random: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3))
    x = [c["episodes"] for c in curves]
    for ax, key in zip(axes, ("val_success", "val_spl", "train_reward"), strict=True):
        ax.plot(x, [math.nan if c[key] is None else c[key] for c in curves], marker=".")
        ref = (random or {}).get(key.removeprefix("val_")) if key.startswith("val_") else None
        if ref is not None:
            ax.axhline(ref, color="grey", linestyle="--", label="random agent")
            ax.legend(loc="best", fontsize=7)
        ax.set_title(key)
        ax.set_xlabel("training episodes")
    fig.suptitle(title)
    fig.tight_layout()
    tmp = temporary_path(path, ".png")
    fig.savefig(tmp, dpi=80, metadata={"Software": None})
    plt.close(fig)
    replace(tmp, path)
