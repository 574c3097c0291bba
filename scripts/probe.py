"""Perception probe of one training input over one or more workspaces (``evaluate.probe``):
per target class, how well a linear per-cell detector fitted on the training scenes' states
(its epoch chosen on the validation scenes') tells whether Done would succeed, on those states
and on the test scenes'.

    python scripts/probe.py --ws LABEL=PATH [LABEL=PATH ...] [--input rgb] [--epochs 12]
        [--train-states N] [--policy-seeds 0 1 [--variant baseline] [--outcomes-only]]
        [--out docs/results/probe/probe.json]

Each PATH is a workspace with its params.yaml and datasets (this checkout, or an arm of
``scripts/generalisation.py``); every state of its train and test splits is read under its
first appearance sample (train, val and test), or with ``--train-states N`` N training states
drawn at random (the same number from workspaces of more and of fewer rooms: more rooms, not
more states). With ``--policy-seeds``, each class also gets
the success by target of the workspace's ``--variant`` runs (test and training scenes) and the
summary the rank correlation across classes of probe AUC and policy success. Writes the JSON and a PNG of test AUC per class beside it.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.errors import UserError  # noqa: E402 (after the repository is on the path)
from pipeline.outputs import write_bytes, write_text  # noqa: E402 (after the repository is on the path)


@contextmanager
def inside(ws: Path):
    """The workspace's config, with the working directory there while the block runs (its
    params name its datasets relative to it)."""
    from pipeline.config import load_config

    here = Path.cwd()
    os.chdir(ws)
    try:
        yield load_config(None, "params.yaml")
    finally:
        os.chdir(here)


def train_subset(num_states: int, limit: int, seed: int) -> torch.Tensor | None:
    """``limit`` of the training split's ``num_states`` global states drawn without
    replacement (seeded, sorted), or None (every state) when ``limit`` is 0 or covers them."""
    import torch

    if limit <= 0 or limit >= num_states:
        return None
    gen = torch.Generator().manual_seed(seed)
    return torch.randperm(num_states, generator=gen)[:limit].sort().values


def probe_workspace(ws: Path, input_name: str, epochs: int, seed: int, train_states: int) -> dict:
    from tqdm import tqdm

    from evaluate.probe import fit_probe, mean_auc, per_class_auc, probe_scores, split_data
    from train.config import VariantConfig, train_config
    from train.policy import load_split

    with inside(ws) as cfg:
        tc = train_config(cfg)
        vc = VariantConfig(inputs=(input_name,))
        data = {}
        for s in ("train", "val", "test"):
            split = load_split(cfg, tc, vc, s, "cpu", appearance=0)
            subset = None
            if s == "train":
                subset = train_subset(split.env.tables.num_states, train_states, seed)
            data[s] = split_data(split, states=subset)
            del split
    x, y, m = data["train"]
    with tqdm(total=epochs, desc=f"probe {ws.name}") as bar:
        probe = fit_probe(x, y, m, epochs=epochs, seed=seed, val=data["val"], progress=bar)
    out = {"render": [cfg.section("render")["width"], cfg.section("render")["height"]],
           "feature_shape": list(x.shape[1:]), "best_val_mean_auc": probe.best_val_auc,
           "best_epoch": probe.best_epoch,
           "states": {}, "classes": {}}  # fmt: skip
    for split, (xs, ys, ms) in data.items():
        scores = probe_scores(probe, xs)
        out["states"][split] = len(xs)
        for name, r in per_class_auc(scores, ys.numpy(), ms.numpy()).items():
            out["classes"].setdefault(name, {})[split] = r
    for split in data:
        per = [c[split] for c in out["classes"].values() if c[split]["positives"]]
        out[f"{split}_mean_auc"] = mean_auc(per)
        out[f"{split}_mean_average_precision"] = float(
            np.mean([r["average_precision"] for r in per])
        )
        out[f"{split}_mean_chance_precision"] = float(
            np.mean([r["positives"] / r["rows"] for r in per])
        )
    return out


def policy_success(ws: Path, variant: str, seeds: list[int]) -> dict:
    """``variant``'s runs of ``seeds`` in the workspace on the test episodes and on its
    training scenes' (``generalisation.py``'s evaluations), pooled over the seeds: success by
    target, and the share of each outcome (``evaluate.failures``) in all and by target."""
    from evaluate.failures import outcome, outcome_shares
    from pipeline.jsonl import read_jsonl
    from pipeline.runs import run_name
    from pipeline.sim.store import get_scene

    kinds: dict[str, dict[str, list[str]]] = {}
    with inside(ws) as cfg:
        scenes = {}
        for split, folder in (("test", "eval"), ("train", "eval_train")):
            for seed in seeds:
                path = Path("datasets", folder, run_name(variant, seed), "episodes.jsonl")
                mend = (
                    f"train and evaluate {variant} seed {seed} in {ws} (scripts/generalisation.py)"
                )
                for r in read_jsonl(path, mend):
                    if r["scene"] not in scenes:
                        scenes[r["scene"]] = get_scene(r["scene"], cfg)
                    k = outcome(scenes[r["scene"]], r)
                    kinds.setdefault(split, {}).setdefault(r["target"], []).append(k)
    out = {"outcomes": {}, "by_target": {}}
    for split, per in kinds.items():
        out["outcomes"][split] = outcome_shares(k for v in per.values() for k in v)
        for target, v in per.items():
            shares = outcome_shares(v)
            out["by_target"].setdefault(target, {})[split] = {"success": shares["success"],
                                                              "outcomes": shares}  # fmt: skip
    return out


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(summary["workspaces"])
    classes = list(next(iter(summary["workspaces"].values()))["classes"])
    fig, ax = plt.subplots(figsize=(11, 4.2))
    width = 0.8 / len(labels)
    xs = np.arange(len(classes))
    for i, label in enumerate(labels):
        c = summary["workspaces"][label]["classes"]
        test = [c[k]["test"]["auc"] for k in classes]
        train = [c[k]["train"]["auc"] for k in classes]
        at = xs - 0.4 + width * (i + 0.5)
        ax.bar(at, test, width, label=f"{label}: test scenes")
        ax.scatter(at, train, marker="_", s=120, color="k", zorder=3,
                   label="training scenes (fitted on)" if i == 0 else None)  # fmt: skip
    ax.axhline(0.5, color="grey", lw=0.8, ls="--")
    ax.set_xticks(xs, classes, rotation=45, ha="right")
    ax.set_ylim(0.3, 1.0)
    ax.set_ylabel("ROC AUC: Done would succeed")
    ax.set_title(f"Linear per-cell probe of the {summary['input']} input, by target class")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ws", nargs="+", required=True, metavar="LABEL=PATH")
    ap.add_argument("--input", default="rgb", help="the training input probed (its cache)")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-states", type=int, default=0, metavar="N",
                    help="fit on N training states drawn at random (seeded by --seed; 0: all), "
                         "e.g. the same number from workspaces of more and of fewer rooms")  # fmt: skip
    ap.add_argument("--variant", default="baseline",
                    help="whose success by target to set beside the probe (each workspace's "
                         "evaluations of it, as generalisation.py writes them)")  # fmt: skip
    ap.add_argument("--policy-seeds", nargs="*", type=int, default=[],
                    help="its seeds to pool (none: the probe alone)")  # fmt: skip
    ap.add_argument("--outcomes-only", action="store_true",
                    help="no probe: the --variant runs' outcomes alone (needs --policy-seeds)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "probe" / "probe.json")
    args = ap.parse_args()
    if args.outcomes_only and not args.policy_seeds:
        ap.error("--outcomes-only needs --policy-seeds")
    spaces = {}
    for item in args.ws:
        label, sep, path = item.partition("=")
        if not sep or not Path(path, "params.yaml").exists():
            ap.error(f"--ws {item!r}: expected LABEL=PATH of a workspace with a params.yaml")
        spaces[label] = Path(path).resolve()
    try:
        return run(args, spaces)
    except UserError as e:
        raise SystemExit(f"error: {e}") from None


def run(args, spaces: dict[str, Path]) -> int:
    if args.outcomes_only:
        out = {}
        for label, ws in spaces.items():
            pol = policy_success(ws, args.variant, args.policy_seeds)
            out[label] = {"variant": args.variant, "seeds": args.policy_seeds, **pol}
        write_text(args.out, json.dumps(out, indent=1) + "\n")
        print(json.dumps({k: v["outcomes"] for k, v in out.items()}))
        return 0
    summary = {"input": args.input, "epochs": args.epochs, "seed": args.seed,
               "train_states": args.train_states, "workspaces": {}}  # fmt: skip
    for label, ws in spaces.items():
        res = probe_workspace(ws, args.input, args.epochs, args.seed, args.train_states)
        if args.policy_seeds:
            from evaluate.probe import rank_correlation

            pol = policy_success(ws, args.variant, args.policy_seeds)
            for name, c in res["classes"].items():
                c["policy"] = pol["by_target"].get(name, {})
            both = [(c["test"]["auc"], c["policy"]["test"]["success"])
                    for c in res["classes"].values()
                    if "test" in c["policy"] and np.isfinite(c["test"]["auc"])]  # fmt: skip
            res["policy"] = {"variant": args.variant, "seeds": args.policy_seeds,
                             "outcomes": pol["outcomes"],
                             "test_auc_vs_test_success_spearman":
                                 rank_correlation(*zip(*both, strict=True))}  # fmt: skip
        summary["workspaces"][label] = res
        print(label, json.dumps({k: v for k, v in summary["workspaces"][label].items()
                                 if k != "classes"}), file=sys.stderr)  # fmt: skip
    write_text(args.out, json.dumps(summary, indent=1) + "\n")
    plot(summary, args.out.with_suffix(".png"))
    print(json.dumps({label: {k: r[k] for k in ("train_mean_auc", "test_mean_auc")}
                      for label, r in summary["workspaces"].items()}))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
