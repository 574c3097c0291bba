"""Speech sub-commands: ``speech`` (the DVC stage), ``say`` and ``listen``."""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from pipeline.cli import add_profile_args
from pipeline.config import load_config
from pipeline.constants import ROOM_TYPES
from pipeline.provenance import provenance
from pipeline.speech.config import SpeechConfig, speech_config


def register(sub) -> None:
    p = sub.add_parser(
        "speech", help="build the spoken-command corpus and score recognition + extraction"
    )
    add_profile_args(p)
    p.add_argument("--corpus", type=Path, default=Path("datasets/speech"))
    p.add_argument(
        "--metrics",
        type=Path,
        default=Path("reports/speech/metrics.json"),
        help="headline figures per backend (DVC metrics); breakdown.json (by room type, voice, "
        "target, split), provenance.json and timing.json go beside it",
    )
    p.add_argument("--plot", type=Path, default=Path("reports/speech/confusion.png"))
    p.add_argument(
        "--results",
        type=Path,
        default=Path("reports/speech/results.jsonl"),
        help="every clip's transcript, prediction and latency",
    )
    p.add_argument("--reuse-corpus", action="store_true", help="score the existing corpus")
    p.set_defaults(func=cmd_speech)

    for name, helptext in (
        ("say", "synthesise TEXT with espeak-ng, recognise it and extract the target"),
        ("listen", "recognise a WAV file and extract the target"),
    ):
        p = sub.add_parser(name, help=helptext)
        add_profile_args(p)
        p.add_argument("text" if name == "say" else "file")
        p.add_argument("--room-type", choices=ROOM_TYPES, help="only this room type's targets")
        p.add_argument("--backend", help="recogniser (default: speech.backend)")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        if name == "say":
            p.add_argument("--voice", default="en-us", help="espeak-ng voice")
            p.add_argument("--save", type=Path, help="also keep the synthesised WAV here")
        p.set_defaults(func=cmd_say if name == "say" else cmd_listen)


def _config(args) -> SpeechConfig:
    return speech_config(load_config(args.profile, args.params))


def cmd_speech(args) -> int:
    from pipeline.outputs import output_lock

    # One writer per output: a second `speech` run on the same corpus or report is refused.
    with output_lock(args.corpus, "speech corpus"), output_lock(args.metrics, "speech metrics"):
        return _run_speech(args)


def _run_speech(args) -> int:
    from pipeline.outputs import write_text
    from pipeline.speech.corpus import build_corpus, read_manifest
    from pipeline.speech.evaluate import (
        breakdown,
        evaluate,
        evaluation_rows,
        headline,
        plot_confusion,
        write_json,
    )

    cfg_all = load_config(args.profile, args.params)
    cfg = speech_config(cfg_all)
    rows = read_manifest(args.corpus) if args.reuse_corpus else build_corpus(cfg, args.corpus)
    if not args.reuse_corpus:
        write_json(args.corpus / "provenance.json", provenance(cfg_all, stage="speech"))
    metrics, per_clip = evaluate(cfg, args.corpus, rows)
    primary = cfg.backends[0]
    # DVC's metrics: each backend's headline figures, numbers only. Beside them: the
    # breakdowns by room type, voice, target, split (a plain output), what made them (an
    # output) and the wall-clock latency (a measurement, not a result: another DVC metric).
    write_json(args.metrics, headline(metrics))
    write_json(args.metrics.with_name("breakdown.json"), breakdown(metrics))
    write_json(
        args.metrics.with_name("provenance.json"),
        {
            "backend": primary,
            "threads": cfg.threads,
            "eval_splits": list(cfg.eval_splits),
            **provenance(cfg_all, stage="speech", inputs={"corpus": str(args.corpus)}),
        },
    )
    write_json(
        args.metrics.with_name("timing.json"),
        {b: {"latency_s": m["latency_s"]} for b, m in metrics.items()},
    )
    # Latency is in timing.json: the per-clip file DVC hashes holds no times.
    write_text(
        args.results,
        "".join(
            json.dumps({k: v for k, v in r.__dict__.items() if k != "seconds"}) + "\n"
            for results in per_clip.values()
            for r in results
        ),
    )
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    n = len(evaluation_rows(cfg, rows))
    plot_confusion(
        per_clip[primary],
        args.plot,
        f"{primary}: {n} held-out clips",
        metrics[primary]["by"]["noise"],
    )
    for b, m in metrics.items():
        print(
            f"{b}: accuracy {m['target_accuracy']:.3f}, refused {m['refusal_rate']:.3f}, wrong "
            f"{m['wrong_rate']:.3f}, WER {m['wer']:.3f}, {m['latency_s']['mean']:.3f} s/command",
            file=sys.stderr,
        )
        for k, v in m["by"]["noise"].items():
            print(
                f"  {k}: accuracy {v['accuracy']:.3f}, refused {v['refusal_rate']:.3f}, "
                f"wrong {v['wrong_rate']:.3f} ({v['clips']} clips)",
                file=sys.stderr,
            )
    return 0


def _report(args, transcript: str, found, seconds: float, backend: str, load: float) -> None:
    if args.json:
        print(
            json.dumps(
                {
                    "transcript": transcript,
                    "target": found.target,
                    "confidence": found.confidence,
                    "seconds": round(seconds, 3),
                    "load_seconds": round(load, 3),
                    "backend": backend,
                    "room_type": args.room_type,
                    "phrase": found.phrase,
                    "method": found.method,
                }
            )
        )
    else:
        print(f"heard:   {transcript}")
        print(
            f"target:  {found.target} (confidence {found.confidence:.2f}, {found.method} "
            f"'{found.phrase}')"
        )
        print(f"seconds: {seconds:.2f} (plus {load:.2f} s loading models once)")


def _listen(args, path: Path) -> int:
    from pipeline.speech.asr import get_recognizer
    from pipeline.speech.audio import load_for_asr
    from pipeline.speech.extract import extract_target
    from pipeline.speech.understand import understand_audio

    cfg = _config(args)
    backend = args.backend or cfg.backend
    # The file is checked before any model is loaded: a bad file is refused at once.
    audio = load_for_asr(path, cfg.max_audio_seconds)
    # Loading the models, WordNet and the CMU dictionary happens once per process; `seconds`
    # is what each further command costs, `load_seconds` the one-off start.
    t0 = time.perf_counter()
    get_recognizer(cfg, backend)
    if cfg.keyword_model and backend == "whisper":
        from pipeline.speech.keywords import load_classifier

        load_classifier(cfg.keyword_model, cfg.threads)
    extract_target("go to the daily vision")
    t1 = time.perf_counter()
    transcript, found = understand_audio(audio, cfg, args.room_type, backend)
    _report(args, transcript, found, time.perf_counter() - t1, backend, t1 - t0)
    return 0


def cmd_listen(args) -> int:
    return _listen(args, Path(args.file))


def cmd_say(args) -> int:
    from pipeline.speech.audio import write_wav
    from pipeline.speech.synth import synthesize

    x, rate = synthesize(args.text, voice=args.voice)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.save) if args.save else Path(tmp) / "say.wav"
        write_wav(path, x, rate)
        if not args.json:
            print(f"said:    {args.text} ({args.voice}, {len(x) / rate:.2f} s of audio)")
        return _listen(args, path)
