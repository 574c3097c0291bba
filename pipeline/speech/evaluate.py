"""Recognition + extraction over the corpus: the ``speech`` stage's metrics and confusion plot."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.constants import TARGET_CLASSES
from pipeline.outputs import replace, temporary_path, write_text
from pipeline.speech.asr import get_recognizer
from pipeline.speech.audio import load_for_asr
from pipeline.speech.config import SpeechConfig
from pipeline.speech.corpus import ClipRow
from pipeline.speech.errors import NoSpeechError, SpeechError
from pipeline.speech.extract import edit_distance, normalise
from pipeline.speech.synth import synthesize
from pipeline.speech.understand import understand_audio

NO_TARGET = "none"


@dataclass(frozen=True)
class Result:
    """One clip through one recogniser."""

    clip: str
    backend: str
    target: str
    predicted: str
    """Target class, or ``none`` when recognition or extraction refused."""
    confidence: float
    transcript: str
    hypothesis: str
    seconds: float
    """Audio check + recognition + extraction (model already loaded)."""
    error: str


def recognise(path: Path | str, cfg: SpeechConfig, backend: str | None = None) -> str:
    """WAV file -> transcript; raises SpeechError subclasses on bad or silent audio."""
    text = get_recognizer(cfg, backend).transcribe(load_for_asr(path, cfg.max_audio_seconds))
    if not text.strip():
        raise NoSpeechError("the recogniser heard no words")
    return text


def understand(
    path: Path | str, cfg: SpeechConfig, room_type: str | None, backend: str | None = None
):
    """WAV file -> (transcript, Extraction); raises SpeechError subclasses on bad input
    (see :mod:`pipeline.speech.understand`)."""
    return understand_audio(load_for_asr(path, cfg.max_audio_seconds), cfg, room_type, backend)


def warm_up(cfg: SpeechConfig, backend: str, scratch: Path) -> None:
    """Load the model, WordNet and the CMU dictionary, so latency is per command only."""
    from pipeline.speech.audio import write_wav

    x, rate = synthesize("go to the daily vision")
    path = scratch / "warmup.wav"
    write_wav(path, x, rate)
    with contextlib.suppress(SpeechError):  # loading is the point, not the answer
        understand(path, cfg, None, backend)
    path.unlink()


def run_clips(
    cfg: SpeechConfig, corpus_dir: Path, rows: list[ClipRow], backend: str
) -> list[Result]:
    warm_up(cfg, backend, corpus_dir)
    out = []
    for row in tqdm(rows, desc=f"speech {backend}", file=sys.stderr, unit="clip"):
        t0 = time.perf_counter()
        hyp, predicted, conf, error = "", NO_TARGET, 0.0, ""
        try:
            hyp, found = understand(corpus_dir / row.path, cfg, row.room_type, backend)
            predicted, conf = found.target, found.confidence
        except ValueError as e:  # SpeechError and friends: a refusal, scored as wrong
            error = str(e)
            hyp = getattr(e, "transcript", hyp)
        seconds = time.perf_counter() - t0
        out.append(
            Result(
                row.id, backend, row.target, predicted, conf, row.transcript, hyp, seconds, error
            )
        )
    return out


def word_errors(reference: str, hypothesis: str) -> tuple[float, int]:
    ref, hyp = normalise(reference).split(), normalise(hypothesis).split()
    return edit_distance(ref, hyp), len(ref)


def rates(results: list[Result]) -> dict:
    """Accuracy, refusal rate and wrong-target rate (they sum to one) of some results."""
    n = len(results)
    right = sum(r.predicted == r.target for r in results)
    refused = sum(r.predicted == NO_TARGET for r in results)
    return {
        "clips": n,
        "accuracy": right / n if n else 0.0,
        "refusal_rate": refused / n if n else 0.0,
        "wrong_rate": (n - right - refused) / n if n else 0.0,
    }


def summarise(rows: list[ClipRow], results: list[Result]) -> dict:
    """WER; accuracy, refusal and wrong-target rates overall and by room type, voice, noise
    condition (``clean``, ``white_snr10``, ..., ``reverb``), split and target; latency."""
    by_id = {r.id: r for r in rows}
    groups: dict[str, dict[str, list[Result]]] = defaultdict(lambda: defaultdict(list))
    errors = words = 0.0
    for res in results:
        row = by_id[res.clip]
        for key, value in (
            ("room_type", row.room_type),
            ("voice", row.voice),
            ("noise", row.noise),
            ("split", row.split),
            ("target", row.target),
        ):
            groups[key][value].append(res)
        e, n = word_errors(row.transcript, res.hypothesis)
        errors, words = errors + e, words + n
    seconds = np.array([r.seconds for r in results]) if results else np.zeros(1)
    overall = rates(results)
    return {
        "clips": len(results),
        "target_accuracy": overall["accuracy"],
        "refusal_rate": overall["refusal_rate"],
        "wrong_rate": overall["wrong_rate"],
        "wer": errors / words if words else 0.0,
        "refused": sum(r.predicted == NO_TARGET for r in results),
        "latency_s": {
            "mean": float(seconds.mean()),
            "p50": float(np.percentile(seconds, 50)),
            "p95": float(np.percentile(seconds, 95)),
            "max": float(seconds.max()),
        },
        "by": {key: {k: rates(v) for k, v in sorted(g.items())} for key, g in groups.items()},
    }


HEADLINE = ("clips", "target_accuracy", "refusal_rate", "wrong_rate")
NOISE_RATES = ("accuracy", "refusal_rate", "wrong_rate")


def headline(metrics: dict[str, dict]) -> dict[str, dict]:
    """DVC's metrics file, numbers only, a few per backend: clips, target accuracy, refusal and
    wrong-target rates overall and per noise condition (``metrics``: backend -> summary)."""
    return {
        b: {
            **{k: m[k] for k in HEADLINE},
            "noise": {c: {k: r[k] for k in NOISE_RATES} for c, r in m["by"]["noise"].items()},
        }
        for b, m in metrics.items()
    }


def breakdown(metrics: dict[str, dict]) -> dict[str, dict]:
    """The rest of each backend's summary, for the breakdown file: WER, refusals counted, and
    the rates with their clips by room type, voice, noise condition, split and target."""
    return {
        b: {"wer": m["wer"], "refused": m["refused"], "by": m["by"]} for b, m in metrics.items()
    }


def confusion(results: list[Result]) -> tuple[list[str], list[str], np.ndarray]:
    true = [t for t in TARGET_CLASSES if any(r.target == t for r in results)]
    pred = true + [
        t for t in TARGET_CLASSES if t not in true and any(r.predicted == t for r in results)
    ]
    pred = pred + [NO_TARGET]
    m = np.zeros((len(true), len(pred)), int)
    for r in results:
        m[true.index(r.target), pred.index(r.predicted)] += 1
    return true, pred, m


def plot_confusion(
    results: list[Result], path: Path, title: str, by_condition: dict | None = None
) -> None:
    """Confusion matrix (refusals in the ``none`` column) and, with ``by_condition`` (noise
    condition -> :func:`rates`), stacked bars of accuracy, refusals and wrong targets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    true, pred, m = confusion(results)
    width = 1.0 + 0.45 * len(pred)
    height = 1.0 + 0.4 * len(true)
    panels = 2 if by_condition else 1
    fig, axes = plt.subplots(
        1, panels, figsize=(width + (4.5 if by_condition else 0), max(height, 3.5)), squeeze=False
    )
    ax = axes[0, 0]
    ax.imshow(m / np.maximum(m.sum(1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
    for i, j in zip(*np.nonzero(m), strict=True):
        ax.text(j, i, str(m[i, j]), ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(pred)), pred, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(true)), true, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("spoken")
    ax.set_title(title, fontsize=9)
    if by_condition:
        bx = axes[0, 1]
        names = list(by_condition)
        y = np.arange(len(names))
        left = np.zeros(len(names))
        for key, colour, label in (
            ("accuracy", "tab:green", "right"),
            ("refusal_rate", "tab:grey", "refused"),
            ("wrong_rate", "tab:red", "wrong target"),
        ):
            values = np.array([by_condition[n][key] for n in names])
            bx.barh(y, values, left=left, color=colour, label=label)
            left += values
        for i, n in enumerate(names):
            bx.text(0.01, i, f"{100 * by_condition[n]['accuracy']:.0f}%", va="center", fontsize=7)
        bx.set_yticks(y, [f"{n} ({by_condition[n]['clips']})" for n in names], fontsize=8)
        bx.set_xlim(0, 1)
        bx.invert_yaxis()
        bx.set_title("per noise condition (clips)", fontsize=9)
        bx.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    tmp = temporary_path(path, ".png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    replace(tmp, path)


def evaluation_rows(cfg: SpeechConfig, rows: list[ClipRow]) -> list[ClipRow]:
    chosen = [r for r in rows if r.split in cfg.eval_splits]
    if cfg.max_eval_per_split and len(chosen) > cfg.max_eval_per_split:
        keep = np.linspace(0, len(chosen) - 1, cfg.max_eval_per_split).round().astype(int)
        chosen = [chosen[i] for i in sorted(set(keep))]
    return chosen


def evaluate(cfg: SpeechConfig, corpus_dir: Path, rows: list[ClipRow]) -> tuple[dict, dict]:
    """Metrics per backend, and the results of every clip (for the results file)."""
    chosen = evaluation_rows(cfg, rows)
    metrics, per_clip = {}, {}
    for backend in cfg.backends:
        results = run_clips(cfg, Path(corpus_dir), chosen, backend)
        metrics[backend] = summarise(chosen, results)
        per_clip[backend] = results
    return metrics, per_clip


def write_json(path: Path, obj) -> None:
    write_text(path, json.dumps(obj, indent=2, default=lambda o: asdict(o)) + "\n")
