"""More training scenes or more appearance samples per scene, at equal featurize budget?

Each arm is the ``default`` profile with other ``scenes.train_per_room_type`` and
``rollouts.appearances``; the validation and test scenes are the same in every arm. Per arm,
in its own workspace (a copy of this checkout's tracked files, sharing ``.venv``): scenes,
rollouts, the caches the variants read, each variant (``--variants``, the baseline first)
trained with each seed, and its evaluation told the true target (no speech) on the test
episodes and, by the same protocol, on episodes of the training scenes. The summary gives per
arm and variant the training frames featurized, training and test success with intervals over
seeds and episodes and the gap between them; per arm each variant's paired difference to the
arm's baseline, and each variant's paired difference to the same variant in the first arm, on
the same test episodes.

    python scripts/generalisation.py [--arms scenes2_app1 scenes4_app1 scenes2_app2]
        [--variants baseline depth] [--seeds 0 1] [--work /work/arms]
        [--out docs/results/generalisation.json]   (and its picture, generalisation.png)
        [--versus depth:baseline ARM/depth:ARM/baseline] [--checkpoint best|last]
        [--summary-only]

``--versus`` adds named paired differences, within every arm or between two arms' rows;
``--checkpoint last`` evaluates each run's ``last.pt`` instead of its ``best.pt`` and pairs the
two. Run on an otherwise idle machine: it takes about 20 minutes per arm and variant on 2 cores
(a second arm of twice the scenes about 15 minutes more for its rollouts and caches).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DEFAULT_SCENES = {"scenes.train_per_room_type": 4, "rollouts.appearances": 1}
"""The ``default`` profile's training scenes, which the arms below it vary one setting of."""

ARMS = {
    "scenes2_app1": {"scenes.train_per_room_type": 2, "rollouts.appearances": 1},
    "scenes4_app1": DEFAULT_SCENES,
    "scenes2_app2": {"scenes.train_per_room_type": 2, "rollouts.appearances": 2},
    # More small rooms need more layout draws (a successful draw is the same scene either way).
    "scenes8_app1": {
        "scenes.train_per_room_type": 8,
        "rollouts.appearances": 1,
        "scenes.max_attempts": 400,
    },
    # The default's scenes rendered at EfficientNet-Lite0's own input size (the default's
    # 128x128 frames are upsampled to 224x224 before the encoder).
    "scenes4_app1_r224": {**DEFAULT_SCENES, "render.width": 224, "render.height": 224},
    # The default's scenes with a Done out of view costing 1 or 5 in training (SAVN: the step
    # penalty, 0.01), which makes a last-step guess no longer free. The key is not in conf/
    # (no profile sets it), so Hydra's override adds it: ``+``.
    "scenes4_app1_faildone1": {**DEFAULT_SCENES, "+train.failed_done_reward": -1.0},
    "scenes4_app1_faildone5": {**DEFAULT_SCENES, "+train.failed_done_reward": -5.0},
    # The default's scenes warm-started from an expert that searches (``train.search``): it
    # turns and walks to views it has not stood at until the target has been in frame.
    "scenes4_app1_search": {**DEFAULT_SCENES, "+train.expert": "search"},
    # The default's scenes and warm start with a3c run on to 40,000 episodes (the default: to
    # 14,000), about 5x the episodes after the warm start.
    "scenes4_app1_long": {**DEFAULT_SCENES, "train.episodes": 40000},
    # The table2 profile's test episodes (250 per room type, 1,000) on the default's data, with
    # the depth map stored at 64x64: the Table II rows the committed table2 run left out.
    "scenes4_app1_ep250": {
        **DEFAULT_SCENES,
        "episodes.per_room_type": 250,
        "featurize.depth.map_size": "[64,64]",
    },
    "scenes12_app1": {
        "scenes.train_per_room_type": 12,
        "rollouts.appearances": 1,
        "scenes.max_attempts": 400,
    },
}
# Twice the default's training scenes on the `table2` episodes (1,000 test episodes), so that its
# rows can be set beside the ep250 arms' on the same test episodes.
ARMS["scenes8_app1_ep250"] = {
    **ARMS["scenes8_app1"],
    "episodes.per_room_type": 250,
    "featurize.depth.map_size": "[64,64]",
}
# The same with a3c run on to 40,000 episodes (as scenes4_app1_long): 1,250 training episodes
# per training room against the default's 876 (14,016 over 16 rooms). Its workspace may link
# the scenes, rollouts and features of scenes8_app1_ep250's (the same settings but
# train.episodes).
ARMS["scenes8_app1_ep250_long"] = {**ARMS["scenes8_app1_ep250"], "train.episodes": 40000}
# Two and a half times those training scenes (20 per room type, 80 rooms: the most the scene
# ids allow, as in SAVN) with a3c to 40,000 episodes: 500 training episodes per room (the
# 14,016-episode arm: 438), on the same 1,000 test episodes, so that its rows pair with both
# 8-scene arms'.
ARMS["scenes20_app1_ep250_long"] = {
    **ARMS["scenes8_app1_ep250_long"],
    "scenes.train_per_room_type": 20,
}
# The same trained twice as long (a3c to 80,000 episodes, 1,000 per training room); its
# workspace may link the scenes, rollouts and features of scenes20_app1_ep250_long's.
ARMS["scenes20_app1_ep250_x2"] = {**ARMS["scenes20_app1_ep250_long"], "train.episodes": 80000}
# Behaviour cloning in float32: on a CPU without bf16 kernels (AVX2 only) bfloat16 matrix
# products run about 8x slower than float32 ones.
FLOAT32_CLONING = {"train.pretrain_precision": "float32"}
# The 80-room arm at 80,000 episodes so cloned; its workspace may link the scenes, rollouts
# and features of scenes20_app1_ep250_x2's.
ARMS["scenes20_app1_ep250_x2_fp32"] = {**ARMS["scenes20_app1_ep250_x2"], **FLOAT32_CLONING}
# The same run on to 120,000 episodes (1,500 per training room); its workspace may link the
# scenes, rollouts and features of scenes20_app1_ep250_x2_fp32's.
ARMS["scenes20_app1_ep250_x3_fp32"] = {
    **ARMS["scenes20_app1_ep250_x2_fp32"],
    "train.episodes": 120000,
}
# The 80-room arm at 80,000 episodes with a Done out of view costing 1 in training (as
# scenes4_app1_faildone1): on 80 rooms the rgb features find targets in new rooms better than
# on 16 (the probe), so a wrong Done may be a guess that a price removes; its workspace may
# link the scenes, rollouts and features of scenes20_app1_ep250_x2_fp32's.
ARMS["scenes20_app1_ep250_x2_fp32_faildone1"] = {
    **ARMS["scenes20_app1_ep250_x2_fp32"],
    "+train.failed_done_reward": -1.0,
}
# The `table2` episodes' arm so cloned.
ARMS["scenes4_app1_ep250_fp32"] = {**ARMS["scenes4_app1_ep250"], **FLOAT32_CLONING}


from pipeline.outputs import write_bytes, write_text  # noqa: E402 (after the repository is on the path)
from pipeline.runs import run_name  # noqa: E402


def run(cmd: list[str], cwd: Path, log) -> float:
    t = time.perf_counter()
    print("$", " ".join(cmd), file=log, flush=True)
    env = {**os.environ, "PATH": f"{REPO / '.venv' / 'bin'}:{os.environ['PATH']}"}
    subprocess.run(cmd, cwd=cwd, check=True, stdout=log, stderr=subprocess.STDOUT, env=env)
    return time.perf_counter() - t


def workspace(work: Path, arm: str) -> Path:
    """A copy of the tracked files of this checkout (with its uncommitted edits)."""
    ws = work / arm
    ws.mkdir(parents=True, exist_ok=True)
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO,
                           check=True, capture_output=True, text=True).stdout.split()  # fmt: skip
    for f in files:
        if f.startswith(("datasets/", "reports/")):  # the arm's own outputs, never this one's
            continue
        src, dst = REPO / f, ws / f
        if src.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    if not (ws / ".venv").exists():
        (ws / ".venv").symlink_to(REPO / ".venv")
    return ws


def caches_of(ws: Path, variants: list[str]) -> list[str]:
    """The caches ``variants`` read under the workspace's params, the rgb cache first (the
    default's region cache pools it)."""
    import yaml

    from featurize.registry import input_cache

    defs = yaml.safe_load((ws / "params.yaml").read_text())["variants"]
    wanted = {input_cache(i) for v in variants for i in defs[v]["inputs"]}
    return sorted(wanted, key=lambda m: (m != "rgb", m))


CHECKPOINTS = ("best", "last")
"""Which checkpoint of a run is evaluated: ``best.pt`` (the best validation success so far,
SAVN's choice and the ``evaluate`` stage's) or ``last.pt`` (where training ended)."""


def run_paths(ws: Path, name: str, checkpoint: str = "best") -> dict[str, Path]:
    """A run's model folder, its test evaluation and its evaluation on the training scenes,
    of ``checkpoint`` (``best``: the folders the ``evaluate`` stage writes; ``last``: beside
    them, ``eval_last`` and ``eval_train_last``)."""
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint {checkpoint!r}: one of {', '.join(CHECKPOINTS)}")
    data, tail = ws / "datasets", "" if checkpoint == "best" else f"_{checkpoint}"
    return {"model": data / "models" / name, "eval": data / f"eval{tail}" / name,
            "eval_train": data / f"eval_train{tail}" / name}  # fmt: skip


def without_path(ws: Path, name: str, withheld: str, split: str) -> Path:
    """A run's evaluation on ``split`` with input ``withheld`` zeroed (``evaluate --without``)."""
    return ws / "datasets" / f"eval_without_{withheld}" / split / name


def evaluate_without(ws: Path, py: list[str], variant: str, seed: int, withheld: list[str],
                     log, seconds: dict) -> None:  # fmt: skip
    """The run's evaluations on the test and the training scenes with each input of
    ``withheld`` that the variant reads zeroed in every step."""
    import yaml

    inputs = yaml.safe_load((ws / "params.yaml").read_text())["variants"][variant]["inputs"]
    name = run_name(variant, seed)
    for i in (i for i in withheld if i in inputs):
        for split in ("test", "train"):
            out = without_path(ws, name, i, split)
            if not (out / "metrics.json").exists():
                seconds[f"evaluate_{split}_without_{i}_{name}"] = run(
                    [*py, "evaluate", "--agent", "policy", "--variant", variant, "--seed",
                     str(seed), "--split", split, "--without", i, "--overwrite", "--out",
                     str(out), "--timing", str(out) + ".timing.json"], ws, log,
                )  # fmt: skip


def finished(ws: Path, variants: list[str], seeds: list[int], checkpoint: str = "best") -> dict:
    """What :func:`arm_run` returns, for the runs of ``ws`` that are trained and evaluated on
    both splits (a cut run's summary); no stage is run."""
    runs = {}
    for variant in variants:
        for seed in seeds:
            paths = run_paths(ws, run_name(variant, seed), checkpoint)
            if all((p / "metrics.json").exists() for p in paths.values()):
                runs.setdefault(variant, {})[seed] = {k: str(p) for k, p in paths.items()}
    return {"seconds": {}, "runs": runs}


def arm_run(ws: Path, overrides: dict, variants: list[str], seeds: list[int], log,
            withheld: list[str] = (), checkpoint: str = "best") -> dict:  # fmt: skip
    py = [str(REPO / ".venv" / "bin" / "python"), "-m", "pipeline"]
    sets = [f"{k}={v}" for k, v in overrides.items()]
    seconds = {}
    run([*py, "profile", "default", *sets, f"train.variants=[{','.join(variants)}]"], ws, log)
    if not (ws / "datasets" / "scenes").exists():
        seconds["scenes"] = run([*py, "generate"], ws, log)
    if not (ws / "datasets" / "rollouts" / "test").exists():
        seconds["rollouts"] = run([*py, "rollouts", "--overwrite"], ws, log)
    for m in caches_of(ws, variants):
        if not (ws / "datasets" / "features" / "test" / m).exists():
            seconds[f"featurize_{m}"] = run([*py, "featurize", "--modality", m], ws, log)
    out = {"seconds": seconds, "runs": {}}
    for seed in seeds:  # every variant's first seed before any second: a cut run covers every row
        for variant in variants:
            name = run_name(variant, seed)
            paths = run_paths(ws, name, checkpoint)
            model, ev, tr = paths["model"], paths["eval"], paths["eval_train"]
            base = ["--variant", variant, "--seed", str(seed)]
            # A finished run has its metrics.json; a cut one has best.pt and last.pt too, and
            # training resumes it.
            if not (model / "metrics.json").exists():
                seconds[f"train_{name}"] = run([*py, "train", *base], ws, log)
            if checkpoint == "best":
                agent, tag = base, ""
            else:
                agent, tag = ["--checkpoint", str(model / "checkpoints" / "last.pt")], "_last"
            if not (ev / "metrics.json").exists():
                # The best checkpoint's into the evaluate stage's own folder and timing.
                dest = [] if checkpoint == "best" else ["--out", str(ev), "--timing",
                                                        str(ev) + ".timing.json"]  # fmt: skip
                seconds[f"evaluate{tag}_{name}"] = run(
                    [*py, "evaluate", "--agent", "policy", *agent, "--overwrite", *dest], ws, log
                )
            # The same protocol on the training scenes (as generated): the generalisation gap.
            if not (tr / "metrics.json").exists():
                seconds[f"evaluate_train{tag}_{name}"] = run(
                    [*py, "evaluate", "--agent", "policy", *agent, "--split", "train",
                     "--overwrite", "--out", str(tr), "--timing", str(tr) + ".timing.json"],
                    ws, log,
                )  # fmt: skip
            evaluate_without(ws, py, variant, seed, withheld, log, seconds)
            out["runs"].setdefault(variant, {})[seed] = {k: str(p) for k, p in paths.items()}
    return out


def episodes_of(ev: Path) -> list[dict]:
    """The episodes an evaluation played (its ``episodes.jsonl``)."""
    return [json.loads(x) for x in (ev / "episodes.jsonl").read_text().splitlines() if x]


def success_of(episodes: list[dict]) -> dict[str, float]:
    return {r["episode_id"]: float(r["success"]) for r in episodes}


def by_target(evals: list[list[dict]]) -> dict[str, float]:
    """Success per target class over the episodes of every seed's evaluation."""
    hits: dict[str, list[float]] = {}
    for episodes in evals:
        for r in episodes:
            hits.setdefault(r["target"], []).append(float(r["success"]))
    return {t: sum(v) / len(v) for t, v in sorted(hits.items())}


def other_evaluation(dirs: dict[int, Path], ids: list[str], mismatch: str) -> np.ndarray | None:
    """Success (seeds x episodes) of other evaluations of the same runs, one folder a seed, in
    the order of ``ids``; None while a seed has none; ``mismatch`` is the error where a folder
    played other episodes than ``ids``."""
    from evaluate.stats import aligned

    if not all((d / "metrics.json").exists() for d in dirs.values()):
        return None
    got, x = aligned({sd: success_of(episodes_of(d)) for sd, d in dirs.items()})
    if got != ids:
        raise SystemExit(mismatch)
    return x


def summarise(
    results: dict,
    work: Path,
    versus: list[tuple[str, str]] = (),
    withheld: list[str] = (),
    checkpoint: str = "best",
) -> dict:
    from evaluate.stats import aligned, paired_difference, row_interval

    per_arm, matrices = {}, {}
    for arm, res in results.items():
        meta = json.loads((work / arm / "datasets" / "features" / "train" / "rgb" / "meta.json")
                          .read_text())  # fmt: skip
        per_arm[arm] = {
            "settings": ARMS[arm],
            "train_frames_featurized": int(meta["rows"]),
            "checkpoint": checkpoint,
            "seconds": res["seconds"],
            "variants": {},
        }
        for variant, runs in res["runs"].items():
            # In seed order, whatever order they ran in: every per-seed list below follows it.
            seeds = {int(s): runs[s] for s in sorted(runs, key=int)}
            metrics = [json.loads((Path(v["model"]) / "metrics.json").read_text())
                       for v in seeds.values()]  # fmt: skip
            played = {s: episodes_of(Path(v["eval"])) for s, v in seeds.items()}
            played_train = {s: episodes_of(Path(v["eval_train"])) for s, v in seeds.items()}
            ids, x = aligned({s: success_of(e) for s, e in played.items()})
            matrices[arm, variant] = (ids, x)
            test = row_interval(x, seed=0)
            ids_t, xt = aligned({s: success_of(e) for s, e in played_train.items()})
            train_eval = row_interval(xt, seed=0)
            row = {
                "seeds": sorted(seeds),
                "train_success_final": [m["final"]["train_success"] for m in metrics],
                "best_val_success": [m["best_val_success"] for m in metrics],
                # Validation at the end of training (last.pt's): how far the best one is above.
                "final_val_success": [m["final"]["val_success"] for m in metrics],
                "train_scenes_success": train_eval.as_list(),
                "test_success": test.as_list(),
                "test_success_per_seed": x.mean(axis=1).tolist(),
                "test_spl_per_seed": [
                    json.loads((Path(v["eval"]) / "metrics.json").read_text())["true_target"][
                        "all"
                    ]["spl"]
                    for v in seeds.values()
                ],
                "train_scenes_minus_test": train_eval.mean - test.mean,
                "test_success_by_target": by_target(list(played.values())),
                "train_scenes_success_by_target": by_target(list(played_train.values())),
            }
            # Other evaluations of the same runs, where every seed has one, each with its paired
            # difference: this checkpoint minus the best one; an input zeroed in every step
            # minus every input.
            splits = (("test", x, ids, "eval", "test"),
                      ("train_scenes", xt, ids_t, "eval_train", "train"))  # fmt: skip
            for key, full, full_ids, k, split in splits:
                others = []  # (name, folders, difference's key, other evaluation first, error)
                if checkpoint != "best":
                    dirs = {sd: run_paths(work / arm, run_name(variant, sd))[k] for sd in seeds}
                    error = f"best and {checkpoint} checkpoints played other {key} episodes"
                    others.append(("best_checkpoint", dirs, "minus_best_checkpoint", False, error))
                for i in withheld:
                    dirs = {sd: without_path(work / arm, run_name(variant, sd), i, split)
                            for sd in seeds}  # fmt: skip
                    others.append((f"without_{i}", dirs, f"without_{i}_minus_with", True,
                                   f"without {i}, other {split} episodes"))  # fmt: skip
                for name, dirs, diff, first_other, error in others:
                    xo = other_evaluation(dirs, full_ids, f"{arm} {variant}: {error}")
                    if xo is None:
                        continue
                    row[f"{key}_success_{name}"] = row_interval(xo, seed=0).as_list()
                    a, b = (xo, full) if first_other else (full, xo)
                    row[f"{key}_success_{diff}"] = paired_difference(a, b, seed=0).as_list()
            per_arm[arm]["variants"][variant] = row
    # Paired differences once every matrix is read, so they do not depend on which run came
    # first: each variant against its arm's baseline, and against itself in the first arm.
    first = next(iter(results))
    for (arm, variant), (ids, x) in matrices.items():
        base = matrices.get((arm, "baseline"))
        if variant != "baseline" and base is not None:
            if ids != base[0]:
                raise SystemExit(f"{arm}: {variant} played other test episodes than baseline")
            d = paired_difference(x, base[1], seed=0)
            per_arm[arm]["variants"][variant]["test_success_minus_baseline"] = d.as_list()
        if arm != first and (first, variant) in matrices:
            if ids != matrices[first, variant][0]:
                raise SystemExit(f"{arm} {variant} played other test episodes than {first}'s")
            d = paired_difference(x, matrices[first, variant][1], seed=0)
            per_arm[arm]["variants"][variant][f"test_success_minus_{first}"] = d.as_list()
    # Named pairs of rows (``--versus``): the paired difference on the same test episodes,
    # kept under the first row as ``test_success_minus_ROW`` (``_minus_ARM/ROW`` across arms).
    for (arm_a, a), (arm_b, b) in versus:
        if arm_a is None:  # the two rows within every arm
            pairs = [((arm, a), (arm, b)) for arm in per_arm]
        else:
            pairs = [((arm_a, a), (arm_b, b))]
        for ka, kb in pairs:
            if ka not in matrices or kb not in matrices:
                print(f"--versus {'/'.join(ka)}:{'/'.join(kb)}: a row has no finished run; "
                      "left out", file=sys.stderr)  # fmt: skip
                continue
            (ids_a, xa), (ids_b, xb) = matrices[ka], matrices[kb]
            if ids_a != ids_b:
                raise SystemExit(
                    f"{'/'.join(ka)} played other test episodes than {'/'.join(kb)}: only rows "
                    "evaluated on the same episodes (arms of the same test scenes) pair"
                )
            key = f"test_success_minus_{b}" if ka[0] == kb[0] else f"test_success_minus_{kb[0]}/{b}"
            per_arm[ka[0]]["variants"][a][key] = paired_difference(xa, xb, seed=0).as_list()
    return per_arm


def parse_versus(pairs: list[str], arms: list[str], variants: list[str]) -> list[tuple]:
    """``--versus`` pairs ``A:B`` as ``((arm, row), (arm, row))``; an operand is ``ROW`` (the
    pair is taken within every arm, arm ``None``) or ``ARM/ROW`` (that arm's row). Raises
    ``ValueError`` naming what is wrong."""
    out = []
    for pair in pairs:
        operands = pair.split(":")
        if len(operands) != 2:
            raise ValueError(
                f"{pair!r}: a pair is A:B, e.g. depth:baseline or ARM/depth:ARM/baseline"
            )
        parsed = []
        for op in operands:
            arm, _, row = op.rpartition("/")
            if arm and arm not in arms:
                raise ValueError(f"{pair!r}: arm {arm!r} is not one of --arms ({' '.join(arms)})")
            if row not in variants:
                raise ValueError(
                    f"{pair!r}: row {row!r} is not one of --variants ({' '.join(variants)})"
                )
            parsed.append((arm or None, row))
        if (parsed[0][0] is None) != (parsed[1][0] is None):
            raise ValueError(f"{pair!r}: name an arm in both operands (ARM/ROW) or in neither")
        if parsed[0] == parsed[1]:
            raise ValueError(f"{pair!r}: a row against itself")
        out.append(tuple(parsed))
    return out


def plot(summary: dict, path: Path) -> None:
    """Test and training-scene success (95 % intervals) of every arm and variant, as a PNG."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [(a, v, r) for a, arm in summary.items() for v, r in arm["variants"].items()]
    labels = [f"{a}\n{v}" if len(summary) > 1 else v for a, v, _ in groups]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 * len(groups) + 2), 4), dpi=110)
    for off, key, name, color in ((-0.2, "test_success", "test scenes", "#ff7f0e"),
                                  (0.2, "train_scenes_success", "training scenes", "#1f77b4")):  # fmt: skip
        m, lo, hi = (100 * np.array([r[key][i] for _, _, r in groups]) for i in range(3))
        x = np.arange(len(groups)) + off
        ax.bar(x, m, 0.38, color=color, label=name)
        ax.errorbar(x, m, yerr=[m - lo, hi - m], fmt="none", ecolor="k", capsize=3, lw=1)
    # Rows of another checkpoint: the best checkpoint's success of the same runs, as a marker.
    for off, key in ((-0.2, "test_success_best_checkpoint"),
                     (0.2, "train_scenes_success_best_checkpoint")):  # fmt: skip
        at = [(i, 100 * r[key][0]) for i, (_, _, r) in enumerate(groups) if key in r]
        if at:
            i, m = zip(*at, strict=True)
            ax.scatter(np.array(i) + off, m, marker="_", s=400, linewidths=2.5,
                       color="#d62728", zorder=3,
                       label="best-validation checkpoint" if off < 0 else None)  # fmt: skip
    ax.set_xticks(np.arange(len(groups)), labels, fontsize=8)
    ax.set_ylabel("success (%), 95 % interval over seeds and episodes")
    ax.set_ylim(0, 100)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--variants", nargs="+", default=["baseline"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--work", type=Path, default=Path("/work/arms"))
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "generalisation.json")
    ap.add_argument("--versus", nargs="*", default=[], metavar="A:B",
                    help="also give row A's paired test difference to row B: ROW:ROW within "
                    "every arm, ARM/ROW:ARM/ROW across arms of the same test episodes")  # fmt: skip
    ap.add_argument("--withheld", nargs="*", default=[], metavar="INPUT",
                    help="also evaluate every run that reads INPUT with it zeroed (`evaluate "
                    "--without`), on the test and the training scenes")  # fmt: skip
    ap.add_argument("--checkpoint", choices=CHECKPOINTS, default="best",
                    help="the checkpoint of every run to evaluate and summarise (best: the best "
                    "validation success, SAVN's; last: where training ended, each row also "
                    "paired with the best checkpoint's)")  # fmt: skip
    ap.add_argument("--summary-only", action="store_true",
                    help="summarise the finished runs of the arms' workspaces; run nothing")  # fmt: skip
    args = ap.parse_args()
    if args.checkpoint != "best" and args.withheld:
        ap.error("--withheld evaluates the best checkpoints only: leave out --checkpoint")
    if args.variants[0] != "baseline":
        ap.error("--variants: the first is baseline (the others are paired with it)")
    try:
        versus = parse_versus(args.versus, args.arms, args.variants)
    except ValueError as e:
        ap.error(f"--versus: {e}")
    results = {}
    for arm in args.arms:
        if args.summary_only:
            done = finished(args.work / arm, args.variants, args.seeds, args.checkpoint)
            if "baseline" not in done["runs"]:
                print(
                    f"[{arm}] no finished baseline in {args.work / arm}: left out", file=sys.stderr
                )
                continue
            results[arm] = done
        else:
            ws = workspace(args.work, arm)
            with open(ws / "arm.log", "a") as log:
                print(f"[{arm}] {ws}", file=sys.stderr, flush=True)
                results[arm] = arm_run(ws, ARMS[arm], args.variants, args.seeds, log,
                                       args.withheld, args.checkpoint)  # fmt: skip
        summary = summarise(results, args.work, versus, args.withheld, args.checkpoint)
        write_text(args.out, json.dumps(summary, indent=1) + "\n")
        plot(summary, args.out.with_suffix(".png"))
        print(json.dumps(summary[arm]), file=sys.stderr, flush=True)
    if not results:
        raise SystemExit("no arm has a finished baseline run to summarise")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
