"""The keyword classifier: its training data holds out what is measured, its decisions, and a
tiny classifier trained, saved, loaded and used by the speech path."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.speech import keywords as kw
from pipeline.speech.config import SpeechConfig
from pipeline.speech.errors import AmbiguousCommandError, NoTargetError
from pipeline.speech.extract import Extraction
from pipeline.speech.understand import decide_with_keywords


def _training(**settings) -> kw.KeywordTraining:
    """The default profile's training settings with ``settings`` changed."""
    return dataclasses.replace(kw.KeywordTraining.of(SpeechConfig()), **settings)


def _heard(best: str, p: float) -> dict[str, float]:
    rest = (1.0 - p) / (len(kw.CLASSES) - 1)
    return {c: (p if c == best else rest) for c in kw.CLASSES}


class _Without:
    """The decision without the classifier: records that it was asked."""

    def __init__(self, answer: str = "Bowl") -> None:
        self.calls, self.answer = 0, answer

    def __call__(self) -> Extraction:
        self.calls += 1
        return Extraction(self.answer, 1.0, "bowl", "name")


@pytest.mark.parametrize(
    ("text", "best", "p", "expect", "asks"),
    [
        ("go to the fridge", "Fridge", 0.4, "Fridge", 0),  # agrees: the name, no scoring
        ("go to the fritch", "Fridge", 0.9, "Fridge", 0),  # names nothing, the audio does
        ("go to the fridge", "Toaster", 0.95, "Toaster", 0),  # misheard name, sure audio
        ("go to the fritch", "Fridge", 0.5, "Bowl", 1),  # unsure: decided without it
        ("go to the fridge", "Toaster", 0.5, "Bowl", 1),  # disagree, unsure
        ("go to the fridge", "none", 0.9, "Bowl", 1),  # a name heard: "none" does not refuse it
        ("go to the toaster or the fridge", "Toaster", 0.99, "Bowl", 1),  # a choice: the words
        ("don't go to the fridge", "Fridge", 0.99, "Bowl", 1),  # a negation: the words
    ],
)
def test_the_classifier_decides_where_it_is_sure(text, best, p, expect, asks):
    without = _Without()
    found = decide_with_keywords(_heard(best, p), text, "kitchen", 0.7, without)
    assert found.target == expect and without.calls == asks
    if expect == best and "fridge" not in text.split()[-1:]:
        assert found.method == "keywords" and found.confidence == pytest.approx(p, abs=1e-3)


@pytest.mark.parametrize(
    ("best", "expect"),
    [("none", "the audio names no target"), ("ToiletPaper", "ToiletPaper, which is not")],
)
def test_a_sure_non_target_is_refused_naming_the_targets(best, expect):
    without = _Without()
    with pytest.raises(NoTargetError, match=expect) as e:
        decide_with_keywords(_heard(best, 0.9), "go to the toilet", "kitchen", 0.7, without)
    assert "Toaster, Microwave, Fridge" in str(e.value) and without.calls == 0


def test_what_the_words_refuse_stays_refused():
    def ambiguous() -> Extraction:
        raise AmbiguousCommandError("ambiguous")

    with pytest.raises(AmbiguousCommandError):
        decide_with_keywords(
            _heard("Toaster", 0.99), "the toaster or the fridge", "kitchen", 0.7, ambiguous
        )


def test_training_commands_hold_out_every_measured_voice_phrasing_and_non_target():
    from pipeline.speech.devcheck import CHECK_NON_TARGETS
    from pipeline.speech.vocabulary import DEV_NON_TARGETS

    cfg = SpeechConfig()
    items = kw.plan(cfg, _training(clips=400))
    held_voices = kw.held_out_voices(cfg)
    assert cfg.test_voices[0] in held_voices and "en-gb-x-gbcwmd" in held_voices
    assert not {it["voice"] for it in items} & held_voices
    held = kw.held_out_templates()
    assert not {kw._bare(it["template"]) for it in items} & held
    nouns = {n for ns in (*CHECK_NON_TARGETS.values(), *DEV_NON_TARGETS.values()) for n in ns}
    assert set(kw.TRAIN_NON_TARGETS) & nouns == {"toilet"}
    labels = {it["target"] for it in items}
    assert kw.NONE in labels and len(labels) == len(kw.CLASSES)


def test_plan_is_drawn_from_its_seed():
    cfg = SpeechConfig()
    a = kw.plan(cfg, _training(clips=50))
    assert a == kw.plan(cfg, _training(clips=50))
    assert a != kw.plan(cfg, _training(clips=50, seed=1))


def test_a_missing_classifier_says_which_stage_makes_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="dvc repro speech_keywords"):
        kw.load_classifier(str(tmp_path / "absent.pt"))


def test_a_trained_classifier_is_saved_loaded_and_heard(tmp_path):
    from pipeline.speech.audio import to_mono_16k
    from pipeline.speech.synth import synthesize
    from pipeline.speech.understand import understand_audio

    cfg = SpeechConfig(room_types=("bathroom",))
    out = tmp_path / "model.pt"
    train = _training(clips=40, epochs=2, hidden=8)
    figures = kw.train_classifier(cfg, train, out, workers=1)
    assert figures["validation_clips"] == 4 and 0.0 <= figures["validation_accuracy"] <= 1.0
    assert not list(tmp_path.glob("*.tmp*")), "written under a temporary name, then renamed"
    # Same bytes from any process: the archive's records are not named after a temporary file.
    names = __import__("zipfile").ZipFile(out).namelist()
    assert names and all(n.startswith("archive/") for n in names), names
    clf = kw.load_classifier(str(out))
    x = to_mono_16k(*synthesize("go to the sink", "en-us"))
    heard = clf.posteriors(x)
    assert set(heard) == set(kw.CLASSES) and sum(heard.values()) == pytest.approx(1.0, abs=1e-4)
    # With the classifier on, the whole path answers a target or refuses; never crashes.
    with_kw = dataclasses.replace(cfg, keyword_model=str(out), keyword_threshold=0.99)
    try:
        transcript, found = understand_audio(x, with_kw, "bathroom")
        assert found.target in ("Sink", "ToiletPaper", "SoapBottle", "LightSwitch")
    except NoTargetError:
        pass
    torch_state = __import__("torch").load(out, weights_only=True)
    torch_state["format"] = -1
    bad = tmp_path / "old.pt"
    __import__("torch").save(torch_state, bad)
    with pytest.raises(ValueError, match="another format"):
        kw.load_classifier(str(bad))


def test_encoder_frames_cover_the_command_not_the_padding():
    class _Model:
        def feature_extractor(self, audio):
            return np.ones((80, len(audio) // 160), np.float32)

        def encode(self, features):
            self.window = features.shape[1]
            return np.ones((1, features.shape[1] // 2, 6), np.float32)

    m = _Model()
    frames = kw.encoder_frames(m, np.zeros(16000 * 2, np.float32))  # 200 mel frames
    assert m.window == kw.WINDOW_FRAMES and frames.shape == (100 // kw.POOL, 6)
    frames = kw.encoder_frames(m, np.zeros(16000 * 9, np.float32))  # longer than the window
    assert m.window == 900 and frames.shape == (450 // kw.POOL, 6)


def test_default_profile_trains_the_classifier_before_what_hears_commands():
    from pipeline.config import compose
    from pipeline.dvcgen import stages
    from pipeline.provenance import stage_params

    default = stages(compose("default"))
    model = "datasets/speech_keywords/model.pt"
    assert default["speech_keywords"]["outs"] == [model]
    assert model in default["speech"]["deps"] and model in default["commands"]["deps"]
    assert "speech.keyword_clips" in stage_params("speech_keywords", compose("default"))
    tiny = stages(compose("tiny"))
    assert "speech_keywords" not in tiny and model not in tiny["speech"]["deps"]
