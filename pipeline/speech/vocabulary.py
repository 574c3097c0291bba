"""What people call each target class, and the phrasings of commands.

The names are the extractor's synonym table and the corpus's spoken names, so every name here is
both understood and tested. Templates are split: ``DEV_TEMPLATES`` were used while building the
extractor, ``TEST_TEMPLATES`` are held out for the ``speech`` stage's figures.
"""

from __future__ import annotations

from pipeline.constants import TARGET_CLASSES

# Lower-case names, the first being the canonical one. Multi-word names are kept whole by the
# tokenizer, so "alarm clock" never reads as "clock" of some other class.
TARGET_NAMES: dict[str, tuple[str, ...]] = {
    "Toaster": ("toaster",),
    "Microwave": ("microwave", "microwave oven"),
    "Fridge": ("fridge", "refrigerator", "icebox"),
    "CoffeeMaker": ("coffee maker", "coffee machine", "coffee pot", "espresso machine"),
    "GarbageCan": (
        "garbage can",
        "trash can",
        "bin",
        "rubbish bin",
        "wastebasket",
        "waste bin",
        "dustbin",
    ),
    "Box": ("box", "cardboard box", "carton"),
    "Bowl": ("bowl",),
    "Pillow": ("pillow", "cushion"),
    "Laptop": ("laptop", "laptop computer", "notebook computer"),
    "Television": ("television", "tv", "telly", "television set", "tv set"),
    "HousePlant": ("houseplant", "house plant", "plant", "pot plant", "potted plant"),
    "Lamp": ("lamp", "table lamp", "bedside lamp", "reading lamp"),
    "Book": ("book",),
    "AlarmClock": ("alarm clock", "clock", "alarm"),
    "Sink": ("sink", "washbasin", "basin"),
    "ToiletPaper": ("toilet paper", "toilet roll", "loo roll"),
    "SoapBottle": ("soap bottle", "soap dispenser", "hand soap", "soap"),
    "LightSwitch": ("light switch", "switch", "lights switch"),
}
assert set(TARGET_NAMES) == set(TARGET_CLASSES), "every target class needs names"

# How a name is written in a transcript when it differs from how it is spoken to espeak-ng.
WRITTEN_FORM: dict[str, str] = {"tv": "TV", "tv set": "TV set"}

DEV_TEMPLATES: tuple[str, ...] = (
    "go to the {}",
    "find the {}",
    "please move to the {}",
    "take me to the {}",
    "navigate to the {}",
    "where is the {}",
    "walk over to the {}",
    "I want to go to the {}",
    "would you kindly go to the {}",
    "hurry over to the {}",
    "I need the {}",
    "the {}, please",
)
TEST_TEMPLATES: tuple[str, ...] = (
    "can you take me to the {}",
    "I'd like to see the {}",
    "head towards the {}",
    "please find the {} for me",
    "show me the {}",
    "could you go to the {} please",
    "look for the {}",
    "get me over to the {}",
)
TEMPLATES: dict[str, tuple[str, ...]] = {"dev": DEV_TEMPLATES, "test": TEST_TEMPLATES}

# The development phrasings in two disjoint halves, so development figures are honest too:
# whatever is built from phrasings (the pocketsphinx grammar) uses half A, and
# ``bench speech`` measures on half B, phrasings nothing was built from (the test split's
# phrasings are never used for either).
DEV_TEMPLATES_A: tuple[str, ...] = DEV_TEMPLATES[0::2]
DEV_TEMPLATES_B: tuple[str, ...] = DEV_TEMPLATES[1::2]
# Phrasings the pocketsphinx grammar may be cut from (``speech.grammar_phrasings``).
GRAMMAR_PHRASINGS: dict[str, tuple[str, ...]] = {"dev": DEV_TEMPLATES, "dev_a": DEV_TEMPLATES_A}

# Things a room has that are not among its targets: a command naming one must be refused with
# the room type's targets, never matched to the nearest sound-alike ("toilet" is no toilet roll).
# Used by the development benchmark only; the extractor has no list of them.
DEV_NON_TARGETS: dict[str, tuple[str, ...]] = {
    "kitchen": ("oven", "stove", "kettle", "chair"),
    "living_room": ("sofa", "armchair", "fireplace", "window"),
    "bedroom": ("bed", "wardrobe", "mirror", "dresser"),
    "bathroom": ("toilet", "bathtub", "shower", "towel"),
}

# Words of commands that are never object names: skipped by the WordNet and fuzzy matchers, so
# "go" (a board game in WordNet) or "me" cannot become a target.
COMMAND_WORDS: frozenset[str] = frozenset(
    [
        "a",
        "an",
        "the",
        "to",
        "me",
        "my",
        "for",
        "over",
        "towards",
        "toward",
        "toward",
        "into",
        "in",
        "on",
        "at",
        "of",
        "please",
        "can",
        "could",
        "would",
        "you",
        "your",
        "i",
        "i'd",
        "id",
        "'d",
        "like",
        "want",
        "go",
        "goes",
        "going",
        "move",
        "find",
        "take",
        "show",
        "see",
        "look",
        "get",
        "walk",
        "head",
        "navigate",
        "where",
        "is",
        "are",
        "it",
        "its",
        "this",
        "that",
        "there",
        "here",
        "now",
        "then",
        "and",
        "or",
        "with",
        "up",
        "down",
        "near",
        "next",
        "by",
        "bring",
        "let",
        "us",
        "let's",
        "should",
        "will",
        "be",
        "do",
        "does",
        "did",
        "just",
        "kindly",
        "hurry",
        "need",
        "off",
        "some",
        "thing",
        "'s",
        "n't",
    ]
)


def all_names() -> dict[str, str]:
    """Every name mapped to its target class."""
    return {name: target for target, names in TARGET_NAMES.items() for name in names}
