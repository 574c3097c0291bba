"""``speech-keywords``: train the keyword classifier the speech path decides with (a DVC stage)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pipeline.cli import add_profile_args
from pipeline.config import load_config

DEFAULT_MODEL = Path("datasets/speech_keywords/model.pt")


def register(sub) -> None:
    p = sub.add_parser(
        "speech-keywords",
        help="synthesise training commands and train the keyword classifier "
        "(speech.keyword_* in params.yaml)",
    )
    add_profile_args(p)
    p.add_argument("--out", type=Path, default=DEFAULT_MODEL)
    p.add_argument(
        "--metrics",
        type=Path,
        default=Path("reports/speech/keywords.json"),
        help="validation accuracy on held-back training commands",
    )
    p.add_argument("--workers", type=int, default=2, help="processes that synthesise and encode")
    p.set_defaults(func=cmd_speech_keywords)


def cmd_speech_keywords(args) -> int:
    from pipeline.outputs import output_lock, write_text
    from pipeline.speech.config import speech_config
    from pipeline.speech.keywords import KeywordTraining, train_classifier

    if args.workers < 1:
        raise SystemExit("speech-keywords: --workers must be >= 1")
    cfg = speech_config(load_config(args.profile, args.params))
    with output_lock(args.out, "keyword classifier"):
        figures = train_classifier(cfg, KeywordTraining.of(cfg), args.out, args.workers)
    write_text(args.metrics, json.dumps(figures, indent=1, sort_keys=True) + "\n")
    print(
        f"keyword classifier: {figures['validation_accuracy']:.3f} right on "
        f"{figures['validation_clips']} held-back training commands -> {args.out}",
        file=sys.stderr,
    )
    return 0
