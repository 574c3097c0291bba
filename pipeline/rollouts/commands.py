"""Rollout sub-commands: ``rollouts`` (the DVC stage) and ``export-mcap``."""

from __future__ import annotations

from pathlib import Path

from pipeline.cli import add_profile_args
from pipeline.config import load_config
from pipeline.sim.store import DEFAULT_STORE


def register(sub) -> None:
    p = sub.add_parser("rollouts", help="record exploration rollouts as LeRobot datasets")
    add_profile_args(p)
    p.add_argument("--scenes", type=Path, default=DEFAULT_STORE, help="scene store to read")
    p.add_argument("--out", type=Path, default=Path("datasets/rollouts"))
    p.add_argument("--workers", type=int, default=None, help="default: rollouts.workers")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.set_defaults(func=cmd_rollouts)

    p = sub.add_parser("export-mcap", help="write one recorded episode as MCAP for Foxglove")
    p.add_argument("dataset", type=Path, help="a split folder, e.g. datasets/rollouts/train")
    p.add_argument("--episode", type=int, default=0)
    p.add_argument("--max-frames", type=int, default=None, help="only the first N frames")
    p.add_argument("--out", type=Path, default=None, help="default: out/EPISODE.mcap")
    p.set_defaults(func=cmd_export_mcap)


def cmd_rollouts(args) -> int:
    from pipeline.rollouts.config import rollouts_config
    from pipeline.rollouts.writer import write_rollouts

    cfg = load_config(args.profile, args.params)
    rcfg = rollouts_config(cfg)
    if cfg.scenes.source == "savn":  # SAVN's images, not rendered rollouts
        from pipeline.savn_import.rollouts import rollouts_stage

        summary = {"splits": rollouts_stage(cfg, args.scenes, args.out, args.overwrite)}
    else:
        summary = write_rollouts(cfg, rcfg, args.scenes, args.out, args.overwrite, args.workers)
    for split, s in summary["splits"].items():
        print(f"{args.out / split}: {s['episodes']} episodes, {s['frames']} frames, "
              f"{len(s['scenes'])} scenes")  # fmt: skip
    return 0


def cmd_export_mcap(args) -> int:
    from pipeline.rollouts.mcap_export import export_episode

    out = args.out or Path("out") / f"{args.dataset.name}_episode{args.episode}.mcap"
    counts = export_episode(args.dataset, args.episode, out, args.max_frames)
    print(f"{out}: " + ", ".join(f"{t} {n}" for t, n in counts.items()))
    return 0
