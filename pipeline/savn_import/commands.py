"""``python -m pipeline import-savn SRC``: SAVN's released offline data into this pipeline.

The whole import, release -> scene store, rollout datasets, rgb caches, episodes, GloVe table:
everything is read and checked first, so bad input stops it before anything is written; then
each output is written in the format its own stage writes (``scenes``:
``pipeline.savn_import.importer``; ``rollouts``: ``pipeline.savn_import.rollouts``;
``featurize@rgb``: ``pipeline.savn_import.features``), so the later stages read it unchanged.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pipeline.cli import add_profile_args


def register(sub) -> None:
    p = sub.add_parser(
        "import-savn",
        help="import SAVN's AI2-THOR offline data (scenes, frames, rgb features, episodes)",
    )
    add_profile_args(p)
    p.add_argument(
        "src",
        type=Path,
        help="SAVN's checkout or data/ folder (thor_offline_data[_with_images], thor_glove, test_val_split)",
    )
    p.add_argument(
        "--out", type=Path, default=Path("datasets"), help="root of scenes/, rollouts/, features/"
    )
    p.add_argument(
        "--episodes",
        type=Path,
        default=None,
        help="folder of SAVN's {room_type}_{val,test}.pkl (default: SRC/test_val_split if there)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing rollout datasets")
    p.add_argument(
        "--any-object-type",
        action="store_true",
        help="skip objects of a type outside AI2-THOR's list instead of refusing the scene",
    )
    p.add_argument("--json", action="store_true", help="print the import report as JSON")
    p.set_defaults(func=cmd_import_savn)


def cmd_import_savn(args) -> int:
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    report = run_import(
        args.src, cfg, args.out, args.episodes, args.overwrite, args.any_object_type
    )
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{len(report['scenes'])} scenes from {report['source']} -> {args.out / 'scenes'}")
    for split, r in report["rollouts"].items():
        print(
            f"  rollouts/{split}: {r['frames']} frames with images in {r['episodes']} of {len(r['scenes'])} scenes"
        )
    for split, r in report["rgb_caches"].items():
        print(f"  features/{split}/rgb: {r['rows']} feature maps (savn_resnet18)")
    for r in report["episodes"].values():
        print(f"  {r['path']}: {r['episodes']} SAVN episodes ({r['hard']} with L >= 5)")
    print(
        f"  GloVe 300-d: {', '.join(report['glove']['classes']) if report['glove'] else 'not in the release'}"
    )
    if not report["featurize_rgb_matches"]:
        print(
            "  note: featurize.rgb is not {source: model, encoder: savn_resnet18, weights: "
            "savn_release}; training refuses these rgb caches until it is"
        )
    return 0


def run_import(
    src: Path,
    cfg,
    out: Path = Path("datasets"),
    episodes_dir: Path | None = None,
    overwrite: bool = False,
    any_type: bool = False,
) -> dict:
    """The whole import (see the module docstring): ``OUT/scenes``, ``OUT/rollouts``,
    ``OUT/features/SPLIT/rgb``. Returns the report (also in ``OUT/scenes/savn_import.json``)."""
    from pipeline.savn_import.features import write_rgb_caches
    from pipeline.savn_import.importer import read_release, write_json, write_scene_store
    from pipeline.savn_import.layout import IMPORT_REPORT
    from pipeline.savn_import.rollouts import write_rollouts

    release = read_release(src, cfg, episodes_dir, any_type)
    out = Path(out)
    store = out / "scenes"
    print(f"read {len(release.scenes)} scenes from {release.offline_dir}", file=sys.stderr)
    report = write_scene_store(release, cfg, store)
    report["rollouts"] = write_rollouts(release, cfg, store, out / "rollouts", overwrite)
    report["rgb_caches"] = write_rgb_caches(release, cfg, out / "rollouts", out / "features")
    write_json(store / IMPORT_REPORT, report)
    return report
