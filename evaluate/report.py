"""The report: the paper's Table II form with intervals, reference figures, and pictures."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from evaluate.evaluations import check_complete, load_evaluations, ordered, profile_runs
from evaluate.figures import (
    plot_bars,
    plot_inference_time,
    plot_success_by_length,
    plot_trajectories,
)
from evaluate.paper import PAPER_TABLE_II, SAVN_PAPER
from evaluate.perception_report import perception_markdown, read_perception
from pipeline.errors import UserError
from pipeline.outputs import write_text, writing_folder
from pipeline.protocol import REFERENCE_AGENTS
from pipeline.provenance import provenance


def _cell(m: dict, key: str) -> str:
    lo, hi = m[f"{key}_ci"]
    return f"{100 * m[key]:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def table_rows(evals: dict[str, dict], which: str = "true_target") -> list[str]:
    rows = [
        "| agent | SPL (All) | Success (All) | SPL (L>=5) | Success (L>=5) | episodes |",
        "|---|---|---|---|---|---|",
    ]
    for name in ordered(evals):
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
    timing_out: Path | None = None,
) -> Path:
    """The report folder ``out`` (what the same evaluations reproduce byte for byte) and, when
    ``timing_out`` is given, the wall-clock figures in that folder: ``report.md`` (ms per policy
    step, speech seconds per command) and ``inference_time.png`` (Fig. 7). They are measured on
    each run, so they stay out of ``out``, which DVC hashes."""
    import matplotlib

    matplotlib.use("Agg")
    evals = load_evaluations(evals_root, timing_root, [*profile_runs(cfg), *REFERENCE_AGENTS])
    check_complete(cfg, evals_root, evals)
    rows = rows_of(evals, models_root)
    flat = json.dumps(flat_metrics(evals, rows), indent=1)
    perception = read_perception(perception_root)
    with writing_folder(out) as tmp:
        timing_note = _where_timing_goes(timing_out)
        _write_report_files(cfg, evals, evals_root, tmp, scenes_store, rows, flat, timing_note)
        if perception:
            for png in sorted(perception_root.glob("*.png")):
                shutil.copy(png, tmp / f"perception_{png.name}")
            md = tmp / "report.md"
            md.write_text(md.read_text() + perception_markdown(perception, perception_root))
    if metrics_path is not None:  # DVC's metrics file, outside the report folder (an output)
        write_text(metrics_path, flat)
    if timing_out is not None:
        write_timing_report(cfg, evals, Path(timing_out))
    return out / "report.md"


TIMING_REPORT = "report.md"
TIMING_FIGURE = "inference_time.png"


def write_timing_report(cfg, evals: dict, out: Path) -> Path:
    """``out/report.md`` and ``out/inference_time.png``: the evaluations' wall-clock figures
    (each file written atomically; other files in ``out``, such as the timing summaries the
    figures are read from, are left alone)."""
    import io

    from pipeline.outputs import write_bytes

    png = io.BytesIO()
    plot_inference_time(evals, png)  # matplotlib's default format: PNG
    write_bytes(out / TIMING_FIGURE, png.getvalue())
    write_text(out / TIMING_REPORT, timing_markdown(cfg, evals))
    return out / TIMING_REPORT


def timing_markdown(cfg, evals: dict[str, dict]) -> str:
    lines = [
        "# MVV-IN evaluation report: wall-clock figures",
        "",
        f"Profile `{cfg.profile}`; split `{next(iter(evals.values()))['metrics']['split']}`. "
        "Measured on the machine that ran the evaluations, so they change from run to run; the "
        "navigation figures are in the report itself.",
        "",
        "## Inference speed",
        "",
        "| agent | ms per step (mean) | p95 | steps |",
        "|---|---|---|---|",
    ]
    for name in ordered(evals):
        lat = evals[name]["latency"]
        if lat.get("mean_ms") is not None:
            lines.append(
                f"| {name} | {lat['mean_ms']:.3f} | {lat['p95_ms']:.3f} | {lat['steps']} |"
            )
    seconds = {n: evals[n].get("speech_seconds") for n in ordered(evals)}
    if any(v is not None for v in seconds.values()):
        lines += [
            "",
            "## Speech",
            "",
            "| agent | speech seconds per command |",
            "|---|---|",
            *(f"| {n} | {v:.3f} |" for n, v in seconds.items() if v is not None),
        ]
    lines += [
        "",
        f"![cumulative inference time (the paper's Fig. 7)]({TIMING_FIGURE})",
        "",
    ]
    return "\n".join(lines)


def _where_timing_goes(timing_out: Path | None) -> str:
    """Where the report says its wall-clock figures are: ``timing_out``'s report, relative to
    the working directory (the repository root, for the stages) when it lies under it."""
    if timing_out is None:
        return "are not written with this report (`report --timing-out DIR` writes them)"
    target = Path(timing_out).resolve() / TIMING_REPORT
    try:
        shown = target.relative_to(Path.cwd().resolve())
    except ValueError:
        shown = target
    return f"are written to `{shown.as_posix()}`"


def _write_report_files(
    cfg,
    evals: dict,
    evals_root: Path,
    tmp: Path,
    scenes_store: Path,
    rows: list,
    flat: str,
    timing_note: str,
) -> None:
    plot_bars(evals, tmp / "bars.png")
    plot_success_by_length(evals, tmp / "success_by_length.png")
    samples = plot_trajectories(cfg, evals, tmp / "trajectories.png", scenes_store)
    extra = []
    for name in ordered(evals):
        src = evals_root / name / "attention.png"
        if src.exists():
            shutil.copy(src, tmp / f"attention_{name}.png")
            extra.append(f"![attention of {name}](attention_{name}.png)")
    (tmp / "report.md").write_text(render_markdown(cfg, evals, samples, extra, rows, timing_note))
    (tmp / "metrics.json").write_text(flat)
    (tmp / "provenance.json").write_text(
        json.dumps(provenance(cfg, stage="report", inputs={"evaluations": sorted(evals)}), indent=1)
    )


def render_markdown(
    cfg,
    evals: dict[str, dict],
    samples: list[str],
    extra: list[str],
    rows: list | None,
    timing_note: str,
) -> str:
    """The report's Markdown; ``timing_note`` says where its wall-clock figures were written
    (:func:`_where_timing_goes`)."""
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
            "| agent | speech target accuracy | success by voice - true target (points) |",
            "|---|---|---|",
        ]
        for name in ordered(evals):
            m = evals[name]["metrics"]
            s = m.get("speech")
            if s:
                gap = voice_gap(m)
                lines.append(
                    f"| {name} | {100 * s['target_accuracy']:.1f} | "
                    f"{'-' if gap is None else f'{gap:+.1f}'} |"
                )
        lines.append("")
    lines += [
        "## Wall-clock figures",
        "",
        "Inference speed (ms per policy step), the cumulative inference time (the paper's "
        "Fig. 7) and the speech seconds per command change from run to run, so they are not "
        f"in this report, which the same evaluations reproduce byte for byte: they {timing_note}.",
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
        "![sample trajectories](trajectories.png)",
        "",
        *(f"- {s}" for s in samples),
        "",
        *extra,
        "",
    ]
    return "\n".join(lines)
