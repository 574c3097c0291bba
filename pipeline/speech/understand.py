"""Audio -> (transcript, target): recognition, then the command's words, then the audio again.

1. The recogniser transcribes the command (Whisper: the encoder runs once, its output is kept).
2. :func:`extract.read_command` reads the names in the transcript with their negation and
   choice cues: "don't go to the fridge, go to the toaster" is the Toaster; "the toaster or the
   fridge" is refused as ambiguous; a name the room type lacks is refused, naming its targets.
3. With Whisper and ``speech.rescore``, the room type's names are scored on the same encoded
   audio (:mod:`rescore`), and a second recogniser (``speech.second_opinion``, pocketsphinx
   with its command grammar: independent errors) hears the command too. A name read in the
   transcript is kept only when the audio agrees (it is the best class; when the second
   opinion names the same target, the scoring is skipped). A transcript naming nothing gets
   the best class when both recognisers agree on it, or when it wins clearly and the second
   opinion does not object; else a refusal. Commands with negations are not rescored: one name
   in one place cannot stand for them.
4. With ``speech.keyword_model`` (Whisper only), a classifier trained on synthesised commands
   (:mod:`keywords`) reads the target class off the encoder for every command that names at
   most one target and negates none. Where it agrees with the transcript's name, that name is
   taken without step 3's scoring; where it reaches ``speech.keyword_threshold``, its class is
   taken, or the command refused when its class is ``none`` or a target the room type lacks;
   below the threshold, steps 2-3 decide as they would without it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pipeline.speech.asr import get_recognizer
from pipeline.speech.audio import denoise
from pipeline.speech.config import SpeechConfig
from pipeline.speech.errors import NoSpeechError, NoTargetError
from pipeline.speech.extract import (
    Extraction,
    candidate_targets,
    extract_target,
    has_negation,
    mentions,
    read_command,
)
from pipeline.speech.rescore import choose, score_classes
from pipeline.speech.vocabulary import TARGET_NAMES


def understand_audio(
    audio: np.ndarray, cfg: SpeechConfig, room_type: str | None, backend: str | None = None
) -> tuple[str, Extraction]:
    """16 kHz mono audio -> (transcript, Extraction); raises SpeechError subclasses."""
    if cfg.denoise:
        audio = denoise(audio)
    rec = get_recognizer(cfg, backend)
    scorable = cfg.rescore and hasattr(rec, "sentence_logprobs")
    encoded = rec.encode(audio) if scorable else None
    text = rec.decode(encoded) if scorable else rec.transcribe(audio)
    if not text.strip():
        raise NoSpeechError("the recogniser heard no words")
    try:
        if cfg.keyword_model and rec.name == "whisper":
            from pipeline.speech.keywords import load_classifier

            heard = load_classifier(cfg.keyword_model, cfg.threads).posteriors(audio)
            return text, decide_with_keywords(
                heard,
                text,
                room_type,
                cfg.keyword_threshold,
                lambda: _decide(rec, encoded, text, cfg, room_type, audio),
            )
        return text, _decide(rec, encoded, text, cfg, room_type, audio)
    except NoTargetError as e:
        e.transcript = text  # for the word error rate of refused clips
        raise


def _decide(
    rec, encoded, text: str, cfg: SpeechConfig, room_type: str | None, audio: np.ndarray
) -> Extraction:
    named = read_command(text, room_type)
    if named is not None and (encoded is None or len(mentions(text)) > 1):
        return named
    if named is None and has_negation(text):
        raise NoTargetError(f"no known target in '{text}' (a negation, and no target named)")
    if encoded is None:
        return extract_target(text, room_type, cfg.min_confidence)
    second = _second_opinion(audio, cfg, room_type)
    if named is not None and second == named.target:
        # Two recognisers with independent errors name the same target: scoring the names
        # (a third of a command's time) changed no development answer when they agreed.
        return named
    phrase = named.phrase if named else _fuzzy_phrase(text, room_type, cfg.min_confidence)
    scores = score_classes(rec, encoded, text, room_type, phrase)
    best = scores.ranked()[0][0]
    where = f" of room type {room_type}" if room_type else ""
    targets = ", ".join(candidate_targets(room_type))
    if named is not None and best != named.target:
        raise NoTargetError(
            f"no sure target{where} in '{text}': the transcript names {named.target}, the audio "
            f"fits {best} better; say one of {targets} again"
        )
    if named is None and second == best:  # two recognisers agree: the margins are not needed
        return Extraction(best, 0.8, scores.names[best], "scored")
    found = named if named is not None else choose(scores, room_type)
    # The veto is for the audio's best class alone: where the transcript names the class and
    # the audio agrees, pocketsphinx's grammar (cut from development phrasings) mishears
    # unfamiliar phrasings more often than the two agree on a wrong target (development half
    # B: 0.72 -> 0.76 of targets right, wrong targets 0 -> 1 of 210).
    if named is None and second is not None and second != found.target:
        raise NoTargetError(
            f"no sure target{where} in '{text}': the audio fits {found.target} best, "
            f"{cfg.second_opinion} heard {second}; say one of {targets} again"
        )
    return found


def decide_with_keywords(
    heard: dict[str, float],
    text: str,
    room_type: str | None,
    threshold: float,
    without: Callable[[], Extraction],
) -> Extraction:
    """The target from the classifier's class probabilities ``heard`` and the transcript;
    ``without()`` decides (or raises) where the classifier does not."""
    from pipeline.speech.keywords import NONE

    found = mentions(text)
    if len(found) > 1 or (found and has_negation(text)):
        return without()  # negations and choices are read in the words
    try:
        named = read_command(text, room_type)
    except NoTargetError:  # e.g. a name of another room type: perhaps misheard
        named = None
    best = max(heard, key=heard.get)
    sure = heard[best] >= threshold
    allowed = candidate_targets(room_type)
    if named is not None and best == named.target:
        return named
    if sure and best in allowed:
        return Extraction(best, round(heard[best], 3), TARGET_NAMES[best][0], "keywords")
    if sure and named is None:
        where = f" of room type {room_type}" if room_type else ""
        what = "no target" if best == NONE else f"{best}, which is not among them"
        raise NoTargetError(
            f"no known target{where} in '{text}': the audio names {what}; its targets: "
            f"{', '.join(allowed)}"
        )
    return without()


def _second_opinion(audio: np.ndarray, cfg: SpeechConfig, room_type: str | None) -> str | None:
    """The target the second recogniser's transcript names, if any."""
    if not cfg.second_opinion:
        return None
    text = get_recognizer(cfg, cfg.second_opinion).transcribe(audio)
    try:
        found = read_command(text, room_type)
    except NoTargetError:  # a name of another room type, or several: no opinion
        return None
    return found.target if found else None


def _fuzzy_phrase(text: str, room_type: str | None, min_confidence: float) -> str | None:
    """The words a WordNet or sound-alike match found (the span to rescore), if any."""
    try:
        return extract_target(text, room_type, min_confidence).phrase
    except NoTargetError:
        return None
