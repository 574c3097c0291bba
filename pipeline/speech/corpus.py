"""The spoken-command corpus: WAV + transcript + target, split by phrasing and voice.

For every (room type, target) of the profile, ``dev_per_target`` and ``test_per_target`` clean
commands are drawn: a template of the split, one of the target's names (cycled, so every name
people use is spoken), a voice of the split, a speed and a pitch. Each clean clip is also stored
with every noise of ``noises`` (white, pink, babble: several espeak-ng talkers reading the
split's own babble sentences) at every ``snrs_db``, and with mild reverberation when
``reverb`` is set. Layout under the corpus folder::

    manifest.jsonl        one row per clip (see ``ClipRow``)
    provenance.json
    dev/*.wav, test/*.wav 16-bit mono at espeak-ng's rate (recognisers resample)
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.constants import TARGETS
from pipeline.outputs import clean_stale_temporaries, replace, temporary_path
from pipeline.speech.audio import add_noise, reverberate, write_wav
from pipeline.speech.config import SpeechConfig
from pipeline.speech.synth import synthesize
from pipeline.speech.vocabulary import TARGET_NAMES, TEMPLATES, WRITTEN_FORM

MANIFEST = "manifest.jsonl"
CLEAN = "clean"
REVERB = "reverb"
# What the babble talkers say, per split (no sentence and no talker voice shared between them).
BABBLE_TEXT = {
    "dev": (
        "the meeting moved to thursday afternoon because the room was booked",
        "she said the train was late again and nobody knew why",
        "we should paint the fence before the weather turns cold",
        "my brother keeps three goats and a very old donkey",
        "turn left at the bakery and walk past the library",
        "the match ended in a draw after extra time",
    ),
    "test": (
        "he forgot his umbrella at the station last monday",
        "the soup needs more salt and a little pepper",
        "our neighbours are moving to the coast next spring",
        "the museum opens at nine and closes at five",
        "they watched the parade from the balcony upstairs",
        "please remember to water the garden on sunday",
    ),
}
BABBLE_VOICES = {
    "dev": ("en-us+m7", "en-gb+f4", "en-029+m1"),
    "test": ("en-gb-x-rp+f2", "en-us-nyc+m4", "en+m5"),
}


@dataclass(frozen=True)
class ClipRow:
    """One clip of the corpus."""

    id: str
    split: str
    path: str
    """Relative to the corpus folder."""
    room_type: str
    target: str
    transcript: str
    """What was said, as it would be written (``TV`` rather than espeak-ng's ``tv``)."""
    name: str
    template: str
    voice: str
    speed: int
    pitch: int
    noise: str
    """``clean``, ``KIND_snrN`` (noise kind at N dB) or ``reverb``."""


def condition_name(kind: str | None = None, snr_db: float | None = None) -> str:
    if kind is None:
        return CLEAN
    return kind if snr_db is None else f"{kind}_snr{snr_db:g}"


def conditions(cfg: SpeechConfig) -> list[tuple[str | None, float | None]]:
    """(noise kind, SNR) of every stored version of a clean clip, clean first."""
    out: list[tuple[str | None, float | None]] = [(None, None)]
    out += [(kind, snr) for kind in cfg.noises for snr in cfg.snrs_db]
    return out + ([(REVERB, None)] if cfg.reverb else [])


def babble_talkers(split: str) -> list[np.ndarray]:
    """The split's babble talkers at espeak-ng's rate (one clip per sentence)."""
    voices = BABBLE_VOICES[split]
    return [
        synthesize(text, voices[i % len(voices)], 150 + 10 * (i % 3), 40 + 5 * i)[0]
        for i, text in enumerate(BABBLE_TEXT[split])
    ]


def degrade(
    clean: np.ndarray,
    rate: int,
    kind: str | None,
    snr_db: float | None,
    rng: np.random.Generator,
    talkers: list[np.ndarray],
) -> np.ndarray:
    """``clean`` under one condition of :func:`conditions`."""
    if kind is None:
        return clean
    if kind == REVERB:
        return reverberate(clean, rng, rate)
    return add_noise(clean, snr_db, rng, rate, kind, talkers)


def plan(cfg: SpeechConfig) -> list[dict]:
    """The clean commands to synthesise, drawn with the config's seed (no audio yet)."""
    rng = np.random.default_rng(cfg.seed)
    voices = {"dev": cfg.dev_voices, "test": cfg.test_voices}
    counts = {"dev": cfg.dev_per_target, "test": cfg.test_per_target}
    out = []
    for split in ("dev", "test"):
        templates = TEMPLATES[split]
        for room_type in cfg.room_types:
            for target in TARGETS[room_type]:
                names = TARGET_NAMES[target]
                offset = int(rng.integers(len(names)))
                for i in range(counts[split]):
                    name = names[(offset + i) % len(names)]
                    template = templates[int(rng.integers(len(templates)))]
                    out.append(
                        {
                            "id": f"{split}_{room_type}_{target}_{i:03d}",
                            "split": split,
                            "room_type": room_type,
                            "target": target,
                            "name": name,
                            "template": template,
                            "spoken": template.format(name),
                            "transcript": template.format(WRITTEN_FORM.get(name, name)),
                            "voice": voices[split][int(rng.integers(len(voices[split])))],
                            "speed": int(rng.choice(cfg.speeds)),
                            "pitch": int(rng.choice(cfg.pitches)),
                            "noise_seed": int(rng.integers(2**31)),
                        }
                    )
    return out


def build_corpus(cfg: SpeechConfig, out_dir: Path) -> list[ClipRow]:
    """Synthesise the corpus into ``out_dir`` (replacing what was there) and return its rows."""
    out_dir = Path(out_dir)
    clean_stale_temporaries(out_dir)
    tmp = temporary_path(out_dir)  # unique per process: a second writer never shares it
    shutil.rmtree(tmp, ignore_errors=True)
    for split in ("dev", "test"):
        (tmp / split).mkdir(parents=True)
    rows: list[ClipRow] = []
    talkers = {split: babble_talkers(split) for split in ("dev", "test")}
    for item in tqdm(plan(cfg), desc="speech corpus", file=sys.stderr, unit="cmd"):
        clean, rate = synthesize(item["spoken"], item["voice"], item["speed"], item["pitch"])
        rng = np.random.default_rng(item["noise_seed"])
        for kind, snr in conditions(cfg):
            x = degrade(clean, rate, kind, snr, rng, talkers[item["split"]])
            cid = f"{item['id']}_{condition_name(kind, snr)}"
            rel = f"{item['split']}/{cid}.wav"
            write_wav(tmp / rel, x, rate)
            rows.append(
                ClipRow(
                    id=cid,
                    split=item["split"],
                    path=rel,
                    room_type=item["room_type"],
                    target=item["target"],
                    transcript=item["transcript"],
                    name=item["name"],
                    template=item["template"],
                    voice=item["voice"],
                    speed=item["speed"],
                    pitch=item["pitch"],
                    noise=condition_name(kind, snr),
                )
            )
    with (tmp / MANIFEST).open("w") as f:
        for r in rows:
            f.write(json.dumps(asdict(r)) + "\n")
    replace(tmp, out_dir)
    return rows


def read_manifest(corpus_dir: Path) -> list[ClipRow]:
    path = Path(corpus_dir) / MANIFEST
    if not path.exists():
        raise FileNotFoundError(
            f"{path} not found: build the corpus with `python -m pipeline speech`"
        )
    with path.open() as f:
        return [ClipRow(**json.loads(line)) for line in f if line.strip()]
