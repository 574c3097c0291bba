"""The report's pictures: success and SPL per row, success by path length, step times, trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluate.evaluations import ordered
from pipeline.protocol import REFERENCE_AGENTS


def plot_bars(evals: dict[str, dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    names = ordered(evals)
    fig, axes = plt.subplots(1, 2, figsize=(max(7, 1.4 * len(names) + 3), 4), dpi=110, sharey=True)
    for ax, bucket, title in zip(axes, ("all", "hard"), ("All", "L >= 5"), strict=True):
        x = np.arange(len(names))
        for off, key, color in ((-0.2, "spl", "#1f77b4"), (0.2, "success", "#ff7f0e")):
            vals = np.array([100 * evals[n]["metrics"]["true_target"][bucket][key] for n in names])
            ci = np.array(
                [
                    [100 * c for c in evals[n]["metrics"]["true_target"][bucket][f"{key}_ci"]]
                    for n in names
                ]
            )
            err = np.abs(np.stack([vals - ci[:, 0], ci[:, 1] - vals]))
            ax.bar(
                x + off,
                vals,
                0.4,
                yerr=np.nan_to_num(err),
                capsize=3,
                color=color,
                label=key.upper() if key == "spl" else "Success",
            )
        ax.set_xticks(x, names, rotation=30, ha="right")
        ax.set_title(title)
        ax.set_ylabel("percent")
        ax.set_ylim(0, 105)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_success_by_length(evals: dict[str, dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    edges = [1, 3, 5, 8, 12, 17, 25, 1000]
    labels = ["1-2", "3-4", "5-7", "8-11", "12-16", "17-24", "25+"]
    for name in ordered(evals):
        eps = evals[name]["episodes"]
        opt = np.array([e["optimal_length"] for e in eps])
        s = np.array([e["success"] for e in eps], float)
        rates = [
            s[(opt >= a) & (opt < b)].mean() * 100 if ((opt >= a) & (opt < b)).any() else np.nan
            for a, b in zip(edges[:-1], edges[1:], strict=True)
        ]
        ax.plot(labels, rates, "o-", label=name)
    ax.set_xlabel("optimal length (actions, Done included)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax.legend(fontsize=8)
    ax.set_title("Success against optimal length")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_inference_time(evals: dict[str, dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for name in ordered(evals):
        per_episode = [sum(t) for t in evals[name]["timing"]]
        ax.plot(np.arange(1, len(per_episode) + 1), np.cumsum(per_episode), label=name)
    ax.set_xlabel("episodes evaluated")
    ax.set_ylabel("cumulative inference time (s)")
    ax.set_title("Cumulative inference time over the evaluation (cf. the paper's Fig. 7)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def episode_states(scene, record: dict) -> list[int]:
    from pipeline.constants import ACTIONS, DONE

    s = scene.graph.index(record["start_key"])
    states = [s]
    for a in record["actions"]:
        idx = ACTIONS.index(a)
        if idx == DONE:
            break
        s = scene.graph.step(s, idx)
        states.append(s)
    return states


def plot_trajectories(
    cfg, evals: dict[str, dict], path: Path, scenes_store: Path, n: int = 4
) -> list[str]:
    """Top-down maps of sample episodes of the best non-reference agent (or the first one)."""
    import matplotlib.pyplot as plt

    from pipeline.sim.store import get_scene
    from pipeline.sim.topdown import draw_topdown

    learned = [k for k in evals if k not in REFERENCE_AGENTS]
    pool = learned or list(evals)
    best = max(pool, key=lambda k: evals[k]["metrics"]["true_target"]["all"]["spl"])
    eps = evals[best]["episodes"]
    # One episode per room type where possible, successes first: they read best.
    chosen, seen = [], set()
    for e in sorted(eps, key=lambda e: (not e["success"], e["episode_id"])):
        if e["room_type"] not in seen:
            chosen.append(e)
            seen.add(e["room_type"])
        if len(chosen) == n:
            break
    fig, axes = plt.subplots(1, len(chosen), figsize=(5 * len(chosen), 5), dpi=100, squeeze=False)
    captions = []
    for ax, e in zip(axes[0], chosen, strict=True):
        scene = get_scene(e["scene"], cfg, scenes_store)
        states = episode_states(scene, e)
        verdict = "success" if e["success"] else "failure"
        draw_topdown(
            scene,
            path_states=states,
            target=e["target"],
            ax=ax,
            title=f"{best}: {e['scene']} -> {e['target']} ({verdict}, {e['episode_length']} vs {e['optimal_length']})",
        )
        captions.append(
            f"{best}, {e['episode_id']}: {e['scene']} find {e['target']} from {e['start_key']}: {verdict} in {e['episode_length']} actions (optimal {e['optimal_length']})"
        )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return captions
