"""Closed-set scoring: the room type's target names scored on the audio with Whisper's decoder.

Open transcription of a short command in noise often mishears the name ("book" -> "work") while
the words around it come out right, and a closed set of at most eight classes is a far easier
problem than open transcription. For every command the transcript is split around the span that
names (or should name) the target; each name of the room type's targets is put in the span's
place and Whisper's forced alignment scores the sentence on the same encoded audio. The
transcript itself is scored too: it stands for "something else was said" (``toilet`` in a
bathroom), so a target is taken only when it beats both every other class and what was heard.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.speech.errors import NoTargetError
from pipeline.speech.extract import Extraction, candidate_targets, normalise
from pipeline.speech.vocabulary import COMMAND_WORDS, TARGET_NAMES

# Nats per name token by which the best class must beat the runner-up, and nats of sentence log
# probability by which it may trail the transcript as heard. Chosen on the development set only
# (``python -m pipeline bench speech``).
CLASS_MARGIN = 2.5
HEARD_MARGIN = 10.0
DETERMINERS = frozenset(["the", "a", "an"])


def split_command(text: str, phrase: str | None = None) -> tuple[str, str, str]:
    """(words before, the span naming the target, punctuation and words after).

    The span is ``phrase`` where the transcript holds it, else the last run of words that are
    not command words ("please find the bok for me" -> "bok").
    """
    words = text.split()
    norm = [normalise(w) for w in words]
    i = j = None
    if phrase:
        target = phrase.split()
        for k in range(len(words) - len(target), -1, -1):
            if [w for w in norm[k : k + len(target)]] == target:
                i, j = k, k + len(target)
                break
    if i is None:
        j = len(words)
        while j > 0 and (not norm[j - 1] or norm[j - 1] in COMMAND_WORDS):
            j -= 1
        if j == 0:  # command words only: the name goes at the end
            j = len(words)
        i = j
        while i > 0 and norm[i - 1] and norm[i - 1] not in COMMAND_WORDS:
            i -= 1
    span, tail = words[i:j], ""
    if span:
        last = span[-1]
        stripped = last.rstrip(".,!?")
        tail = last[len(stripped) :]
        span = span[:-1] + ([stripped] if stripped else [])
    after = " ".join(words[j:])
    suffix = tail + (" " + after if after else "")
    prefix = " ".join(words[:i])
    if not span:  # "Go to the." -> the name goes before the full stop
        stripped = prefix.rstrip(".,!?")
        prefix, suffix = stripped, prefix[len(stripped) :] + suffix
    return prefix, " ".join(span), suffix


def candidate_sentences(
    text: str, room_type: str | None, phrase: str | None = None
) -> list[tuple[str, str, str]]:
    """(target, name, sentence) for every name of the allowed targets in the span's place."""
    prefix, _, suffix = split_command(text, phrase)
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


@dataclass(frozen=True)
class ClassScores:
    """Log probabilities of one command's closed-set hypotheses."""

    text: str
    span: str
    """The words of the transcript the names replaced."""
    classes: dict[str, float]
    """Best sentence log probability per token of the name, per target class (a name of four
    tokens is not four times less likely than one of one)."""
    totals: dict[str, float]
    """Total log probability of the sentence that gave each class its score."""
    names: dict[str, str]
    """The name that gave each class its score."""
    heard: float
    """Total log probability of the transcript as heard."""

    def ranked(self) -> list[tuple[str, float]]:
        return sorted(self.classes.items(), key=lambda kv: -kv[1])


def score_classes(
    recognizer, encoded, text: str, room_type: str | None, phrase: str | None = None
) -> ClassScores:
    cands = candidate_sentences(text, room_type, phrase)
    totals = recognizer.sentence_logprobs(encoded, [text] + [s for _, _, s in cands])
    classes: dict[str, float] = {}
    best_totals: dict[str, float] = {}
    names: dict[str, str] = {}
    for (target, name, _), total in zip(cands, totals[1:], strict=True):
        per_token = total / max(1, recognizer.token_count(name))
        if per_token > classes.get(target, -np.inf):
            classes[target], best_totals[target], names[target] = per_token, total, name
    span = split_command(text, phrase)[1]
    return ClassScores(text, span, classes, best_totals, names, totals[0])


def choose(
    scores: ClassScores,
    room_type: str | None,
    class_margin: float = CLASS_MARGIN,
    heard_margin: float = HEARD_MARGIN,
) -> Extraction:
    """The best class when it beats the runner-up by ``class_margin`` (nats per name token) and
    its sentence trails the transcript by at most ``heard_margin`` (nats); else a refusal
    saying which test failed."""
    ranked = scores.ranked()
    if not ranked:
        raise NoTargetError(f"no known target in '{scores.text}' (no candidates to score)")
    best, top = ranked[0]
    gap = top - ranked[1][1] if len(ranked) > 1 else float("inf")
    targets = ", ".join(candidate_targets(room_type))
    where = f" of room type {room_type}" if room_type else ""
    if scores.heard - scores.totals[best] > heard_margin:
        raise NoTargetError(
            f"no known target{where} in '{scores.text}': '{scores.span}' is none of its "
            f"targets ({targets})"
        )
    if gap < class_margin:
        raise NoTargetError(
            f"no known target{where} in '{scores.text}': {best} only {gap:.1f} nats ahead of "
            f"{ranked[1][0]} on the audio (needs {class_margin}); say one of {targets}"
        )
    conf = float(min(0.9, 1.0 - np.exp(-gap / 2)))
    return Extraction(best, round(conf, 3), scores.names[best], "scored")


def rescore_target(
    recognizer, audio: np.ndarray, text: str, room_type: str | None, phrase: str | None = None
) -> Extraction:
    """Score the names on ``audio`` with ``recognizer`` and choose; raises NoTargetError."""
    if not hasattr(recognizer, "sentence_logprobs"):
        raise NoTargetError(f"no known target in '{text}' ({recognizer.name} cannot rescore)")
    encoded = recognizer.encode(audio)
    return choose(score_classes(recognizer, encoded, text, room_type, phrase), room_type)
