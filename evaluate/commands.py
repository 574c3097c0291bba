"""``python -m pipeline evaluate``, ``commands`` and ``report``."""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from pipeline.cli import add_profile_args
from pipeline.config import load_config
from pipeline.errors import UserError
from pipeline.jsonl import read_jsonl
from pipeline.outputs import clean_stale_temporaries, output_lock, write_text, writing_folder
from pipeline.provenance import provenance
from pipeline.sim.store import DEFAULT_STORE

EVAL_ROOT = Path("datasets/eval")
REPORT_ROOT = Path("reports/eval")
TIMING_ROOT = Path("reports/timing")
"""Wall-clock measurements of each evaluation, kept apart from the evaluation folder, which
holds only what the same inputs reproduce byte for byte, so DVC sees an unchanged evaluation
when it is run again: ``NAME.json`` the summary (a DVC metrics file, numbers only) and
``NAME.steps.json`` every episode's per-step decision times (a plain output)."""
COMMANDS_FILE = Path("datasets/commands/commands.jsonl")
SPEECH_KEYS = (
    "command",
    "voice",
    "transcript",
    "recognised_target",
    "confidence",
    "error",
)


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="run an agent on the seeded episode list; SPL and success")
    add_profile_args(p)
    p.add_argument("--agent", required=True, help="random | oracle | policy (a trained variant)")
    p.add_argument("--variant", help="with --agent policy: the trained variant to load")
    p.add_argument(
        "--seed", type=int, default=None, help="with --variant: the training seed (default 0)"
    )
    p.add_argument("--checkpoint", type=Path, help="with --agent policy: a checkpoint file")
    p.add_argument(
        "--without",
        action="append",
        default=[],
        metavar="INPUT",
        help="with --agent policy: zero this input's A-tensor in every step (repeatable), to "
        "measure what the policy reads from it; give --out, the run's own folder keeps its "
        "evaluation with every input",
    )
    p.add_argument("--split", help="episodes' split (default: episodes.split)")
    p.add_argument("--voice", action="store_true", help="also drive episodes by spoken commands")
    p.add_argument("--voice-from", type=Path, help="commands already recognised (`commands`)")
    p.add_argument("--scenes", type=Path, default=DEFAULT_STORE)
    p.add_argument("--out", type=Path, help="output folder (default: datasets/eval/NAME)")
    p.add_argument(
        "--timing",
        type=Path,
        help="wall-clock summary (default: reports/timing/NAME.json, or OUT.timing.json "
        "beside an --out folder); the per-step times go beside it, in NAME.steps.json",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("commands", help="speak and recognise each evaluation episode's command")
    add_profile_args(p)
    p.add_argument("--split", help="episodes' split (default: episodes.split)")
    p.add_argument("--scenes", type=Path, default=DEFAULT_STORE)
    p.add_argument("--out", type=Path, help=f"the commands file (default: {COMMANDS_FILE})")
    p.add_argument(
        "--timing",
        type=Path,
        help="wall-clock seconds per command (default: reports/timing/commands.json, where the "
        "report looks, or OUT.timing.json beside an --out file)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="processes that speak and recognise the commands (the same records for any number)",
    )
    p.set_defaults(func=cmd_commands)

    p = sub.add_parser("export-eval-mcap", help="an evaluation episode as MCAP for Foxglove")
    add_profile_args(p)
    p.add_argument("eval_dir", type=Path, help="an evaluation folder, e.g. datasets/eval/baseline")
    p.add_argument("--episode", default="0", help="index in episodes.jsonl, or an episode id")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--scenes", type=Path, default=DEFAULT_STORE)
    p.set_defaults(func=cmd_export_eval_mcap)

    p = sub.add_parser("report", help="the Markdown report, plots and DVC metrics of evaluations")
    add_profile_args(p)
    p.add_argument("--evals", type=Path, default=EVAL_ROOT)
    p.add_argument("--out", type=Path, default=REPORT_ROOT)
    p.add_argument("--metrics", type=Path, default=Path("reports/metrics.json"))
    p.add_argument(
        "--models",
        type=Path,
        help="training outputs (datasets/models): each row's training success from its "
        "runs' curves.json, beside its test success",
    )
    p.add_argument(
        "--timing",
        type=Path,
        help="folder of the evaluations' NAME.json and NAME.steps.json timing files "
        "(default: EVALS/NAME.timing.json where it exists, else reports/timing)",
    )
    p.add_argument(
        "--timing-out",
        type=Path,
        help="folder for the wall-clock figures (report.md: ms per step, speech seconds; "
        "inference_time.png: Fig. 7), kept out of --out, which the same evaluations reproduce "
        "byte for byte (default: reports/timing for the default --out, else OUT.timing)",
    )
    p.add_argument(
        "--perception",
        type=Path,
        help="the perception stage's folder of metrics.json and pictures (reports/perception): "
        "the estimated modalities' quality in the report",
    )
    p.add_argument("--scenes", type=Path, default=DEFAULT_STORE)
    p.set_defaults(func=cmd_report)


def make_agent(args, cfg):
    from evaluate.agents import AGENTS

    if getattr(args, "without", []) and args.agent != "policy":
        raise UserError(f"--without needs --agent policy (a network's inputs), not {args.agent!r}")
    if args.agent in AGENTS:
        return AGENTS[args.agent](), args.agent
    if args.agent == "policy":
        if not (args.variant or args.checkpoint):
            raise UserError("--agent policy needs --variant NAME or --checkpoint FILE")
        from evaluate.policy import PolicyAgent
        from pipeline.runs import run_name

        seed = args.seed or 0
        agent = PolicyAgent.load(cfg, variant=args.variant, checkpoint=args.checkpoint, seed=seed)
        withhold(agent.policy.model, getattr(args, "without", []))
        return agent, run_name(args.variant, seed) if args.variant else agent.name
    raise UserError(f"unknown agent {args.agent!r}; valid: {sorted(AGENTS) + ['policy']}")


def withhold(model, names: list[str]) -> None:
    """Zero the A-tensors of inputs ``names`` of ``model`` in every step (``--without``)."""
    unknown = sorted(set(names) - set(model.inputs))
    if unknown:
        raise UserError(
            f"--without {unknown[0]}: not an input of this policy; its inputs: {list(model.inputs)}"
        )
    model.withheld = frozenset(names)


def evaluate_agent(agent, scenes, episodes, heard=None, split="test", progress=True):
    """Every episode with the true target, and with the recognised one when ``heard`` (one
    record of :func:`evaluate.voice.hear_episodes` per episode) is given. Returns the episode
    records and each episode's per-step decision times."""
    from tqdm import tqdm

    from evaluate.runner import run_episode

    by_id = {s.id: s for s in scenes}

    def play(scene, ep, k, target=None):
        if hasattr(agent, "play"):  # a trained policy plays whole episodes
            return agent.play(scene, ep, split, scenes, seed=k, target=target)
        result = run_episode(agent, scene, ep, episode_seed=k, target=target)
        return result.record, result.seconds

    records, timings = [], []
    name = getattr(agent, "name", "")
    for k, ep in enumerate(
        tqdm(episodes, desc=f"evaluate {name}", file=sys.stderr, disable=not progress)
    ):
        scene = by_id[ep.scene_id]
        rec, seconds = play(scene, ep, k)
        timings.append(seconds)
        if heard is not None:
            h = heard[k]
            if h["episode_id"] != ep.episode_id or h["target"] != ep.target:
                raise UserError(
                    f"spoken commands do not match the episodes at {ep.episode_id}: re-run `dvc repro commands`"
                )
            rec["speech"] = {key: h[key] for key in SPEECH_KEYS}
            keys = ("success", "episode_length", "actions", "final_key")
            if h["recognised_target"] is None:  # nothing usable was heard: the agent never starts
                voiced = {
                    "success": False,
                    "episode_length": 0,
                    "actions": [],
                    "final_key": ep.start_key,
                }
            elif h["recognised_target"] == ep.target:
                voiced = {key: rec[key] for key in keys}
            else:
                other, _ = play(scene, ep, k, target=h["recognised_target"])
                voiced = {key: other[key] for key in keys}
            rec["voice"] = voiced
        records.append(rec)
    return records, timings


def _episodes(cfg, split: str, store: Path):
    from pipeline.sim.episodes import sample_episodes
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import get_scene

    if cfg.scenes.source == "savn":  # SAVN's own episodes, in their scenes
        from pipeline.savn_import.episodes import release_episodes

        return release_episodes(cfg, split, store)
    scenes = [get_scene(s.id, cfg, store) for s in scene_ids(cfg.scenes) if s.split == split]
    if not scenes:
        raise UserError(f"profile {cfg.profile!r} has no {split} scenes")
    return scenes, sample_episodes(scenes, cfg.episodes.per_room_type, cfg.episodes.seed)


def _hear(cfg, episodes, workers: int = 1) -> tuple[list[dict], list[float]]:
    from evaluate.voice import VoiceCommander, hear_episodes
    from pipeline.speech.config import speech_config

    commander = VoiceCommander(speech_config(cfg), seed=cfg.episodes.seed)
    return hear_episodes(commander, episodes, workers=workers)


def _latency(timings: list[list[float]]) -> dict:
    step_s = np.array([t for ts in timings for t in ts])
    if not len(step_s):  # no step to time: no mean or percentile (a metric is a number)
        return {"steps": 0, "total_s": 0.0}
    return {
        "steps": int(len(step_s)),
        "mean_ms": float(step_s.mean() * 1e3),
        "p50_ms": float(np.percentile(step_s, 50) * 1e3),
        "p95_ms": float(np.percentile(step_s, 95) * 1e3),
        "total_s": float(step_s.sum()),
    }


def cmd_evaluate(args) -> int:
    cfg = load_config(args.profile, args.params)
    if args.variant:
        from pipeline.runs import run_name

        out = args.out or EVAL_ROOT / run_name(args.variant, args.seed or 0)
    else:
        out = args.out or EVAL_ROOT / args.agent
    with output_lock(out, "evaluate"):
        clean_stale_temporaries(out)
        return _evaluate(args, cfg, out)


def _evaluate(args, cfg, out: Path) -> int:
    from evaluate.evaluations import steps_file
    from evaluate.metrics import evaluate_metrics

    split = args.split or cfg.episodes.split
    if getattr(args, "without", []) and args.out is None:
        raise UserError(
            "--without needs --out: the run's own folder keeps its evaluation with every input"
        )
    if out.exists() and not args.overwrite:
        raise UserError(f"{out} exists; pass --overwrite to replace it")
    agent, name = make_agent(args, cfg)
    scenes, episodes = _episodes(cfg, split, args.scenes)
    heard, speech_seconds = None, []
    if args.voice_from:
        heard = read_jsonl(args.voice_from, "re-run `dvc repro commands`")
        if len(heard) != len(episodes):
            raise UserError(
                f"{args.voice_from} has {len(heard)} commands for {len(episodes)} episodes: re-run `dvc repro commands`"
            )
    elif args.voice:
        heard, speech_seconds = _hear(cfg, episodes)
    records, timings = evaluate_agent(agent, scenes, episodes, heard, split)
    metrics = {"agent": name, "split": split, "true_target": evaluate_metrics(records)}
    if args.variant:
        metrics.update(variant=args.variant, train_seed=args.seed or 0)
    if getattr(args, "without", []):
        metrics["withheld_inputs"] = sorted(set(args.without))
    timing = {"latency": _latency(timings)}  # DVC's metrics: numbers only
    if heard is not None:
        metrics["voice"] = evaluate_metrics([{**r, **r["voice"]} for r in records])
        metrics["speech"] = {
            "target_accuracy": float(
                np.mean([r["speech"]["recognised_target"] == r["target"] for r in records])
            ),
        }
    if speech_seconds:  # recognised here, not read from a commands file
        timing["speech_seconds_mean"] = float(np.mean(speech_seconds))
    # The figure is drawn into a scratch folder that goes once the evaluation is written.
    with tempfile.TemporaryDirectory(prefix="mvvin-att-") as scratch:
        figures = (
            _attention_figure(agent, scenes, records, split, cfg, Path(scratch))
            if hasattr(agent, "play")
            else []
        )
        write_evaluation(out, metrics, records, cfg, [s.id for s in scenes], figures)
    summary = timing_path(args, out)
    steps = {"agent": name, "episode_step_seconds": timings}
    write_text(steps_file(summary), json.dumps(steps))
    write_text(summary, json.dumps(timing, indent=1))
    a, h = metrics["true_target"]["all"], metrics["true_target"]["hard"]
    line = f"{name}: {a['episodes']} episodes, success {100 * a['success']:.1f}%, SPL {100 * a['spl']:.1f}% (L>=5: {100 * h['success']:.1f}%, {100 * h['spl']:.1f}%)"
    if heard is not None:
        v = metrics["voice"]["all"]
        line += f"; by voice: success {100 * v['success']:.1f}%, SPL {100 * v['spl']:.1f}%, target heard right {100 * metrics['speech']['target_accuracy']:.1f}%"
    print(f"{out}: {line}")
    return 0


def cmd_commands(args) -> int:
    from evaluate.evaluations import COMMANDS_TIMING

    if args.workers < 1:
        raise UserError(f"commands: --workers must be >= 1, got {args.workers}")
    cfg = load_config(args.profile, args.params)
    _, episodes = _episodes(cfg, args.split or cfg.episodes.split, args.scenes)
    heard, seconds = _hear(cfg, episodes, args.workers)
    out = args.out or COMMANDS_FILE
    with output_lock(out, "commands"):
        write_text(out, "".join(json.dumps(h) + "\n" for h in heard))
    # Wall-clock figures go beside the evaluations' timings, outside what DVC hashes (as
    # `evaluate --timing` does: beside an --out given, else where the report reads them).
    timing = args.timing or (
        out.with_name(f"{out.stem}.timing.json") if args.out else TIMING_ROOT / COMMANDS_TIMING
    )
    write_text(
        timing,
        json.dumps(
            {
                "commands": len(seconds),
                "seconds_mean": float(np.mean(seconds)) if seconds else 0.0,
                "seconds_p95": float(np.percentile(seconds, 95)) if seconds else 0.0,
            },
            indent=1,
        ),
    )
    right = np.mean([h["recognised_target"] == h["target"] for h in heard])
    print(f"{out}: {len(heard)} commands, target recognised right in {100 * right:.1f}%")
    return 0


def _attention_figure(agent, scenes, records, split, cfg, folder: Path) -> list[Path]:
    """Fig. 6 for a policy with region self-attention, drawn into ``folder``: a successful
    episode, else the first."""
    from evaluate.attention import draw_attention

    if not records:
        return []
    path = folder / "attention.png"
    # A successful episode of some length reads best; else any episode with features to show.
    ranked = sorted(records, key=lambda r: (not r["success"], r["episode_length"] <= 3))
    for rec in ranked[:20]:
        scene = next(s for s in scenes if s.id == rec["scene"])
        if draw_attention(agent, scene, rec, split, scenes, cfg.render, path):
            return [path]
    return []


def _timing_out(out: Path) -> Path:
    """Where the report's wall-clock figures go by default: ``reports/timing`` for the default
    report folder, else ``OUT.timing`` beside the ``--out`` given."""
    return TIMING_ROOT if Path(out) == REPORT_ROOT else out.with_name(f"{out.name}.timing")


def timing_path(args, out: Path) -> Path:
    """The timing summary: ``--timing``, else ``reports/timing/NAME.json`` for the default
    output folder, else ``OUT.timing.json`` beside an output folder given with ``--out``; the
    per-step times go beside it (:func:`evaluate.evaluations.steps_file`)."""
    if args.timing:
        return args.timing
    if args.out:
        return out.with_name(f"{out.name}.timing.json")
    return TIMING_ROOT / f"{out.name}.json"


def write_evaluation(
    out: Path, metrics: dict, records: list, cfg, scene_list: list, figures=None
) -> None:
    """Write an evaluation folder atomically (temporary folder, then rename)."""
    agent = metrics.get("agent")
    # A policy's evaluation reads its run's settings; a reference agent's only the episodes'.
    stage = f"reference@{agent}" if "variant" not in metrics else f"evaluate@{agent}"
    prov = provenance(cfg, stage=stage, inputs={"agent": agent, "scenes": scene_list})
    with writing_folder(out) as tmp:
        for f in figures or []:
            shutil.copy(f, tmp / Path(f).name)
        (tmp / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=1))
        (tmp / "provenance.json").write_text(json.dumps(prov, indent=1))


def cmd_export_eval_mcap(args) -> int:
    from evaluate.mcap_export import export_evaluation_episode, policy_attention
    from pipeline.sim.store import get_scene

    cfg = load_config(args.profile, args.params)
    log = args.eval_dir / "episodes.jsonl"
    records = read_jsonl(log, "run the evaluation again (`dvc repro evaluate@NAME`)")
    if not records:
        raise UserError(
            f"{log} has no episodes; run the evaluation again (`dvc repro evaluate@NAME`)"
        )
    if args.episode.isdigit() and int(args.episode) < len(records):
        record = records[int(args.episode)]
    else:
        found = [r for r in records if r["episode_id"] == args.episode]
        if not found:
            raise UserError(
                f"no episode {args.episode!r} in {log}: give an index below {len(records)} or an id like {records[0]['episode_id']!r}"
            )
        record = found[0]
    scene = get_scene(record["scene"], cfg, args.scenes)
    metrics = json.loads((args.eval_dir / "metrics.json").read_text())
    attention = None
    if metrics.get("agent") not in (None, "random", "oracle"):
        from evaluate.policy import PolicyAgent

        agent = PolicyAgent.load(
            cfg, variant=metrics.get("variant", metrics["agent"]), seed=metrics.get("train_seed", 0)
        )
        scenes = [get_scene(s, cfg, args.scenes) for s in {r["scene"] for r in records}]
        attention = policy_attention(agent, scene, metrics["split"], scenes)
    counts = export_evaluation_episode(cfg, record, scene, args.out, attention)
    print(f"{args.out}: {record['episode_id']} ({sum(counts.values())} messages: {counts})")
    return 0


def cmd_report(args) -> int:
    from evaluate.report import write_report

    cfg = load_config(args.profile, args.params)
    with output_lock(args.out, "report"):
        clean_stale_temporaries(args.out)
        path = write_report(
            cfg,
            args.evals,
            args.out,
            args.scenes,
            args.metrics,
            args.timing,
            args.models,
            args.perception,
            args.timing_out or _timing_out(args.out),
        )
    print(path)
    return 0
