"""Negation, choice and things that are not targets: text cases (fast) and spoken ones."""

from __future__ import annotations

import pytest

from pipeline.cli import main
from pipeline.speech.errors import AmbiguousCommandError, NoTargetError
from pipeline.speech.extract import mentions, read_command


@pytest.mark.parametrize(
    "text",
    [
        "go to the toaster, not the fridge",
        "Don't go to the fridge, go to the toaster.",
        "dont go to the fridge go to the toaster",
        "go to the toaster instead of the fridge",
        "the toaster rather than the fridge",
        "not the fridge but the toaster",
        "go to the toaster, the toaster",
    ],
)
def test_negated_names_are_dropped(text):
    assert read_command(text, "kitchen").target == "Toaster"


@pytest.mark.parametrize(
    ("text", "how"),
    [("go to the toaster or the fridge", "Toaster or Fridge"), ("the fridge and the bowl", "and")],
)
def test_two_targets_are_ambiguous(text, how):
    with pytest.raises(AmbiguousCommandError, match="ambiguous") as e:
        read_command(text, "kitchen")
    assert how in str(e.value)


def test_only_negated_names_is_a_refusal():
    with pytest.raises(NoTargetError, match="only says where not to go"):
        read_command("don't go to the fridge", "kitchen")


def test_a_name_the_room_type_lacks_lists_its_targets():
    with pytest.raises(NoTargetError, match="Sink, ToiletPaper, SoapBottle, LightSwitch"):
        read_command("go to the fridge", "bathroom")


def test_no_name_is_none_and_mentions_keep_order():
    assert read_command("go to the toilet", "bathroom") is None
    found = mentions("go to the toaster, not the fridge")
    assert [(m.extraction.target, m.negated) for m in found] == [
        ("Toaster", False),
        ("Fridge", True),
    ]


@pytest.mark.parametrize(
    ("text", "room_type", "code", "expect"),
    [
        ("go to the toaster, not the fridge", "kitchen", 0, "Toaster"),
        ("don't go to the fridge, go to the toaster", "kitchen", 0, "Toaster"),
        ("go to the toaster or the fridge", "kitchen", 2, "ambiguous"),
        ("go to the toilet", "bathroom", 2, "Sink, ToiletPaper, SoapBottle, LightSwitch"),
    ],
)
def test_spoken_negation_choice_and_non_target(text, room_type, code, expect, capsys):
    argv = ["say", text, "--room-type", room_type, "--voice", "en-us", "--profile", "tiny"]
    assert main(argv) == code
    out = capsys.readouterr()
    assert expect in (out.out if code == 0 else out.err), out


class _Scorer:
    """A recogniser whose audio fits sentences holding ``heard`` best (no model)."""

    name = "fake"

    def __init__(self, heard: str, gap: float) -> None:
        self.heard, self.gap = heard, gap

    def token_count(self, text):
        return 1

    def sentence_logprobs(self, encoded, sentences):
        out = [-1.0 if f" {self.heard}" in f" {s}" else -1.0 - self.gap for s in sentences]
        out[0] = -1.0  # the transcript as heard
        return out


@pytest.mark.parametrize(
    ("transcript", "heard", "gap", "second", "expect"),
    [
        ("go to the fridge", "fridge", 5.0, None, "Fridge"),  # named, the audio agrees
        ("go to the fridge", "fridge", 5.0, "Fridge", "Fridge"),
        # The transcript and the audio agree: a second opinion naming another class is outvoted.
        ("go to the fridge", "fridge", 5.0, "Bowl", "Fridge"),
        ("go to the fridge", "bowl", 5.0, None, "the audio fits Bowl better"),
        ("go to the fritch", "fridge", 0.5, "Fridge", "Fridge"),  # close call, both agree
        ("go to the fritch", "fridge", 0.5, None, "only 0.5 nats ahead"),
        ("go to the fritch", "fridge", 5.0, "Toaster", "pocketsphinx heard Toaster"),
    ],
)
def test_second_opinion_vetoes_and_confirms(monkeypatch, transcript, heard, gap, second, expect):
    import numpy as np

    from pipeline.speech import understand
    from pipeline.speech.config import SpeechConfig

    monkeypatch.setattr(understand, "_second_opinion", lambda audio, cfg, room_type: second)
    cfg = SpeechConfig()
    audio = np.zeros(16000, np.float32)
    if expect[0].isupper() and " " not in expect:
        found = understand._decide(_Scorer(heard, gap), audio, transcript, cfg, "kitchen", audio)
        assert found.target == expect
    else:
        with pytest.raises(NoTargetError, match=expect):
            understand._decide(_Scorer(heard, gap), audio, transcript, cfg, "kitchen", audio)


def test_two_recognisers_naming_one_target_skip_the_scoring(monkeypatch):
    import numpy as np

    from pipeline.speech import understand
    from pipeline.speech.config import SpeechConfig

    class _NoScoring(_Scorer):
        def sentence_logprobs(self, encoded, sentences):
            raise AssertionError("scored although both recognisers named the Fridge")

    audio = np.zeros(16000, np.float32)
    cfg = SpeechConfig()
    monkeypatch.setattr(understand, "_second_opinion", lambda audio, cfg, room_type: "Fridge")
    rec = _NoScoring("bowl", 5.0)
    assert understand._decide(rec, audio, "go to the fridge", cfg, "kitchen", audio).target == (
        "Fridge"
    )
    # Disagreement still goes to the audio (and here the audio fits the Bowl: a refusal).
    monkeypatch.setattr(understand, "_second_opinion", lambda audio, cfg, room_type: None)
    with pytest.raises(NoTargetError, match="fits Bowl better"):
        understand._decide(_Scorer("bowl", 5.0), audio, "go to the fridge", cfg, "kitchen", audio)
