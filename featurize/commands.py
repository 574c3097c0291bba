"""``python -m pipeline featurize --modality M``: the DVC stage ``featurize@M``."""

from __future__ import annotations

from pathlib import Path

from pipeline.cli import add_profile_args
from pipeline.errors import UserError


def register(sub) -> None:
    from featurize.registry import modality_names

    p = sub.add_parser("featurize", help="encode rollout frames into per-modality feature caches")
    add_profile_args(p)
    p.add_argument("--modality", required=True, help=f"one of {list(modality_names())}, or all")
    p.add_argument("--rollouts", type=Path, default=Path("datasets/rollouts"))
    p.add_argument("--out", type=Path, default=Path("datasets/features"))
    p.add_argument("--device", default=None, help="default: featurize.device")
    p.add_argument("--workers", type=int, default=None, help="default: featurize.workers")
    p.set_defaults(func=cmd_featurize)


def cmd_featurize(args) -> int:
    import time

    from featurize import registry
    from featurize.cache import CacheError, open_cache
    from featurize.config import featurize_config
    from featurize.stage import run_featurize
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    fcfg = featurize_config(cfg)
    if args.modality == "all":
        fcfg.check()
        mods = in_dependency_order(fcfg)
    else:
        try:
            registry.module_of(args.modality)
        except registry.UnknownModalityError as e:
            raise UserError(f"{e} (or all)") from None
        mods = [args.modality]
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


def in_dependency_order(fcfg) -> list[str]:
    """``featurize.modalities``, each after the caches its stage reads (rgb before a region
    sensor that pools from the rgb cache)."""
    from featurize import registry

    done: list[str] = []

    def visit(m: str, path: tuple[str, ...]) -> None:
        if m in done:
            return
        if m in path:
            raise UserError(f"featurize: modalities read each other's caches: {[*path, m]}")
        for dep in registry.cache_inputs(m, fcfg):
            visit(dep, (*path, m))
        done.append(m)

    for m in fcfg.modalities:
        visit(m, ())
    return done
