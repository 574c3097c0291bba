"""``python -m pipeline estimate``: a profile's time, disk and peak memory per stage on this CPU
and on GPU nodes (``pipeline.costs``, imported when the command runs: the other commands and
the stages that run them do not depend on it)."""

from __future__ import annotations

import json

from pipeline.cli import add_profile_args
from pipeline.sim.commands import positive_int


def register(sub) -> None:
    p = sub.add_parser("estimate", help="time, disk and memory of a profile's stages")
    add_profile_args(p)
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. train.episodes=64")
    p.add_argument("--gpus", type=positive_int, nargs="+", default=[1, 8], help="GPU counts (1 8)")
    p.add_argument("--cpu-cores", type=positive_int, default=16, help="CPU cores per GPU (16)")
    p.add_argument("--json", action="store_true", help="print the estimate as JSON, last")
    p.set_defaults(func=cmd_estimate)


def cmd_estimate(args) -> int:
    from pipeline.costs import estimate, load, render_text

    est = estimate(load(args.profile, args.params, args.overrides), args.gpus, args.cpu_cores)
    print(render_text(est))
    if args.json:
        print(json.dumps({**est, "overrides": list(args.overrides)}))
    return 0
