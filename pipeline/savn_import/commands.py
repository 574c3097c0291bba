"""``python -m pipeline import-savn SRC``: SAVN's released offline data into this pipeline."""

from __future__ import annotations

import json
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
    from pipeline.savn_import.importer import run_import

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
