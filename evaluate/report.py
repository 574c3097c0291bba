"""The report: the paper's Table II form with intervals, reference figures, and pictures."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.outputs import write_text, writing_folder
from pipeline.provenance import provenance

# The MVV-IN paper's Table II and SAVN's paper (AI2-THOR, test, percent): SPL all, success all,
# SPL L>=5, success L>=5. Reported on AI2-THOR, not on our simulator: not directly comparable.
PAPER_TABLE_II = {
    "Baseline - SAVN (RGB)": (13.86, 40.20, 12.27, 25.25),
    "Segmentation": (15.52, 45.50, 12.46, 27.24),
    "Depth": (14.85, 43.40, 12.69, 26.41),
    "Region (Feature)": (15.26, 46.00, 12.03, 28.07),
    "Region (Feature) with Self-Attention": (16.04, 46.50, 12.02, 27.74),
    "Region (Proposal)": (15.55, 46.10, 13.83, 29.57),
    "Segmentation + Region (Proposal)": (17.04, 47.00, 14.86, 30.90),
    "Segmentation + Region (Feature)": (17.27, 48.70, 13.63, 30.90),
}
SAVN_PAPER = {
    "Non-adaptive A3C": (14.68, 33.04, 11.69, 21.44),
    "Scene Priors": (15.47, 35.13, 11.37, 22.25),
    "SAVN": (16.15, 40.86, 13.91, 28.70),
}
REFERENCE_AGENTS = ("random", "oracle")
COMMANDS_TIMING = "commands.json"
"""The spoken commands' wall-clock summary (``commands --timing``), beside the evaluations'."""


def _rerun(name: str) -> str:
    stage = f"reference@{name}" if name in REFERENCE_AGENTS else f"evaluate@{name}"
    return f"re-run `dvc repro {stage}`"


def _read_json(path: Path, name: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(
            f"{path} is missing: the evaluation is incomplete; {_rerun(name)}"
        ) from None
    except json.JSONDecodeError as e:
        raise UserError(f"{path} is corrupt ({e.msg}); {_rerun(name)}") from None


def check_evaluation(d: Path, metrics: dict, episodes: list[dict], timing: Path, steps) -> None:
    """Refuse an evaluation whose files disagree: the table comes from metrics.json, the plots
    from episodes.jsonl and the per-step times of the steps file ``timing``, so they must
    describe the same episodes."""
    from evaluate.metrics import evaluate_metrics

    name = d.name
    said = metrics.get("true_target", {}).get("all", {}).get("episodes")
    if said != len(episodes) or len(steps) != len(episodes):
        raise UserError(
            f"{d}: metrics.json counts {said} episodes, episodes.jsonl has {len(episodes)} and "
            f"{timing} {len(steps)}: the evaluation is damaged or mixed; {_rerun(name)}"
        )
    lengths = [r["episode_length"] for r in episodes]
    if [len(s) for s in steps] != lengths:
        raise UserError(
            f"{timing} does not time the steps of {d}/episodes.jsonl (another run's?); "
            f"{_rerun(name)}"
        )
    again = evaluate_metrics(episodes)["all"]
    for key in ("success", "spl"):
        if not np.isclose(again[key], metrics["true_target"]["all"][key], rtol=0, atol=1e-9):
            raise UserError(
                f"{d}: metrics.json says {key} {metrics['true_target']['all'][key]:.6f}, its "
                f"episodes.jsonl gives {again[key]:.6f}; {_rerun(name)}"
            )


def timing_file(evals_root: Path, name: str, timing_root: Path | None) -> Path:
    """Where the evaluation ``name`` keeps its wall-clock summary (see ``evaluate --timing``)."""
    if timing_root is not None:
        return Path(timing_root) / f"{name}.json"
    beside = Path(evals_root) / f"{name}.timing.json"
    return beside if beside.exists() else Path("reports/timing") / f"{name}.json"


def steps_file(timing: Path) -> Path:
    """The per-step decision times beside the timing summary ``timing`` (``NAME.json`` ->
    ``NAME.steps.json``): a plain output, as DVC's metrics files hold summary numbers only."""
    timing = Path(timing)
    return timing.with_name(f"{timing.stem}.steps.json")


def _numbers(tree) -> bool:
    if isinstance(tree, dict):
        return all(_numbers(v) for v in tree.values())
    return isinstance(tree, int | float) and not isinstance(tree, bool)


def read_timing(tfile: Path, name: str) -> tuple[dict, list[list[float]], Path]:
    """The summary in ``tfile`` and the per-step times of its steps file, checked to belong
    together; (summary, one list of step seconds per episode, the steps file)."""
    summary = _read_json(tfile, name)
    sfile = steps_file(tfile)
    if not isinstance(summary, dict) or not _numbers(summary) or "latency" not in summary:
        raise UserError(
            f"{tfile} is not a timing summary of numbers only (the per-step times belong in "
            f"{sfile}): an older or damaged file; {_rerun(name)}"
        )
    data = _read_json(sfile, name)
    steps = data.get("episode_step_seconds") if isinstance(data, dict) else None
    if not isinstance(steps, list) or not all(
        isinstance(ts, list) and all(_numbers(t) for t in ts) for ts in steps
    ):
        raise UserError(
            f"{sfile} has no list of per-step seconds per episode (episode_step_seconds); "
            f"{_rerun(name)}"
        )
    lat = summary["latency"]
    flat = [t for ts in steps for t in ts]
    if lat.get("steps") != len(flat) or not np.isclose(
        lat.get("total_s", np.nan), sum(flat), rtol=1e-6, atol=1e-9
    ):
        raise UserError(
            f"{tfile} summarises {lat.get('steps')} steps ({lat.get('total_s')} s), {sfile} "
            f"times {len(flat)} ({sum(flat)} s): they come from different runs; {_rerun(name)}"
        )
    return summary, steps, sfile


def _commands_seconds(path: Path) -> float:
    try:
        return float(json.loads(path.read_text())["seconds_mean"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        raise UserError(
            f"{path} is not the spoken commands' timing summary: re-run `dvc repro commands`"
        ) from None


def load_evaluations(
    root: Path, timing_root: Path | None = None, names: list[str] | None = None
) -> dict[str, dict]:
    """Every finished evaluation under ``root`` (or only those of ``names``) with its timing
    summary (``timing_root/NAME.json``) and per-step times (``NAME.steps.json`` beside it), each
    checked for agreement between its files."""
    from pipeline.jsonl import read_jsonl

    out, commands_seconds = {}, {}  # the commands' summary: read once per folder
    for d in sorted(Path(root).glob("*")):
        if not d.is_dir() or ".tmp" in d.name or (names is not None and d.name not in names):
            continue
        metrics = _read_json(d / "metrics.json", d.name)
        episodes = read_jsonl(d / "episodes.jsonl", _rerun(d.name))
        tfile = timing_file(root, d.name, timing_root)
        timing, steps, sfile = read_timing(tfile, d.name)
        check_evaluation(d, metrics, episodes, sfile, steps)
        out[d.name] = {
            "metrics": metrics,
            "episodes": episodes,
            "timing": steps,
            "latency": timing["latency"],
            "speech_seconds": timing.get("speech_seconds_mean"),
        }
        if out[d.name]["speech_seconds"] is None and "speech" in metrics:
            # Told the targets of `commands`' file: its wall-clock summary lies beside.
            commands = tfile.with_name(COMMANDS_TIMING)
            if commands not in commands_seconds and commands.exists():
                commands_seconds[commands] = _commands_seconds(commands)
            out[d.name]["speech_seconds"] = commands_seconds.get(commands)
    if not out:
        raise FileNotFoundError(
            f"no evaluations under {root}: run `dvc repro` (or `python -m pipeline evaluate`) first"
        )
    return out


def profile_runs(cfg) -> list[str]:
    """The training runs of a profile: each trained variant with each seed. With the reference
    agents, the evaluations its report reads; others under the evaluations' folder (a
    profile's rows from before, runs made by hand) are not its inputs and stay out."""
    from pipeline.provenance import trained_runs

    return [name for name, _, _ in trained_runs(cfg.to_dict())]


def check_complete(cfg, root: Path, evals: dict) -> None:
    """Every run the profile trains must have its evaluation: one missing is an error, not a
    row silently left out."""
    for name in profile_runs(cfg):
        if name not in evals:
            raise UserError(
                f"{Path(root) / name} is missing, but profile {cfg.profile!r} trains {name}; "
                f"run `dvc repro evaluate@{name}` (after `dvc repro train@{name}`)"
            )


def _cell(m: dict, key: str) -> str:
    lo, hi = m[f"{key}_ci"]
    return f"{100 * m[key]:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _order(names) -> list[str]:
    refs = [n for n in REFERENCE_AGENTS if n in names]
    return sorted(n for n in names if n not in REFERENCE_AGENTS) + refs


def table_rows(evals: dict[str, dict], which: str = "true_target") -> list[str]:
    rows = [
        "| agent | SPL (All) | Success (All) | SPL (L>=5) | Success (L>=5) | episodes |",
        "|---|---|---|---|---|---|",
    ]
    for name in _order(evals):
        m = evals[name]["metrics"].get(which)
        if m is None:
            continue
        a, h = m["all"], m["hard"]
        rows.append(
            f"| {name} | {_cell(a, 'spl')} | {_cell(a, 'success')} | {_cell(h, 'spl')} | {_cell(h, 'success')} | {a['episodes']} |"
        )
    return rows


TRAIN_SUCCESS_POINTS = 3
"""Curve points averaged for a run's training success (each point averages the training
episodes of the updates since the validation before it: about 1,000 episodes at the default
profile's settings)."""


def training_success(models: Path | None, names) -> dict[str, float]:
    """Each run's success on its training episodes at the end of training: the mean of the
    last ``TRAIN_SUCCESS_POINTS`` curve points of ``models/NAME/curves.json`` (runs without
    one are left out). These are the training rollouts themselves (sampled actions, dropout
    on, training's own episode sampler), not the evaluation protocol run on training scenes."""
    out = {}
    for name in names if models is not None else ():
        path = Path(models) / name / "curves.json"
        if not path.exists():
            continue
        try:
            curve = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise UserError(
                f"{path} is corrupt ({e.msg}); re-run its training (`dvc repro train@{name}`)"
            ) from None
        if not isinstance(curve, list) or not all(isinstance(p, dict) for p in curve):
            raise UserError(
                f"{path} is not a list of curve points; re-run its training "
                f"(`dvc repro train@{name}`)"
            )
        points = [p["train_success"] for p in curve if p.get("train_success") is not None]
        if points:
            out[name] = float(np.mean(points[-TRAIN_SUCCESS_POINTS:]))
    return out


def rows_of(evals: dict[str, dict], models: Path | None = None) -> list:
    """The Table II rows of ``evals`` over their seeds, paired against the baseline, with
    their training success when ``models`` (the training outputs' folder) is given."""
    from evaluate.rows import table_rows

    return table_rows(evals, training=training_success(models, evals))


def voice_gap(metrics: dict) -> float | None:
    """Success (All) by voice minus success told the true target, in points, on the same
    episodes: what mishearing costs navigation (None without a voice evaluation)."""
    if "voice" not in metrics or "true_target" not in metrics:
        return None
    return 100 * (metrics["voice"]["all"]["success"] - metrics["true_target"]["all"]["success"])


def flat_metrics(evals: dict[str, dict], rows: list | None = None) -> dict:
    """For ``dvc metrics show/diff``: one flat dict per agent, in percent; with ``rows``, also
    each Table II row over its seeds (``rows``: mean, interval, paired difference to the
    baseline)."""
    out = {}
    for name, e in evals.items():
        m = e["metrics"]
        row = {}
        for which in ("true_target", "voice"):
            if which in m:
                pre = "" if which == "true_target" else "voice_"
                row[f"{pre}spl_all"] = round(100 * m[which]["all"]["spl"], 2)
                row[f"{pre}success_all"] = round(100 * m[which]["all"]["success"], 2)
                row[f"{pre}spl_l5"] = round(100 * m[which]["hard"]["spl"], 2)
                row[f"{pre}success_l5"] = round(100 * m[which]["hard"]["success"], 2)
        gap = voice_gap(m)
        if gap is not None:
            row["voice_minus_true_success_all"] = round(gap, 2)
        out[name] = row
    if rows:
        from evaluate.rows import metrics

        out["rows"] = metrics(rows)
    return out


def write_report(
    cfg,
    evals_root: Path,
    out: Path,
    scenes_store: Path,
    metrics_path: Path | None = None,
    timing_root: Path | None = None,
    models_root: Path | None = None,
    perception_root: Path | None = None,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    evals = load_evaluations(evals_root, timing_root, [*profile_runs(cfg), *REFERENCE_AGENTS])
    check_complete(cfg, evals_root, evals)
    rows = rows_of(evals, models_root)
    flat = json.dumps(flat_metrics(evals, rows), indent=1)
    perception = read_perception(perception_root)
    with writing_folder(out) as tmp:
        _write_report_files(cfg, evals, evals_root, tmp, scenes_store, rows, flat)
        if perception:
            for png in sorted(perception_root.glob("*.png")):
                shutil.copy(png, tmp / f"perception_{png.name}")
            md = tmp / "report.md"
            md.write_text(md.read_text() + perception_markdown(perception, perception_root))
    if metrics_path is not None:  # DVC's metrics file, outside the report folder (an output)
        write_text(metrics_path, flat)
    return out / "report.md"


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
    ok = isinstance(data, dict) and _numbers(data)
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


def _write_report_files(
    cfg, evals: dict, evals_root: Path, tmp: Path, scenes_store: Path, rows: list, flat: str
) -> None:
    plot_bars(evals, tmp / "bars.png")
    plot_success_by_length(evals, tmp / "success_by_length.png")
    plot_inference_time(evals, tmp / "inference_time.png")
    samples = plot_trajectories(cfg, evals, tmp / "trajectories.png", scenes_store)
    extra = []
    for name in _order(evals):
        src = evals_root / name / "attention.png"
        if src.exists():
            shutil.copy(src, tmp / f"attention_{name}.png")
            extra.append(f"![attention of {name}](attention_{name}.png)")
    (tmp / "report.md").write_text(render_markdown(cfg, evals, samples, extra, rows))
    (tmp / "metrics.json").write_text(flat)
    (tmp / "provenance.json").write_text(
        json.dumps(provenance(cfg, stage="report", inputs={"evaluations": sorted(evals)}), indent=1)
    )


def render_markdown(
    cfg, evals: dict[str, dict], samples: list[str], extra: list[str], rows: list | None = None
) -> str:
    from evaluate.rows import estimated_markdown
    from evaluate.rows import markdown as rows_markdown

    lines = [
        "# MVV-IN evaluation report",
        "",
        f"Profile `{cfg.profile}`; split `{next(iter(evals.values()))['metrics']['split']}`; "
        f"{cfg.episodes.per_room_type} episodes per room type, seed {cfg.episodes.seed}. "
        "Percent, with 95% intervals (Wilson for success, normal for SPL). L counts actions "
        "including Done, as SAVN does; L>=5 is the subset with optimal length >= 5.",
        "",
        "## Our simulator (the agent told the true target)",
        "",
        *table_rows(evals, "true_target"),
        "",
    ]
    if rows:
        lines += [
            "## Table II rows over seeds, paired against the baseline",
            "",
            "Each row's mean over its seeds, with a 95% interval from a two-level bootstrap "
            "(seeds, then the shared episodes), and its difference to the baseline on the same "
            "episodes with a 95% paired-bootstrap interval. A row is called better or worse "
            "only when that interval excludes 0; with one seed the intervals cover episodes, "
            "not training noise.",
            "",
            *rows_markdown(rows),
            "",
        ]
        estimated = estimated_markdown(rows)
        if estimated:
            lines += [
                "## Estimated against exact modalities",
                "",
                "Each est_ row takes its modality from a network trained on the training "
                "scenes (the perception stage) where its twin reads the simulator's exact "
                "channel; both played the same test episodes. How much of the exact row's gain "
                "over the baseline survives perception error:",
                "",
                *estimated,
                "",
            ]
    if any("voice" in e["metrics"] for e in evals.values()):
        lines += [
            "## Vision and voice: the agent told the target recognised from speech",
            "",
            *table_rows(evals, "voice"),
            "",
        ]
        lines += [
            "Success by voice minus success told the true target, on the same episodes, in "
            "points: what mishearing costs navigation.",
            "",
            "| agent | speech target accuracy | success by voice - true target (points) "
            "| speech seconds per command |",
            "|---|---|---|---|",
        ]
        for name in _order(evals):
            m = evals[name]["metrics"]
            s = m.get("speech")
            if s:
                sec = evals[name].get("speech_seconds")
                gap = voice_gap(m)
                lines.append(
                    f"| {name} | {100 * s['target_accuracy']:.1f} | "
                    f"{'-' if gap is None else f'{gap:+.1f}'} | "
                    f"{'-' if sec is None else f'{sec:.3f}'} |"
                )
        lines.append("")
    lines += [
        "## Inference speed",
        "",
        "| agent | ms per step (mean) | p95 | steps |",
        "|---|---|---|---|",
    ]
    for name in _order(evals):
        lat = evals[name]["latency"]
        if lat.get("mean_ms") is not None:
            lines.append(
                f"| {name} | {lat['mean_ms']:.3f} | {lat['p95_ms']:.3f} | {lat['steps']} |"
            )
    lines += [
        "",
        "## Reference figures from the papers (AI2-THOR, not directly comparable)",
        "",
        "These were measured on AI2-THOR's offline scenes, which cannot be had here; our scenes, "
        "renderer and training budget differ, so only the ordering of variants is worth comparing.",
        "",
        "| source | row | SPL (All) | Success (All) | SPL (L>=5) | Success (L>=5) |",
        "|---|---|---|---|---|---|",
    ]
    for row, v in PAPER_TABLE_II.items():
        lines.append(f"| MVV-IN Table II | {row} | " + " | ".join(f"{x:.2f}" for x in v) + " |")
    for row, v in SAVN_PAPER.items():
        lines.append(f"| SAVN (CVPR 2019) | {row} | " + " | ".join(f"{x:.2f}" for x in v) + " |")
    lines += [
        "",
        "## Pictures",
        "",
        "![SPL and success per agent](bars.png)",
        "",
        "![success against optimal length](success_by_length.png)",
        "",
        "![cumulative inference time (the paper's Fig. 7)](inference_time.png)",
        "",
        "![sample trajectories](trajectories.png)",
        "",
        *(f"- {s}" for s in samples),
        "",
        *extra,
        "",
    ]
    return "\n".join(lines)


def plot_bars(evals: dict[str, dict], path: Path) -> None:
    import matplotlib.pyplot as plt

    names = _order(evals)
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
    for name in _order(evals):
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
    for name in _order(evals):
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
