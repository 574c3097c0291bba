"""Target extraction golden cases (text only: fast), the embedding and the config."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.config import ConfigError, build
from pipeline.constants import TARGET_CLASSES, TARGETS
from pipeline.speech.config import SpeechConfig
from pipeline.speech.embedding import class_words, target_embedding, target_embedding_table
from pipeline.speech.errors import NoTargetError
from pipeline.speech.extract import extract_target, normalise, similarity
from pipeline.speech.rescore import candidate_sentences, rescore_target, split_command
from pipeline.speech.vocabulary import TARGET_NAMES

# (text, room type, target, method): phrasings, names people use, and recognition errors seen
# from Whisper tiny.en on espeak-ng speech ("daily vision", "sync", "toilet role").
GOLDEN = [
    ("Go to the fridge.", None, "Fridge", "name"),
    ("please move to the television", "living_room", "Television", "name"),
    ("go to the TV", None, "Television", "name"),
    ("Find the T.V.", None, "Television", "name"),
    ("take me to the telly", "living_room", "Television", "name"),
    ("find the refrigerator", "kitchen", "Fridge", "name"),
    ("can you take me to the sink", "bathroom", "Sink", "name"),
    ("I'd like to see the alarm clock", "bedroom", "AlarmClock", "name"),
    ("I'd like to see the alarm clocks", None, "AlarmClock", "name"),
    ("walk over to the trash can", "kitchen", "GarbageCan", "name"),
    ("find the bin", "living_room", "GarbageCan", "name"),
    ("head towards the garbage can", None, "GarbageCan", "name"),
    ("show me the pot plant", "bedroom", "HousePlant", "name"),
    ("go to the houseplant", None, "HousePlant", "name"),
    ("go to the plants", None, "HousePlant", "name"),
    ("find the toilet roll", "bathroom", "ToiletPaper", "name"),
    ("head towards the soap dispenser", "bathroom", "SoapBottle", "name"),
    ("look for the coffee machine", "kitchen", "CoffeeMaker", "name"),
    ("go to the light switch", "bathroom", "LightSwitch", "name"),
    ("go to the wastebin", "kitchen", "GarbageCan", "wordnet"),
    ("please move to the daily vision", "living_room", "Television", "sound"),
    ("can you take me to the sync", "bathroom", "Sink", "sound"),
    ("find the toilet role", "bathroom", "ToiletPaper", "sound"),
    ("go to the Kelly", "living_room", "Television", "sound"),
]


@pytest.mark.parametrize(("text", "room_type", "target", "method"), GOLDEN)
def test_golden_extractions(text, room_type, target, method):
    found = extract_target(text, room_type)
    assert (found.target, found.method) == (target, method)
    assert 0.72 <= found.confidence <= 1.0


def test_multi_word_names_are_kept_whole():
    # "alarm clock" is one phrase, not the "clock" name on its own.
    assert extract_target("find the alarm clock").phrase == "alarm clock"
    assert extract_target("find the toilet paper").phrase == "toilet paper"


def test_room_type_restricts_targets():
    with pytest.raises(NoTargetError, match="bedroom"):
        extract_target("go to the refrigerator", "bedroom")
    # The same words name a target when the room type has it.
    assert extract_target("go to the refrigerator", "kitchen").target == "Fridge"


@pytest.mark.parametrize(
    "text", ["blorf snarg wibble", "the weather is nice today", "go to the kitchen", "", "..."]
)
def test_no_target_is_an_error_not_a_guess(text):
    with pytest.raises(NoTargetError, match="no known target"):
        extract_target(text, "kitchen")


def test_unknown_room_type():
    with pytest.raises(ValueError, match="unknown room type"):
        extract_target("go to the tv", "garage")


def test_normalise_and_similarity():
    assert normalise("Go to the T.V., please!") == "go to the tv please"
    assert similarity("television", "television") == 1.0
    assert similarity("daily vision", "television") > similarity("blorf", "television")


def test_every_room_target_is_named_by_its_canonical_name():
    for room_type, targets in TARGETS.items():
        for target in targets:
            assert (
                extract_target(f"go to the {TARGET_NAMES[target][0]}", room_type).target == target
            )


def test_target_embedding_shape_and_determinism():
    a = target_embedding("Television")
    assert a.shape == (50,) and a.dtype == np.float32
    np.testing.assert_array_equal(a, target_embedding("Television"))
    table = target_embedding_table()
    assert table.shape == (len(TARGET_CLASSES), 50)
    assert np.all(np.isfinite(table))
    # Every class gets its own vector.
    assert len({row.tobytes() for row in table}) == len(TARGET_CLASSES)
    assert class_words("GarbageCan") == ["garbage", "can"]
    with pytest.raises(ValueError, match="unknown target class"):
        target_embedding("Spaceship")


def test_embedding_from_a_300d_style_text_file(tmp_path):
    path = tmp_path / "glove.txt"
    path.write_text("alarm " + " ".join(["1"] * 4) + "\nclock " + " ".join(["3"] * 4) + "\n")
    np.testing.assert_array_equal(target_embedding("AlarmClock", path), np.full(4, 2.0, np.float32))


def test_config_refuses_shared_voices_and_unknown_keys():
    with pytest.raises(ConfigError, match="both dev and test"):
        build(SpeechConfig, {"dev_voices": ["en-us"], "test_voices": ["en-us"]}, "speech")
    with pytest.raises(ConfigError, match="unknown setting"):
        build(SpeechConfig, {"voice": "en-us"}, "speech")
    with pytest.raises(ConfigError, match="backend"):
        build(SpeechConfig, {"backend": "wav2letter"}, "speech")


def test_rescore_splits_the_command_around_the_misheard_span():
    assert split_command("Please find the bok for me.") == ("Please find the", "bok", " for me.")
    assert split_command("Show me Tabook.") == ("Show me", "Tabook", ".")
    assert split_command("Go to the.") == ("Go to the", "", ".")
    # A phrase the extractor found is the span, wherever it is.
    assert split_command("Take meat on the fridge.", "fridge") == (
        "Take meat on the",
        "fridge",
        ".",
    )
    sentences = {s for _, _, s in candidate_sentences("Show me Tabook.", "bedroom")}
    assert {"Show me book.", "Show me the book.", "Show me the alarm clock."} <= sentences
    # Only the room type's targets are candidates.
    assert {t for t, _, _ in candidate_sentences("find the bok", "bedroom")} == set(
        TARGETS["bedroom"]
    )


class _FakeWhisper:
    """Scores a sentence by whether it holds ``heard`` (no model: the decision logic only)."""

    name = "fake"

    def __init__(self, heard: str, gap: float, transcript_gap: float = 0.0) -> None:
        self.heard, self.gap, self.transcript_gap = heard, gap, transcript_gap

    def encode(self, audio):
        return audio

    def token_count(self, text):
        return 1

    def sentence_logprobs(self, encoded, sentences):
        out = [-1.0 if f" {self.heard}" in f" {s}" else -1.0 - self.gap for s in sentences]
        out[0] = -1.0 + self.transcript_gap  # the transcript as heard comes first
        return out


def test_rescore_takes_a_clear_winner_and_refuses_a_close_call():
    audio = np.zeros(16000, np.float32)
    found = rescore_target(_FakeWhisper("book", 5.0), audio, "walk over to the work", "bedroom")
    assert (found.target, found.method) == ("Book", "scored")
    assert 0.0 < found.confidence < 1.0
    with pytest.raises(NoTargetError, match="ahead of"):
        rescore_target(_FakeWhisper("book", 0.5), audio, "walk over to the work", "bedroom")
    with pytest.raises(NoTargetError, match="cannot rescore"):
        rescore_target(object.__new__(type("Ps", (), {"name": "ps"})), audio, "x", "bedroom")


def test_rescore_refuses_when_the_transcript_beats_every_target():
    # "go to the toilet" in a bathroom: the audio fits the transcript far better than any name.
    audio = np.zeros(16000, np.float32)
    with pytest.raises(NoTargetError, match="none of its targets") as e:
        rescore_target(
            _FakeWhisper("toilet paper", 5.0, 20.0), audio, "go to the toilet", "bathroom"
        )
    assert "ToiletPaper" in str(e.value) and "SoapBottle" in str(e.value)


@pytest.mark.parametrize(
    ("text", "room_type"),
    [("go to the toilet", "bathroom"), ("go to the oven", "kitchen"), ("find the coffee", None)],
)
def test_part_of_a_name_is_another_thing_not_a_sound_alike(text, room_type):
    # "toilet" is the first word of "toilet paper", yet a toilet is no toilet roll.
    with pytest.raises(NoTargetError, match="name one of") as e:
        extract_target(text, room_type)
    if room_type == "bathroom":
        assert "Sink, ToiletPaper, SoapBottle, LightSwitch" in str(e.value)
    # A mishearing of the whole name still counts.
    assert extract_target("find the toilet role", "bathroom").target == "ToiletPaper"
