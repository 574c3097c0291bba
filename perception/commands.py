"""``python -m pipeline perception``: the DVC stage ``perception``."""

from __future__ import annotations

from pathlib import Path

from pipeline.cli import add_profile_args


def register(sub) -> None:
    p = sub.add_parser(
        "perception",
        help="train the segmentation, depth and detection networks on the training split's "
        "ground truth; score them on the validation and test scenes",
    )
    add_profile_args(p)
    p.add_argument("--rollouts", type=Path, default=Path("datasets/rollouts"))
    p.add_argument("--out", type=Path, default=Path("datasets/perception"))
    p.add_argument("--metrics", type=Path, default=Path("reports/perception/metrics.json"))
    p.add_argument("--plots", type=Path, default=Path("reports/perception"))
    p.set_defaults(func=cmd_perception)


def cmd_perception(args) -> int:
    from perception.config import perception_config
    from perception.stage import run_stage
    from pipeline.config import load_config
    from pipeline.provenance import provenance

    cfg = load_config(args.profile, args.params)
    pcfg = perception_config(cfg)
    metrics = run_stage(
        pcfg, args.rollouts, args.out, args.metrics, args.plots, provenance(cfg, "perception")
    )
    for task, m in metrics.items():
        test = ", ".join(f"{k} {v:.3f}" for k, v in m["test"].items())
        print(f"perception {task}: test {test}")
    return 0
