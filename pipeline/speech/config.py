"""The ``speech`` section of params.yaml, typed."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import ConfigError, build
from pipeline.constants import ROOM_TYPES


@dataclass(frozen=True)
class SpeechConfig:
    """Corpus, recogniser and extractor settings of the speech stage."""

    seed: int = 0
    """Seed of the corpus (phrasing, name, voice, speed, pitch and noise draws)."""
    room_types: tuple[str, ...] = ROOM_TYPES
    """Room types whose targets are spoken."""
    dev_voices: tuple[str, ...] = ("en-us", "en-gb+f3", "en-gb-scotland+m3", "en-029+f2")
    """espeak-ng voices (voice+variant) of the development split."""
    test_voices: tuple[str, ...] = ("en-gb-x-rp", "en-us-nyc+f4", "en-gb-x-gbclan+m2", "en+f1")
    """espeak-ng voices of the held-out test split (none shared with development)."""
    speeds: tuple[int, ...] = (130, 160, 190)
    """espeak-ng speeds in words per minute."""
    pitches: tuple[int, ...] = (35, 50, 65)
    """espeak-ng pitches (0-99)."""
    snrs_db: tuple[float, ...] = (20.0, 10.0)
    """Noise levels added to every clean clip (signal-to-noise ratio in dB)."""
    noises: tuple[str, ...] = ("white", "pink", "babble")
    """Noise kinds mixed into every clean clip at every level of ``snrs_db``."""
    reverb: bool = True
    """Also store every clean clip with mild reverberation (RT60 0.2-0.5 s)."""
    max_audio_seconds: float = 30.0
    """Longer audio is refused before decoding: a command lasts seconds."""
    dev_per_target: int = 30
    """Clean development commands per (room type, target)."""
    test_per_target: int = 30
    """Clean test commands per (room type, target)."""
    backends: tuple[str, ...] = ("whisper", "pocketsphinx")
    """Recognisers the stage evaluates; the first one draws the confusion matrix."""
    backend: str = "whisper"
    """Recogniser of ``say`` and ``listen``."""
    whisper_model: str = ""
    """``tiny.en``, ``base`` (:mod:`pipeline.speech.models`) or a faster-whisper model folder;
    empty: tiny.en."""
    whisper_beam_size: int = 1
    """Beam width (1: greedy, fastest)."""
    whisper_prompt: bool = True
    """Prompt Whisper with the object names, biasing it toward them."""
    pocketsphinx_grammar: bool = True
    """Constrain pocketsphinx to a JSGF grammar of the command vocabulary."""
    grammar_phrasings: str = "dev"
    """Phrasings the pocketsphinx grammar's prefixes are cut from: ``dev`` (every development
    template) or ``dev_a`` (half A; ``bench speech`` uses it and measures on half B)."""
    threads: int = 1
    """CPU threads of the recogniser (latency is reported for this many)."""
    rescore: bool = True
    """When a transcript names no target, rescore the room type's names on the audio with the
    recogniser (Whisper only; :mod:`pipeline.speech.rescore`), refusing unless one class wins."""
    denoise: bool = True
    """Spectral subtraction of steady noise before recognition (``audio.denoise``)."""
    second_opinion: str = "pocketsphinx"
    """A second recogniser heard on every Whisper command ("" for none): the audio's best class
    is refused when the transcript names nothing and it names another class, and taken when
    it agrees."""
    keyword_model: str = ""
    """The keyword classifier (:mod:`pipeline.speech.keywords`, trained by the
    ``speech_keywords`` stage) that reads the target off Whisper's encoder; "" for none."""
    keyword_threshold: float = 0.8
    """Probability the classifier's class needs before it decides (else the transcript and
    the rescoring do)."""
    keyword_clips: int = 8000
    """Commands synthesised to train the classifier on."""
    keyword_epochs: int = 12
    keyword_hidden: int = 192
    """Width of the classifier's GRU and projection."""
    keyword_seed: int = 0
    min_confidence: float = 0.72
    """Below this the extractor reports no target rather than a guess."""
    eval_splits: tuple[str, ...] = ("test",)
    """Corpus splits the stage evaluates (dev, test)."""
    max_eval_per_split: int = 0
    """Evaluate at most this many clips per split (evenly spread); 0: all."""

    def __post_init__(self) -> None:
        bad = [t for t in self.room_types if t not in ROOM_TYPES]
        if bad:
            raise ConfigError(f"speech.room_types: unknown {bad}; valid: {list(ROOM_TYPES)}")
        shared = set(self.dev_voices) & set(self.test_voices)
        if shared:
            raise ConfigError(f"speech: voices {sorted(shared)} are in both dev and test")
        if not self.dev_voices or not self.test_voices or not self.speeds or not self.pitches:
            raise ConfigError("speech: voices, speeds and pitches must not be empty")
        if any(not 80 <= s <= 450 for s in self.speeds):
            raise ConfigError(f"speech.speeds must be 80..450 wpm, got {self.speeds}")
        if any(not 0 <= p <= 99 for p in self.pitches):
            raise ConfigError(f"speech.pitches must be 0..99, got {self.pitches}")
        if any(not -10 <= s <= 60 for s in self.snrs_db):
            raise ConfigError(f"speech.snrs_db must be in [-10, 60] dB, got {self.snrs_db}")
        from pipeline.speech.audio import NOISE_KINDS

        if bad := [k for k in self.noises if k not in NOISE_KINDS]:
            raise ConfigError(f"speech.noises: unknown {bad}; valid: {list(NOISE_KINDS)}")
        if not 1.0 <= self.max_audio_seconds <= 300.0:
            raise ConfigError(
                f"speech.max_audio_seconds must be in [1, 300], got {self.max_audio_seconds}"
            )
        if self.dev_per_target < 0 or self.test_per_target < 1:
            raise ConfigError("speech: dev_per_target >= 0 and test_per_target >= 1 needed")
        from pipeline.speech.asr import RECOGNIZERS

        for b in (
            *self.backends,
            self.backend,
            *([self.second_opinion] if self.second_opinion else []),
        ):
            if b not in RECOGNIZERS:
                raise ConfigError(f"speech: unknown backend {b!r}; valid: {sorted(RECOGNIZERS)}")
        from pipeline.speech.vocabulary import GRAMMAR_PHRASINGS

        if self.grammar_phrasings not in GRAMMAR_PHRASINGS:
            raise ConfigError(
                f"speech.grammar_phrasings: unknown {self.grammar_phrasings!r}; "
                f"valid: {sorted(GRAMMAR_PHRASINGS)}"
            )
        if not 0.0 < self.min_confidence <= 1.0:
            raise ConfigError(f"speech.min_confidence must be in (0, 1], got {self.min_confidence}")
        from pipeline.speech.models import WHISPER_MODELS

        model = self.whisper_model
        if model and model not in WHISPER_MODELS and "/" not in model and model[0] != ".":
            raise ConfigError(
                f"speech.whisper_model: unknown {model!r}; valid: {list(WHISPER_MODELS)} or a "
                "faster-whisper model folder"
            )
        if not 0.0 < self.keyword_threshold <= 1.0:
            raise ConfigError(
                f"speech.keyword_threshold must be in (0, 1], got {self.keyword_threshold}"
            )
        if self.keyword_clips < 20 or self.keyword_epochs < 1 or self.keyword_hidden < 2:
            raise ConfigError(
                "speech: keyword_clips >= 20, keyword_epochs >= 1 and keyword_hidden >= 2 needed"
            )
        if self.threads < 1 or self.whisper_beam_size < 1:
            raise ConfigError("speech.threads and speech.whisper_beam_size must be >= 1")
        if bad := [s for s in self.eval_splits if s not in ("dev", "test")]:
            raise ConfigError(f"speech.eval_splits: unknown {bad}; valid: ['dev', 'test']")


def speech_config(cfg) -> SpeechConfig:
    """The typed ``speech`` section of a loaded :class:`pipeline.config.PipelineConfig`."""
    return build(SpeechConfig, cfg.section("speech"), "speech")
