"""Target extraction with NLTK: a transcript -> one target class and a confidence.

The paper (Sec. III-B, auditory encoder) extracts the target noun from the recognised text
with NLTK. Here, in order of trust:

1. **names**: tokens (multi-word names such as "alarm clock" kept whole by ``MWETokenizer``),
   lemmatised with WordNet, looked up in the synonym table of :mod:`vocabulary`;
2. **WordNet**: a noun that shares a synset with a target's name, or is its direct hypernym or
   hyponym (e.g. "refrigerator" senses, "wastebin");
3. **sound-alike**: spans of one to three words whose phones (CMU dictionary shipped with
   pocketsphinx) or letters are close to a name, for recognition errors such as "daily vision"
   for "television".

Without a room type every target class is a candidate; with one, only that room type's targets
(SAVN's protocol: the agent is told what to look for in the room it is in). Nothing matching
well enough raises :class:`NoTargetError` naming the allowed targets, never a guess; a word
that is only part of a multi-word name ("toilet" of "toilet paper") names something else.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from functools import cache

from pipeline.constants import ROOM_TYPES, TARGET_CLASSES, TARGETS
from pipeline.speech.errors import AmbiguousCommandError, NoTargetError
from pipeline.speech.vocabulary import COMMAND_WORDS, TARGET_NAMES, all_names

# Confidence of each kind of match; the sound-alike confidence is the similarity itself, capped
# so that a homophone ("sync" for "sink") never claims the certainty of a name in the table.
EXACT_CONFIDENCE = 1.0
SOUND_CONFIDENCE_CAP = 0.95
WORDNET_SYNONYM_CONFIDENCE = 0.95
WORDNET_RELATED_CONFIDENCE = 0.8
# A WordNet name sense counts only among the first few senses: "box" has 10 noun senses, and
# its 8th (a theatre box) is no cardboard box.
WORDNET_SENSES = 2
MAX_SPAN_WORDS = 3

VOWELS = frozenset(
    ["AA", "AE", "AH", "AO", "AW", "AY", "EH", "ER", "EY", "IH", "IY", "OW", "OY", "UH", "UW"]
)
CONSONANT_CLASSES = (
    frozenset(["P", "B", "T", "D", "K", "G"]),
    frozenset(["F", "V", "TH", "DH", "S", "Z", "SH", "ZH", "HH"]),
    frozenset(["CH", "JH"]),
    frozenset(["M", "N", "NG"]),
    frozenset(["L", "R", "W", "Y"]),
)


@dataclass(frozen=True)
class Extraction:
    """What the extractor found."""

    target: str
    """Target class (one of ``pipeline.constants.TARGET_CLASSES``)."""
    confidence: float
    """1.0 for a name in the table, lower for WordNet and sound-alike matches."""
    phrase: str
    """The words of the text that named it."""
    method: str
    """``name``, ``wordnet`` or ``sound``."""

    def to_dict(self) -> dict:
        return asdict(self)


def normalise(text: str) -> str:
    """Lower case, "T.V." -> "tv", punctuation other than apostrophes dropped."""
    t = text.lower()
    t = re.sub(r"\b((?:[a-z]\.){2,})", lambda m: m.group(1).replace(".", ""), t)
    t = re.sub(r"[^a-z0-9' ]+", " ", t)
    return re.sub(r"\s+", " ", t).strip()


@cache
def _tokenizers():
    from nltk.stem import WordNetLemmatizer
    from nltk.tokenize import MWETokenizer, TreebankWordTokenizer

    mwe = MWETokenizer([tuple(n.split()) for n in all_names() if " " in n], separator=" ")
    return TreebankWordTokenizer(), mwe, WordNetLemmatizer()


def tokens(text: str) -> list[str]:
    """Words of the normalised text (punkt is not available offline: Treebank's regexes are)."""
    return _tokenizers()[0].tokenize(normalise(text))


def candidate_targets(room_type: str | None) -> tuple[str, ...]:
    if room_type is None:
        return TARGET_CLASSES
    if room_type not in TARGETS:
        raise ValueError(f"unknown room type {room_type!r}; valid: {list(ROOM_TYPES)}")
    return TARGETS[room_type]


def extract_target(
    text: str, room_type: str | None = None, min_confidence: float = 0.72
) -> Extraction:
    """The target class ``text`` names, or :class:`NoTargetError`."""
    allowed = candidate_targets(room_type)
    words = tokens(text)
    if not words:
        raise NoTargetError(f"no known target in '{text}' (no words)")
    where = f" of room type {room_type}" if room_type else ""

    named = _by_name(words)
    if named:
        inside = [e for e in named if e.target in allowed]
        if inside:
            return inside[0]
        e = named[0]
        raise NoTargetError(
            f"no known target{where} in '{text}' ('{e.phrase}' is {e.target}, which a "
            f"{room_type} does not have; its targets: {', '.join(allowed)})"
        )
    found = _by_wordnet(words, allowed) or _by_sound(words, allowed)
    if found is None or found.confidence < min_confidence:
        hint = f"; closest: {found.target} ({found.confidence:.2f})" if found else ""
        raise NoTargetError(
            f"no known target{where} in '{text}'{hint}; name one of {', '.join(allowed)}"
        )
    return found


@cache
def partial_names() -> frozenset[str]:
    """Runs of words inside a multi-word name that are no name themselves: "toilet" of "toilet
    paper", "oven" of "microwave oven". Said on their own they name another thing (a toilet,
    an oven), so the sound-alike matcher never takes them for the whole name."""
    names = all_names()
    out = set()
    for name in names:
        words = name.split()
        for n in range(1, len(words)):
            for i in range(len(words) - n + 1):
                part = " ".join(words[i : i + n])
                if part not in names:
                    out.add(part)
    return frozenset(out)


@dataclass(frozen=True)
class Mention:
    """A target name in the text and whether the command says to go there."""

    extraction: Extraction
    negated: bool
    """A negation ("not", "don't", "instead of", "rather than") between the previous mention
    and this one: "go to the toaster, not the fridge" negates the fridge only."""
    choice: bool
    """An "or" between the previous mention and this one."""


# "don't" is "do" + "n't" to the Treebank tokenizer; Whisper may also write "dont".
NEGATION_WORDS = frozenset(["not", "n't", "dont", "never", "avoid", "except", "without", "than"])
CHOICE_WORDS = frozenset(["or", "either", "whichever"])


def mentions(text: str) -> list[Mention]:
    """Every target name of ``text`` in order, with its negation and choice cues."""
    _, mwe, lemmatizer = _tokenizers()
    names = all_names()
    phrases = mwe.tokenize([lemmatizer.lemmatize(w, "n") for w in tokens(text)])
    out, since = [], 0
    for i, phrase in enumerate(phrases):
        if phrase not in names:
            continue
        window = phrases[since:i]
        negated = bool(NEGATION_WORDS & set(window)) or any(
            a == "instead" and b == "of" for a, b in zip(window, window[1:], strict=False)
        )
        choice = bool(CHOICE_WORDS & set(window))
        out.append(
            Mention(Extraction(names[phrase], EXACT_CONFIDENCE, phrase, "name"), negated, choice)
        )
        since = i + 1
    return out


def has_negation(text: str) -> bool:
    words = set(tokens(text))
    return bool(NEGATION_WORDS & words) or "instead" in words


def read_command(text: str, room_type: str | None = None) -> Extraction | None:
    """The one target the text's names say to go to; None when it names no target at all.

    Negated names are dropped ("don't go to the fridge, go to the toaster" -> Toaster); two
    different targets left (an "or", or a list) is :class:`AmbiguousCommandError`; only negated
    names, or a name the room type lacks, is :class:`NoTargetError` naming the valid targets.
    """
    allowed = candidate_targets(room_type)
    found = mentions(text)
    if not found:
        return None
    targets = ", ".join(allowed)
    positive = [m for m in found if not m.negated]
    kinds = list(dict.fromkeys(m.extraction.target for m in positive))
    if len(kinds) > 1:
        how = "or" if any(m.choice for m in positive[1:]) else "and"
        raise AmbiguousCommandError(
            f"ambiguous command '{text}': it names {f' {how} '.join(kinds)}; name one target"
        )
    if not positive:
        raise NoTargetError(
            f"no target to go to in '{text}': it only says where not to go; name one of {targets}"
        )
    e = positive[0].extraction
    if e.target not in allowed:
        raise NoTargetError(
            f"no known target of room type {room_type} in '{text}' ('{e.phrase}' is {e.target}, "
            f"which a {room_type} does not have; its targets: {targets})"
        )
    return e


def _by_name(words: list[str]) -> list[Extraction]:
    _, mwe, lemmatizer = _tokenizers()
    names = all_names()
    lemmas = [lemmatizer.lemmatize(w, "n") for w in words]
    found = []
    for phrase in mwe.tokenize(lemmas):
        if phrase in names:
            found.append(Extraction(names[phrase], EXACT_CONFIDENCE, phrase, "name"))
    return found


@cache
def _name_synsets(target: str) -> tuple:
    from nltk.corpus import wordnet as wn

    senses = []
    for name in TARGET_NAMES[target]:
        senses.extend(wn.synsets(name.replace(" ", "_"), "n")[:WORDNET_SENSES])
    return tuple(dict.fromkeys(senses))


def _by_wordnet(words: list[str], allowed: tuple[str, ...]) -> Extraction | None:
    from nltk.corpus import wordnet as wn

    lemmatizer = _tokenizers()[2]
    content = [w for w in words if w not in COMMAND_WORDS and len(w) > 2]
    spans = content + [f"{a}_{b}" for a, b in zip(content, content[1:], strict=False)]
    best: Extraction | None = None
    for span in spans:
        senses = wn.synsets(lemmatizer.lemmatize(span, "n"), "n")[:WORDNET_SENSES]
        if not senses:
            continue
        for target in allowed:
            name_senses = set(_name_synsets(target))
            if name_senses & set(senses):
                conf = WORDNET_SYNONYM_CONFIDENCE
            elif any(n in s.hypernyms() or s in n.hypernyms() for s in senses for n in name_senses):
                conf = WORDNET_RELATED_CONFIDENCE
            else:
                continue
            if best is None or conf > best.confidence:
                best = Extraction(target, conf, span.replace("_", " "), "wordnet")
    return best


@cache
def cmudict() -> dict[str, tuple[str, ...]]:
    """Word -> first pronunciation, from the CMU dictionary that pocketsphinx ships."""
    from pathlib import Path

    import pocketsphinx

    out: dict[str, tuple[str, ...]] = {}
    path = Path(pocketsphinx.get_model_path()) / "en-us" / "cmudict-en-us.dict"
    with path.open() as f:
        for line in f:
            word, *phones = line.split()
            if "(" not in word:
                out[word] = tuple(phones)
    return out


def phones(phrase: str) -> tuple[str, ...] | None:
    """Phones of a phrase, or None when a word is not in the dictionary."""
    d = cmudict()
    out: list[str] = []
    for w in phrase.split():
        if w not in d:
            return None
        out.extend(d[w])
    return tuple(out)


def _phone_cost(a: str, b: str) -> float:
    if a == b:
        return 0.0
    if a in VOWELS and b in VOWELS:
        return 0.5
    if any(a in c and b in c for c in CONSONANT_CLASSES):
        return 0.5
    return 1.0


def edit_distance(a, b, cost=None) -> float:
    """Levenshtein distance; ``cost(x, y)`` weighs substitutions (default 1)."""
    prev = [float(j) for j in range(len(b) + 1)]
    for i, x in enumerate(a, 1):
        cur = [float(i)]
        for j, y in enumerate(b, 1):
            sub = (0.0 if x == y else 1.0) if cost is None else cost(x, y)
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + sub))
        prev = cur
    return prev[-1]


def similarity(spoken: str, name: str) -> float:
    """1 - normalised distance, the better of phones (when known) and letters."""
    a, b = spoken.replace(" ", ""), name.replace(" ", "")
    best = 1.0 - edit_distance(a, b) / max(len(a), len(b))
    pa, pb = phones(spoken), phones(name)
    if pa and pb:
        best = max(best, 1.0 - edit_distance(pa, pb, _phone_cost) / max(len(pa), len(pb)))
    return best


def _by_sound(words: list[str], allowed: tuple[str, ...]) -> Extraction | None:
    spans = []
    for n in range(1, MAX_SPAN_WORDS + 1):
        for i in range(len(words) - n + 1):
            span = words[i : i + n]
            # A span never starts or ends with a command word: "to the" is no "tv".
            phrase = " ".join(span)
            if (
                span[0] not in COMMAND_WORDS
                and span[-1] not in COMMAND_WORDS
                and phrase not in partial_names()
            ):
                spans.append(phrase)
    best: Extraction | None = None
    for span in spans:
        for target in allowed:
            for name in TARGET_NAMES[target]:
                s = similarity(span, name)
                if best is None or s > best.confidence:
                    best = Extraction(target, round(min(s, SOUND_CONFIDENCE_CAP), 3), span, "sound")
    return best
