"""``python -m pipeline featurize --modality M``: the DVC stage ``featurize@M``."""

from __future__ import annotations

from pathlib import Path

from pipeline.cli import UserError, add_profile_args


def register(sub) -> None:
    from featurize.config import MODALITIES

    p = sub.add_parser("featurize", help="encode rollout frames into per-modality feature caches")
    add_profile_args(p)
    p.add_argument("--modality", required=True, help=f"one of {list(MODALITIES)}, or all")
    p.add_argument("--rollouts", type=Path, default=Path("datasets/rollouts"))
    p.add_argument("--out", type=Path, default=Path("datasets/features"))
    p.add_argument("--device", default=None, help="default: featurize.device")
    p.add_argument("--workers", type=int, default=None, help="default: featurize.workers")
    p.set_defaults(func=cmd_featurize)


def cmd_featurize(args) -> int:
    import time

    from featurize.cache import CacheError, open_cache
    from featurize.config import MODALITIES, featurize_config
    from featurize.stage import run_featurize
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    fcfg = featurize_config(cfg)
    mods = list(fcfg.modalities) if args.modality == "all" else [args.modality]
    bad = [m for m in mods if m not in MODALITIES]
    if bad:
        raise UserError(f"unknown modality {bad[0]!r}; valid: {list(MODALITIES)} or all")
    for m in mods:
        t = time.perf_counter()
        try:
            paths = run_featurize(cfg, m, args.rollouts, args.out, args.device, args.workers)
        except CacheError as e:  # e.g. the rgb cache the region sensor pools from
            raise UserError(str(e)) from None
        dt = time.perf_counter() - t
        for p in paths:
            c = open_cache(p)
            print(f"{p}: {c.meta['rows']} rows, {c.meta['encoder']} ({c.meta['source']}) "
                  f"features {c.shape} {c.features.dtype}")  # fmt: skip
        print(f"featurize {m}: {dt:.1f} s")
    return 0
