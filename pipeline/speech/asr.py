"""Speech recognisers, a registry keyed by name (``speech.backend`` in params.yaml).

Each backend is built from the :class:`SpeechConfig` and turns 16 kHz mono float32 audio into
text. ``whisper`` is open-vocabulary (faster-whisper; tiny.en or base from PyPI wheels,
:mod:`pipeline.speech.models`);
``pocketsphinx`` is light and, with a JSGF grammar of the command vocabulary, fast.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Protocol

import numpy as np

from pipeline.speech.vocabulary import GRAMMAR_PHRASINGS, TARGET_NAMES

if TYPE_CHECKING:  # config checks backend names against RECOGNIZERS, so asr must not import it
    from pipeline.speech.config import SpeechConfig


class Recognizer(Protocol):
    name: str

    def transcribe(self, audio: np.ndarray) -> str:
        """Text of 16 kHz mono float32 ``audio``."""
        ...


RECOGNIZERS: dict[str, Callable[[SpeechConfig], Recognizer]] = {}
MAX_COMMAND_TOKENS = 40
POCKETSPHINX_DITHER = 3e-3
# Whisper reads 30 s windows of 10 ms mel frames.
WHISPER_WINDOW_FRAMES = 3000


def recognizer(name: str):
    def wrap(factory):
        RECOGNIZERS[name] = factory
        return factory

    return wrap


def get_recognizer(cfg: SpeechConfig, backend: str | None = None) -> Recognizer:
    """The recogniser ``backend`` (default ``cfg.backend``), built once per config."""
    return _build(cfg, backend or cfg.backend)


@cache
def _build(cfg: SpeechConfig, backend: str) -> Recognizer:
    if backend not in RECOGNIZERS:
        raise ValueError(f"unknown speech backend {backend!r}; valid: {sorted(RECOGNIZERS)}")
    return RECOGNIZERS[backend](cfg)


@recognizer("whisper")
class WhisperRecognizer:
    name = "whisper"

    def __init__(self, cfg: SpeechConfig) -> None:
        from faster_whisper import WhisperModel

        from pipeline.speech.models import whisper_model_dir

        model = whisper_model_dir(cfg.whisper_model)
        os.environ.setdefault("HF_HUB_OFFLINE", "1")  # never reach for a model hub
        try:
            self.model = WhisperModel(
                model, device="cpu", compute_type="int8", cpu_threads=cfg.threads
            )
        except Exception as e:  # huggingface_hub raises several kinds when a name is not cached
            raise FileNotFoundError(
                f"speech.whisper_model {model!r} could not be loaded ({e}); name tiny.en or "
                "base, or give a faster-whisper model folder"
            ) from e
        self.beam_size = cfg.whisper_beam_size
        self.prompt = vocabulary_prompt() if cfg.whisper_prompt else None
        self._tokenizer = None

    def transcribe(self, audio: np.ndarray) -> str:
        return self.decode(self.encode(audio))

    def encode(self, audio: np.ndarray) -> EncodedAudio:
        """Whisper's encoder output for ``audio`` (most of the cost: decode and score reuse it)."""
        from faster_whisper.audio import pad_or_trim

        features = self.model.feature_extractor(audio.astype(np.float32))
        # The whole 30 s window, though the encoder would take the command's own frames at a
        # tenth of the cost: on development commands tiny.en then fell from 0.85 to 0.67 right
        # on clean audio and looped ("find the ball, find the ball, ...").
        frames = min(features.shape[-1] - 1, WHISPER_WINDOW_FRAMES)
        return EncodedAudio(self.model.encode(pad_or_trim(features)), frames)

    def decode(self, encoded: EncodedAudio) -> str:
        """Greedy (or beam) transcript of encoded audio, for a short command.

        No timestamps, no fallback temperatures, no context; Whisper's own no-speech gate is
        off (with one temperature it drops whole short commands from synthetic voices, and
        ``audio.check_speech`` refuses silence). A command is a dozen tokens; the token cap
        stops a hallucinated loop ("hand soap, hand soap, ...") from costing seconds.
        """
        tok = self.tokenizer
        prompt = []
        if self.prompt:
            prompt = [tok.sot_prev, *tok.encode(" " + self.prompt)]
        prompt += [*tok.sot_sequence, tok.no_timestamps]
        result = self.model.model.generate(
            encoded.features,
            [prompt],
            beam_size=self.beam_size,
            max_length=len(prompt) + MAX_COMMAND_TOKENS,
            suppress_blank=True,
            suppress_tokens=[-1],
        )[0]
        ids = [t for t in result.sequences_ids[0] if t < tok.eot]
        return tok.decode(ids).strip()

    @property
    def tokenizer(self):
        if self._tokenizer is None:
            from faster_whisper.tokenizer import Tokenizer

            m = self.model
            self._tokenizer = Tokenizer(m.hf_tokenizer, m.model.is_multilingual, "transcribe", "en")
        return self._tokenizer

    def token_count(self, text: str) -> int:
        return len(self.tokenizer.encode(" " + text))

    def sentence_logprobs(self, encoded: EncodedAudio, sentences: list[str]) -> list[float]:
        """Total log probability of each sentence on the encoded audio (forced alignment; no
        vocabulary prompt: it would bias the comparison it is asked for)."""
        tok = self.tokenizer
        start = [*tok.sot_sequence, tok.no_timestamps]
        out = []
        for sentence in sentences:
            tokens = tok.encode(" " + sentence)
            # One sentence per call: batching is slower on CPU for this model.
            probs = self.model.model.align(encoded.features, start, [tokens], [encoded.frames])[
                0
            ].text_token_probs
            out.append(float(np.sum(np.log(np.maximum(probs, 1e-12)))))
        return out

    def sentence_scores(self, audio: np.ndarray, sentences: list[tuple[str, str]]) -> list[float]:
        """Log probability of each (sentence, name) pair on ``audio`` per token of its name."""
        totals = self.sentence_logprobs(self.encode(audio), [s for s, _ in sentences])
        return [
            t / max(1, self.token_count(n)) for t, (_, n) in zip(totals, sentences, strict=True)
        ]


@dataclass(frozen=True)
class EncodedAudio:
    features: object
    """CTranslate2 encoder output (a StorageView)."""
    frames: int
    """Mel frames of the real audio (the rest of the 30 s window is padding)."""


def vocabulary_prompt() -> str:
    """A Whisper prompt listing the object names: it biases decoding toward them."""
    names = sorted({n for names in TARGET_NAMES.values() for n in names})
    return "Objects: " + ", ".join(names) + "."


@recognizer("pocketsphinx")
class PocketsphinxRecognizer:
    name = "pocketsphinx"

    def __init__(self, cfg: SpeechConfig) -> None:
        from pocketsphinx import Config, Decoder

        config = Config()
        config["loglevel"] = "FATAL"  # pocketsphinx logs every utterance to stderr otherwise
        self.decoder = Decoder(config)
        if cfg.pocketsphinx_grammar:
            # The grammar may only use words the dictionary knows; compounds such as
            # "houseplant" get the phones of their parts.
            from pipeline.speech.extract import cmudict

            for word, phones in compound_pronunciations(cmudict()).items():
                self.decoder.add_word(word, " ".join(phones), True)
            self.decoder.add_jsgf_string(
                "commands", command_grammar(GRAMMAR_PHRASINGS[cfg.grammar_phrasings])
            )
            self.decoder.activate_search("commands")

    def transcribe(self, audio: np.ndarray) -> str:
        # Dither: on digital silence (synthesised speech, gated recordings) pocketsphinx's noise
        # and cepstral-mean estimates break down and half of the clean development commands
        # came back empty; a -50 dBFS noise floor (seeded: the same audio, the same answer)
        # brought clean development accuracy from 19 to 38 of 42.
        floor = np.random.default_rng(0).standard_normal(len(audio)).astype(np.float32)
        audio = audio + POCKETSPHINX_DITHER * floor
        pcm = (np.clip(audio, -1, 1) * 32767).astype("<i2").tobytes()
        self.decoder.start_utt()
        self.decoder.process_raw(pcm, full_utt=True)
        self.decoder.end_utt()
        hyp = self.decoder.hyp()
        return hyp.hypstr if hyp is not None else ""


def command_grammar(templates: tuple[str, ...]) -> str:
    """JSGF: a command prefix, an object name, an optional ``please``.

    Prefixes are cut from ``templates`` (development phrasings only), so held-out phrasings
    test how the grammar copes with words it does not know.
    """
    prefixes = sorted({p for t in templates if (p := t.split("{}")[0].strip().lower())})
    names = sorted({n for names in TARGET_NAMES.values() for n in names})
    return (
        "#JSGF V1.0;\ngrammar commands;\n"
        "public <command> = [<prefix>] <name> [please];\n"
        f"<prefix> = {' | '.join(prefixes)};\n"
        f"<name> = {' | '.join(names)};\n"
    )


def compound_pronunciations(dictionary: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
    """Phones of vocabulary words missing from ``dictionary`` that split into two known words."""
    words = {w for names in TARGET_NAMES.values() for n in names for w in n.split()}
    out = {}
    for word in sorted(words - set(dictionary)):
        for i in range(2, len(word) - 1):
            head, tail = word[:i], word[i:]
            if head in dictionary and tail in dictionary:
                out[word] = dictionary[head] + dictionary[tail]
                break
        else:
            raise ValueError(f"pocketsphinx grammar: no pronunciation for {word!r}")
    return out
