"""Second look when a transcript names no target: rescore the room type's names with Whisper.

Whisper tiny.en often mishears a short name on synthetic speech ("book" -> "work") while the
words around it come out right. When extraction refuses, the transcript is split into the
command words before and after the misheard span; every name of the room type's targets is put
in the span's place and Whisper's forced-alignment token probabilities score the sentence on
the same audio. A name is taken only when its class beats every other class by
``RESCORE_MARGIN`` (mean log probability per name token), else the refusal stands.
"""

from __future__ import annotations

import numpy as np

from pipeline.speech.errors import NoTargetError
from pipeline.speech.extract import Extraction, candidate_targets, normalise
from pipeline.speech.vocabulary import COMMAND_WORDS, TARGET_NAMES

# Nats per name token by which the best class must beat the runner-up. Tuned on the dev split
# only (at 2.5 every rescued dev clip was right); lower rescues more and guesses more.
RESCORE_MARGIN = 2.5
DETERMINERS = frozenset(["the", "a", "an"])


def split_command(text: str) -> tuple[str, str, str]:
    """(leading command words, the span between, trailing punctuation and command words)."""
    words = text.split()
    norm = [normalise(w) for w in words]
    i = 0
    while i < len(words) and (not norm[i] or norm[i] in COMMAND_WORDS):
        i += 1
    j = len(words)
    while j > i and (not norm[j - 1] or norm[j - 1] in COMMAND_WORDS):
        j -= 1
    span, tail = words[i:j], ""
    if span:
        last = span[-1]
        stripped = last.rstrip(".,!?")
        tail = last[len(stripped) :]
        span = span[:-1] + ([stripped] if stripped else [])
    after = " ".join(words[j:])
    suffix = tail + (" " + after if after else "")
    prefix = " ".join(words[:i])
    if not span and i == len(words):  # "Go to the." -> the name goes before the full stop
        stripped = prefix.rstrip(".,!?")
        prefix, suffix = stripped, prefix[len(stripped) :]
    return prefix, " ".join(span), suffix


def candidate_sentences(text: str, room_type: str | None) -> list[tuple[str, str, str]]:
    """(target, name, sentence) for every name of the allowed targets in the span's place."""
    prefix, _, suffix = split_command(text)
    prefixes = [prefix]
    last = normalise(prefix).split()[-1:]
    if not last or last[0] not in DETERMINERS:
        prefixes.append(f"{prefix} the".strip())  # "show me tabook" -> "show me the book"
    out = []
    for p in prefixes:
        for target in candidate_targets(room_type):
            for name in TARGET_NAMES[target]:
                out.append((target, name, f"{p} {name}{suffix}".strip()))
    return out


def choose(scores: dict[str, float], text: str, margin: float = RESCORE_MARGIN) -> Extraction:
    """The best-scoring class when it beats the runner-up by ``margin``; else a refusal."""
    ranked = sorted(scores.items(), key=lambda kv: -kv[1])
    if not ranked:
        raise NoTargetError(f"no known target in '{text}' (no candidates to rescore)")
    gap = ranked[0][1] - ranked[1][1] if len(ranked) > 1 else float("inf")
    if gap < margin:
        raise NoTargetError(
            f"no known target in '{text}'; rescoring: {ranked[0][0]} only {gap:.2f} nats/token "
            f"ahead of {ranked[1][0]} (needs {margin})"
        )
    conf = float(min(0.9, 1.0 - np.exp(-gap)))
    return Extraction(ranked[0][0], round(conf, 3), text, "rescore")


def rescore_target(recognizer, audio: np.ndarray, text: str, room_type: str | None) -> Extraction:
    """Rescore the names with ``recognizer.sentence_scores``; raises NoTargetError."""
    if not hasattr(recognizer, "sentence_scores"):
        raise NoTargetError(f"no known target in '{text}' ({recognizer.name} cannot rescore)")
    cands = candidate_sentences(text, room_type)
    per_token = recognizer.sentence_scores(audio, [(s, name) for _, name, s in cands])
    best: dict[str, float] = {}
    for (target, _, _), s in zip(cands, per_token, strict=True):
        best[target] = max(best.get(target, -np.inf), s)
    return choose(best, text)
