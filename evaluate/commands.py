"""``python -m pipeline evaluate`` and ``python -m pipeline report``."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

from pipeline.cli import UserError, add_profile_args
from pipeline.config import load_config
from pipeline.provenance import provenance
from pipeline.sim.store import DEFAULT_STORE

EVAL_ROOT = Path("datasets/eval")


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="run an agent on the seeded episode list; SPL and success")
    add_profile_args(p)
    p.add_argument("--agent", required=True, help="random | oracle | policy (a trained variant)")
    p.add_argument("--variant", help="with --agent policy: the trained variant to load")
    p.add_argument("--checkpoint", type=Path, help="with --agent policy: a checkpoint file")
    p.add_argument("--split", help="episodes' split (default: episodes.split)")
    p.add_argument(
        "--voice", action="store_true", help="also drive the episodes by spoken commands"
    )
    p.add_argument("--scenes", type=Path, default=DEFAULT_STORE)
    p.add_argument("--out", type=Path, help="output folder (default: datasets/eval/NAME)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("report", help="the Markdown report, plots and DVC metrics from evaluations")
    add_profile_args(p)
    p.add_argument("--evals", type=Path, default=EVAL_ROOT)
    p.add_argument("--out", type=Path, default=Path("reports"))
    p.add_argument("--scenes", type=Path, default=DEFAULT_STORE)
    p.set_defaults(func=cmd_report)


def make_agent(args, cfg):
    from evaluate.agents import AGENTS

    if args.agent in AGENTS:
        return AGENTS[args.agent](), args.agent
    if args.agent == "policy":
        if not (args.variant or args.checkpoint):
            raise UserError("--agent policy needs --variant NAME or --checkpoint FILE")
        from evaluate.policy import PolicyAgent

        agent = PolicyAgent.load(cfg, variant=args.variant, checkpoint=args.checkpoint)
        return agent, args.variant or args.checkpoint.stem
    raise UserError(f"unknown agent {args.agent!r}; valid: {sorted(AGENTS) + ['policy']}")


def evaluate_agent(
    agent, scenes, episodes, commander=None, progress: bool = True
) -> tuple[list[dict], list[list[float]]]:
    """Every episode with the true target, and with the recognised one when ``commander`` is given."""
    from tqdm import tqdm

    from evaluate.runner import run_episode

    by_id = {s.id: s for s in scenes}
    records, timings = [], []
    for k, ep in enumerate(
        tqdm(
            episodes,
            desc=f"evaluate {getattr(agent, 'name', '')}",
            file=sys.stderr,
            disable=not progress,
        )
    ):
        scene = by_id[ep.scene_id]
        result = run_episode(agent, scene, ep, episode_seed=k)
        rec = result.record
        timings.append(result.seconds)
        if commander is not None:
            command = commander.command_for(k, ep.target)
            heard = commander.hear(command, scene.room_type)
            rec["speech"] = {
                "command": command.text,
                "voice": command.voice,
                "transcript": heard.transcript,
                "recognised_target": heard.target,
                "confidence": heard.confidence,
                "seconds": round(heard.seconds, 4),
                "error": heard.error,
            }
            if heard.target is None:
                voiced = {
                    "success": False,
                    "episode_length": 0,
                    "actions": [],
                    "final_key": ep.start_key,
                }
            elif heard.target == ep.target:
                voiced = {
                    k2: rec[k2] for k2 in ("success", "episode_length", "actions", "final_key")
                }
            else:
                other = run_episode(agent, scene, ep, episode_seed=k, target=heard.target).record
                voiced = {
                    k2: other[k2] for k2 in ("success", "episode_length", "actions", "final_key")
                }
            rec["voice"] = voiced
        records.append(rec)
    return records, timings


def _voice_records(records: list[dict]) -> list[dict]:
    return [{**r, **r["voice"]} for r in records]


def cmd_evaluate(args) -> int:
    from evaluate.metrics import evaluate_metrics
    from pipeline.sim.episodes import sample_episodes
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import get_scene

    cfg = load_config(args.profile, args.params)
    split = args.split or cfg.episodes.split
    agent, name = make_agent(args, cfg)
    out = args.out or EVAL_ROOT / name
    if out.exists() and not args.overwrite:
        raise UserError(f"{out} exists; pass --overwrite to replace it")
    scenes = [get_scene(s.id, cfg, args.scenes) for s in scene_ids(cfg.scenes) if s.split == split]
    if not scenes:
        raise UserError(f"profile {cfg.profile!r} has no {split} scenes")
    episodes = sample_episodes(scenes, cfg.episodes.per_room_type, cfg.episodes.seed)
    commander = None
    if args.voice:
        from evaluate.voice import VoiceCommander
        from pipeline.speech.config import speech_config

        commander = VoiceCommander(speech_config(cfg), seed=cfg.episodes.seed)
    records, timings = evaluate_agent(agent, scenes, episodes, commander)
    step_s = np.array([t for ts in timings for t in ts]) if timings else np.zeros(0)
    metrics = {
        "agent": name,
        "split": split,
        "true_target": evaluate_metrics(records),
        "latency": {
            "steps": int(len(step_s)),
            "mean_ms": float(step_s.mean() * 1e3) if len(step_s) else None,
            "p50_ms": float(np.percentile(step_s, 50) * 1e3) if len(step_s) else None,
            "p95_ms": float(np.percentile(step_s, 95) * 1e3) if len(step_s) else None,
            "total_s": float(step_s.sum()),
        },
    }
    if commander is not None:
        heard = [r["speech"]["recognised_target"] == r["target"] for r in records]
        metrics["voice"] = evaluate_metrics(_voice_records(records))
        metrics["speech"] = {
            "target_accuracy": float(np.mean(heard)),
            "mean_seconds": float(np.mean([r["speech"]["seconds"] for r in records])),
        }
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    (tmp / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (tmp / "timing.json").write_text(json.dumps({"episode_step_seconds": timings}))
    (tmp / "metrics.json").write_text(json.dumps(metrics, indent=1))
    (tmp / "provenance.json").write_text(
        json.dumps(
            provenance(
                cfg, stage="evaluate", inputs={"agent": name, "scenes": [s.id for s in scenes]}
            ),
            indent=1,
        )
    )
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    m = metrics["true_target"]
    line = f"{name}: {m['all']['episodes']} episodes, success {100 * m['all']['success']:.1f}%, SPL {100 * m['all']['spl']:.1f}% (L>=5: {100 * m['hard']['success']:.1f}%, {100 * m['hard']['spl']:.1f}%)"
    if commander is not None:
        v = metrics["voice"]["all"]
        line += f"; by voice: success {100 * v['success']:.1f}%, SPL {100 * v['spl']:.1f}%, target accuracy {100 * metrics['speech']['target_accuracy']:.1f}%"
    print(f"{out}: {line}")
    return 0


def cmd_report(args) -> int:
    from evaluate.report import write_report

    cfg = load_config(args.profile, args.params)
    path = write_report(cfg, args.evals, args.out, args.scenes)
    print(path)
    return 0
