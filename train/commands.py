"""``python -m pipeline train --variant V``: train one Table II variant on cached features."""

from __future__ import annotations

import json
import os
from pathlib import Path

from pipeline.cli import add_profile_args
from pipeline.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("train", help="train one MVV-IN variant (params.yaml `variants:`)")
    p.add_argument("--variant", required=True, help="a key of params.yaml `variants:`")
    p.add_argument(
        "--seed", type=int, default=None, help="training seed (default: params.yaml train.seed)"
    )
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default datasets/models/NAME: pipeline.runs.run_name)",
    )
    p.add_argument("--fresh", action="store_true", help="ignore an existing last.pt")
    add_profile_args(p)
    p.set_defaults(func=cmd_train)


def cmd_train(args) -> int:
    from pipeline.config import load_config
    from pipeline.runs import run_name
    from train.config import train_config, variant_config
    from train.driver import TrainingDiverged, train

    cfg = load_config(args.profile, args.params)
    if args.seed is not None:
        if args.seed < 0:
            raise UserError(f"--seed must be >= 0, got {args.seed}")
        cfg = cfg.with_setting("train", "seed", args.seed)
    tc = train_config(cfg)
    variant_config(cfg, args.variant)  # unknown variant -> a clear error
    out = Path(args.out or f"datasets/models/{run_name(args.variant, tc.seed)}")
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1:
        import torch.distributed as dist

        dist.init_process_group("nccl" if tc.device.startswith("cuda") else "gloo")
    try:
        state = train(cfg, args.variant, out, fresh=args.fresh)
    except TrainingDiverged as e:
        raise UserError(str(e)) from None
    end = state["curves"][-1] if state["curves"] else {}
    print(json.dumps({"variant": args.variant, "seed": tc.seed, "updates": state["update"], **end}))
    return 0
