"""Reading the evaluations a report is made from, each checked against its own files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.protocol import REFERENCE_AGENTS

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


def numbers_only(tree) -> bool:
    if isinstance(tree, dict):
        return all(numbers_only(v) for v in tree.values())
    return isinstance(tree, int | float) and not isinstance(tree, bool)


def read_timing(tfile: Path, name: str) -> tuple[dict, list[list[float]], Path]:
    """The summary in ``tfile`` and the per-step times of its steps file, checked to belong
    together; (summary, one list of step seconds per episode, the steps file)."""
    summary = _read_json(tfile, name)
    sfile = steps_file(tfile)
    if not isinstance(summary, dict) or not numbers_only(summary) or "latency" not in summary:
        raise UserError(
            f"{tfile} is not a timing summary of numbers only (the per-step times belong in "
            f"{sfile}): an older or damaged file; {_rerun(name)}"
        )
    data = _read_json(sfile, name)
    steps = data.get("episode_step_seconds") if isinstance(data, dict) else None
    if not isinstance(steps, list) or not all(
        isinstance(ts, list) and all(numbers_only(t) for t in ts) for ts in steps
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
    from pipeline.runs import trained_runs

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


def ordered(names) -> list[str]:
    """Agents in the report's order: trained runs by name, then the reference agents."""
    refs = [n for n in REFERENCE_AGENTS if n in names]
    return sorted(n for n in names if n not in REFERENCE_AGENTS) + refs
