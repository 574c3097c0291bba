"""A second held-out development check: phrasings, voices, speeds and babble talkers that
neither the corpus's development split nor its test split uses, and commands with negations
and choices.

``bench speech`` tunes on development half B (:mod:`bench`); this check is measured beside it
and never tuned on, so it estimates how the choices carry over to speech unlike anything the
project has seen. Its figures are not the test split's: the test split is never touched here.
"""

from __future__ import annotations

import numpy as np

from pipeline.constants import TARGETS
from pipeline.speech.config import SpeechConfig
from pipeline.speech.synth import synthesize
from pipeline.speech.vocabulary import (
    DEV_NON_TARGETS,
    DEV_TEMPLATES,
    TARGET_NAMES,
    TEST_TEMPLATES,
)

NON_TARGET = "none"
CHECK_SEED = 7310
CHECK_TEMPLATES: tuple[str, ...] = (
    "could you navigate me to the {}",
    "I'm looking for the {}",
    "bring me to the {}",
    "let's go to the {}",
    "where's the {}",
    "go over to the {} now",
    "I would like to go to the {}",
    "please head to the {}",
)
CHECK_VOICES: tuple[str, ...] = ("en-gb-x-gbcwmd", "en-us+f2", "en-gb+m4", "en-029+m3")
CHECK_SPEEDS: tuple[int, ...] = (145, 175)
CHECK_PITCHES: tuple[int, ...] = (42, 58)
# Negated and two-choice commands: (template, answer) with {0} the target and {1} another
# target of the room type; ``none`` is a refusal.
CHECK_COMPOSED: tuple[tuple[str, str], ...] = (
    ("go to the {0}, not the {1}", "target"),
    ("don't go to the {1}, go to the {0}", "target"),
    ("the {0} or the {1}", NON_TARGET),
)
# Things a room has that are not its targets, other than the development ones.
CHECK_NON_TARGETS: dict[str, tuple[str, ...]] = {
    "kitchen": ("dishwasher", "table"),
    "living_room": ("bookshelf", "curtain"),
    "bedroom": ("blanket", "nightstand"),
    "bathroom": ("toilet brush", "bath mat"),
}
CHECK_BABBLE_TEXT: tuple[str, ...] = (
    "the ferry leaves at noon if the wind drops",
    "her cousin bakes bread every saturday morning",
    "nobody remembered where the spare keys were kept",
    "the concert was louder than anyone expected",
    "we counted eleven swans on the lake",
)
CHECK_BABBLE_VOICES: tuple[str, ...] = ("en-gb-x-gbcwmd+f1", "en-us+m2", "en-gb-scotland+f4")

assert not set(CHECK_TEMPLATES) & (set(DEV_TEMPLATES) | set(TEST_TEMPLATES))
assert not any(set(v) & set(DEV_NON_TARGETS[k]) for k, v in CHECK_NON_TARGETS.items())


def check_commands(cfg: SpeechConfig, per_target: int) -> list[dict]:
    """(room type, target or ``none``, text, voice, speed, pitch, kind) of the check's commands:
    ``target`` (one name of a target), ``composed`` (negation or choice), ``non_target``."""
    rng = np.random.default_rng(CHECK_SEED)
    out = []

    def add(room_type: str, target: str, text: str, kind: str) -> None:
        out.append(
            {
                "room_type": room_type,
                "target": target,
                "text": text,
                "kind": kind,
                "voice": CHECK_VOICES[int(rng.integers(len(CHECK_VOICES)))],
                "speed": int(rng.choice(CHECK_SPEEDS)),
                "pitch": int(rng.choice(CHECK_PITCHES)),
            }
        )

    for room_type in cfg.room_types:
        targets = TARGETS[room_type]
        for i, target in enumerate(targets):
            names = TARGET_NAMES[target]
            for k in range(per_target):
                template = CHECK_TEMPLATES[int(rng.integers(len(CHECK_TEMPLATES)))]
                add(room_type, target, template.format(names[(i + k) % len(names)]), "target")
        for j, (template, answer) in enumerate(CHECK_COMPOSED):
            target = targets[j % len(targets)]
            other = targets[(j + 1) % len(targets)]
            text = template.format(TARGET_NAMES[target][0], TARGET_NAMES[other][0])
            add(room_type, target if answer == "target" else NON_TARGET, text, "composed")
        for name in CHECK_NON_TARGETS[room_type]:
            template = CHECK_TEMPLATES[int(rng.integers(len(CHECK_TEMPLATES)))]
            add(room_type, NON_TARGET, template.format(name), "non_target")
    return out


def check_talkers() -> list[np.ndarray]:
    """The check's babble talkers at espeak-ng's rate."""
    voices = CHECK_BABBLE_VOICES
    return [
        synthesize(text, voices[i % len(voices)], 155 + 10 * (i % 3), 45 + 4 * i)[0]
        for i, text in enumerate(CHECK_BABBLE_TEXT)
    ]
