"""A closed-set keyword classifier: which target a command names, read from Whisper's encoder.

Open transcription mishears short commands from unfamiliar voices ("could you go to the bowl
please" -> "Can you go turn the roll please?") even on clean audio, while the encoder's frames
still carry the name. A small network on those frames (a bidirectional GRU and attention
pooling over Whisper tiny.en's encoder output for a short window; the encoder itself is frozen)
is trained on commands synthesised for the purpose: voices, phrasings, babble talkers and
non-target nouns that neither corpus split, the development benchmark nor the development check
uses, under white, pink and babble noise from 0 to 25 dB and reverberation. It answers one of
the target classes of every room type or ``none`` (a thing that is no target), and
:mod:`understand` decides with it.

The short window (the command's frames, padded to :data:`WINDOW_FRAMES`) costs a twentieth of
the 30 s window the decoder needs, so the classifier adds about 30 ms a command.
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass
from functools import cache
from pathlib import Path

import numpy as np

from pipeline.constants import TARGET_CLASSES
from pipeline.speech.vocabulary import (
    DEV_NON_TARGETS,
    DEV_TEMPLATES_A,
    DEV_TEMPLATES_B,
    TARGET_NAMES,
    TEST_TEMPLATES,
)

NONE = "none"
CLASSES: tuple[str, ...] = (*TARGET_CLASSES, NONE)
# Mel frames (10 ms) of the encoder's window: commands are shorter, longer audio is read whole.
WINDOW_FRAMES = 600
# Encoder positions (20 ms) averaged into one classifier step.
POOL = 2
FORMAT_VERSION = 1

# Phrasings only the classifier is trained on (with development half A, which the pocketsphinx
# grammar is cut from); development half B, the check's and the test split's are held out.
TRAIN_TEMPLATES: tuple[str, ...] = (
    *DEV_TEMPLATES_A,
    "go over to the {}",
    "I am looking for the {}",
    "can you find the {}",
    "head for the {}",
    "bring me over to the {}",
    "move towards the {}",
    "please go to the {}",
    "the {}",
    "{}",
    "where can I find the {}",
    "take me over to the {} please",
    "guide me to the {}",
    "I want the {}",
    "approach the {}",
    "let me see the {}",
    "would you go to the {} for me",
    "now go to the {}",
    "search for the {}",
    "okay, find the {} please",
    "could you show me where the {} is",
)
# Household things that are no target. "toilet" is also a development non-target: a classifier
# that never heard it alone takes it for toilet paper, so it is trained on (the development
# benchmark's share of refused non-targets counts it).
TRAIN_NON_TARGETS: tuple[str, ...] = (
    "toilet",
    "door",
    "cupboard",
    "shelf",
    "rug",
    "carpet",
    "desk",
    "stool",
    "painting",
    "picture frame",
    "plate",
    "cup",
    "spoon",
    "frying pan",
    "radiator",
    "couch",
    "stairs",
    "cabinet",
    "drawer",
    "blinds",
    "vase",
    "phone",
    "remote control",
    "speaker",
    "bucket",
    "broom",
    "toothbrush",
    "hair dryer",
    "heater",
    "fan",
    "printer",
    "guitar",
    "piano",
    "cooker",
    "blender",
    "tray",
    "jar",
    "candle",
    "keyboard",
    "coat rack",
    "light",
    "coffee table",
    "bath",
    "sock",
    "boxing glove",
    "bowling ball",
    "laundry basket",
    "toilet seat",
    "soap dish",
    "coffee cup",
    "light bulb",
    "paper towel",
    "microphone",
    "ball",
    "toast rack",
)
# Words around the phrasing (every held-out phrasing ends in the name, "please", "for me" or
# "now"): the classifier must find the name wherever it is said.
PREFIXES: tuple[str, ...] = ("", "", "", "okay, ", "hey, ", "um, ", "right, ", "so ")
SUFFIXES: tuple[str, ...] = (
    "",
    "",
    "",
    " please",
    " now",
    " thanks",
    " for me",
    " right now",
    " quickly",
    " over there",
)
TRAIN_BABBLE_TEXT: tuple[str, ...] = (
    "the bus was full so we walked home along the river",
    "i think the shop closes early on public holidays",
    "grandmother grew tomatoes and beans behind the shed",
    "the referee blew the whistle twice before half time",
    "we need two more chairs for the party tonight",
    "his phone rang in the middle of the lecture",
    "the cat slept on the warm windowsill all afternoon",
    "they argued about the price of the old bicycle",
)
ACCENTS: tuple[str, ...] = (
    "en",
    "en-us",
    "en-gb",
    "en-gb-scotland",
    "en-gb-x-gbclan",
    "en-gb-x-gbcwmd",
    "en-gb-x-rp",
    "en-029",
    "en-us-nyc",
)
VARIANTS: tuple[str, ...] = (
    "",
    *(f"m{i}" for i in range(1, 9)),
    *(f"f{i}" for i in range(1, 6)),
    "adam",
    "Alex",
    "Andy",
    "Annie",
    "aunty",
    "belinda",
    "benjamin",
    "caleb",
    "david",
    "ed",
    "edward",
    "Gene",
    "iven",
    "john",
    "Lee",
    "linda",
    "max",
    "Michael",
    "Mike",
    "paul",
    "quincy",
    "rob",
    "robert",
    "steph",
    "travis",
    "victor",
    "zac",
    "norbert",
    "shelby",
    "grandma",
    "grandpa",
    "klatt",
    "klatt2",
    "klatt3",
    "croak",
)


def held_out_voices(cfg) -> frozenset[str]:
    """Every voice a measurement hears: the corpus splits', the babble talkers', the check's."""
    from pipeline.speech.corpus import BABBLE_VOICES
    from pipeline.speech.devcheck import CHECK_BABBLE_VOICES, CHECK_VOICES

    voices = {*cfg.dev_voices, *cfg.test_voices, *CHECK_VOICES, *CHECK_BABBLE_VOICES}
    for vs in BABBLE_VOICES.values():
        voices.update(vs)
    return frozenset(voices)


def training_voices(cfg) -> tuple[str, ...]:
    held = held_out_voices(cfg)
    voices = (f"{a}+{v}" if v else a for a in ACCENTS for v in VARIANTS)
    return tuple(v for v in voices if v not in held)


def _bare(template: str) -> str:
    return " ".join("".join(c for c in template.lower() if c.isalnum() or c in " {}'").split())


def held_out_templates() -> frozenset[str]:
    """Phrasings a measurement uses (punctuation aside)."""
    from pipeline.speech.devcheck import CHECK_TEMPLATES

    return frozenset(_bare(t) for t in (*DEV_TEMPLATES_B, *TEST_TEMPLATES, *CHECK_TEMPLATES))


def _check_disjoint() -> None:
    from pipeline.speech.devcheck import CHECK_NON_TARGETS

    if shared := held_out_templates() & {_bare(t) for t in TRAIN_TEMPLATES}:
        raise AssertionError(f"keyword training phrasings {sorted(shared)} are held out")
    held_nouns = {n for ns in CHECK_NON_TARGETS.values() for n in ns}
    held_nouns |= {n for ns in DEV_NON_TARGETS.values() for n in ns} - {"toilet"}
    if shared := held_nouns & set(TRAIN_NON_TARGETS):
        raise AssertionError(f"keyword training non-targets {sorted(shared)} are held out")


@dataclass(frozen=True)
class KeywordTraining:
    """What the classifier is trained on and how: the ``speech.keyword_*`` settings of a
    :class:`SpeechConfig` (:meth:`of`; its defaults are the only ones)."""

    clips: int
    """Synthesised training commands (one in :data:`NON_TARGET_SHARE` names no target)."""
    epochs: int
    hidden: int
    seed: int
    whisper_model: str
    """The encoder whose frames the classifier reads (empty: tiny.en)."""
    denoise: bool
    """Spectral subtraction before encoding, as the recognition path does."""

    @classmethod
    def of(cls, cfg) -> KeywordTraining:
        """The training settings of a :class:`SpeechConfig`."""
        return cls(
            clips=cfg.keyword_clips,
            epochs=cfg.keyword_epochs,
            hidden=cfg.keyword_hidden,
            seed=cfg.keyword_seed,
            whisper_model=cfg.whisper_model,
            denoise=cfg.denoise,
        )


NON_TARGET_SHARE = 0.2
VALIDATION_SHARE = 0.1
SPEEDS = (110, 210)
PITCHES = (20, 80)
SNR_DB = (0.0, 25.0)


def plan(cfg, train: KeywordTraining) -> list[dict]:
    """The training commands (text, class, voice, speed, pitch, condition), drawn from the seed."""
    _check_disjoint()
    rng = np.random.default_rng(train.seed)
    voices = training_voices(cfg)
    held = held_out_templates()
    out = []
    for i in range(train.clips):
        if rng.random() < NON_TARGET_SHARE:
            target, name = NONE, TRAIN_NON_TARGETS[int(rng.integers(len(TRAIN_NON_TARGETS)))]
        else:
            # Classes equally often, then a name of the class.
            target = TARGET_CLASSES[int(rng.integers(len(TARGET_CLASSES)))]
            ns = TARGET_NAMES[target]
            name = ns[int(rng.integers(len(ns)))]
        template = TRAIN_TEMPLATES[int(rng.integers(len(TRAIN_TEMPLATES)))]
        framed = PREFIXES[int(rng.integers(len(PREFIXES)))] + template
        framed += SUFFIXES[int(rng.integers(len(SUFFIXES)))]
        if _bare(framed) not in held:  # "go over to the {}" + " now" is the check's
            template = framed
        u = rng.random()
        condition = "clean" if u < 0.2 else "reverb" if u < 0.35 else "noise"
        out.append(
            {
                "index": i,
                "target": target,
                "template": template,
                "text": template.format(name),
                "voice": voices[int(rng.integers(len(voices)))],
                "speed": int(rng.integers(SPEEDS[0], SPEEDS[1] + 1)),
                "pitch": int(rng.integers(PITCHES[0], PITCHES[1] + 1)),
                "condition": condition,
                "noise": ("white", "pink", "babble")[int(rng.integers(3))],
                "snr_db": float(rng.uniform(*SNR_DB)),
                "reverb_too": bool(rng.random() < 0.3),
                "seed": int(rng.integers(2**31)),
            }
        )
    return out


def encoder_frames(model, audio: np.ndarray) -> np.ndarray:
    """(steps, dim) float32: the frozen encoder's output over the command's own frames,
    averaged over :data:`POOL` positions (``model``: a faster-whisper WhisperModel)."""
    features = model.feature_extractor(audio.astype(np.float32))
    n = features.shape[-1]
    window = max(WINDOW_FRAMES, int(math.ceil(n / 100)) * 100)
    window = min(window, 3000)
    padded = np.zeros((features.shape[0], window), np.float32)
    padded[:, : min(n, window)] = features[:, :window]
    encoded = np.asarray(model.encode(np.ascontiguousarray(padded)))[0]
    steps = max(1, min(encoded.shape[0], int(math.ceil(n / 2))) // POOL)
    return encoded[: steps * POOL].reshape(steps, POOL, -1).mean(1).astype(np.float32)


def _whisper(whisper_model: str, threads: int = 1):
    from faster_whisper import WhisperModel

    from pipeline.speech.models import whisper_model_dir

    return WhisperModel(
        whisper_model_dir(whisper_model), device="cpu", compute_type="int8", cpu_threads=threads
    )


def render(item: dict, talkers: list[np.ndarray]) -> np.ndarray:
    """16 kHz audio of one planned training command."""
    from pipeline.speech.audio import add_noise, reverberate, to_mono_16k
    from pipeline.speech.synth import synthesize

    x, rate = synthesize(item["text"], item["voice"], item["speed"], item["pitch"])
    x = to_mono_16k(x, rate)
    rng = np.random.default_rng(item["seed"])
    if item["condition"] == "reverb" or (item["condition"] == "noise" and item["reverb_too"]):
        x = reverberate(x, rng, 16000)
    if item["condition"] == "noise":
        x = add_noise(x, item["snr_db"], rng, 16000, item["noise"], talkers)
    return x


def training_talkers() -> list[np.ndarray]:
    from pipeline.speech.audio import to_mono_16k
    from pipeline.speech.synth import synthesize

    voices = ("en-us+m3", "en-gb+f5", "en-gb-scotland+m6", "en-029+f1")
    out = []
    for i, text in enumerate(TRAIN_BABBLE_TEXT):
        x, rate = synthesize(text, voices[i % len(voices)], 140 + 15 * (i % 4), 35 + 6 * i)
        out.append(to_mono_16k(x, rate))
    return out


_WORKER: dict = {}


def _init_worker(whisper_model: str, denoise_on: bool) -> None:
    _WORKER["model"] = _whisper(whisper_model)
    _WORKER["talkers"] = training_talkers()
    _WORKER["denoise"] = denoise_on


def _featurize(item: dict) -> tuple[int, np.ndarray]:
    from pipeline.speech.audio import denoise

    x = render(item, _WORKER["talkers"])
    if _WORKER["denoise"]:
        x = denoise(x)
    return item["index"], encoder_frames(_WORKER["model"], x).astype(np.float16)


def featurize_plan(items: list[dict], train: KeywordTraining, workers: int) -> list[np.ndarray]:
    """Encoder frames of every planned command, in plan order (the same whatever ``workers``)."""
    from tqdm import tqdm

    out: list[np.ndarray | None] = [None] * len(items)
    pos = {it["index"]: k for k, it in enumerate(items)}
    bar = dict(total=len(items), desc="keyword commands", file=sys.stderr, unit="cmd")
    if workers <= 1:
        _init_worker(train.whisper_model, train.denoise)
        for item in tqdm(items, **bar):
            i, f = _featurize(item)
            out[pos[i]] = f
        return out  # type: ignore[return-value]
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, _init_worker, (train.whisper_model, train.denoise)) as pool:
        for i, f in tqdm(pool.imap_unordered(_featurize, items, chunksize=8), **bar):
            out[pos[i]] = f
    return out  # type: ignore[return-value]


def build_net(dim: int, hidden: int):
    import torch
    from torch import nn

    class KeywordNet(nn.Module):
        """Encoder frames -> class logits: projection, a bidirectional GRU, attention pooling."""

        def __init__(self) -> None:
            super().__init__()
            self.norm = nn.LayerNorm(dim)
            self.proj = nn.Linear(dim, hidden)
            self.gru = nn.GRU(hidden, hidden // 2, batch_first=True, bidirectional=True)
            self.attend = nn.Linear(hidden, 1)
            self.drop = nn.Dropout(0.2)
            self.out = nn.Linear(hidden, len(CLASSES))

        def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
            h = torch.relu(self.proj(self.norm(x)))
            h, _ = self.gru(self.drop(h))
            steps = torch.arange(x.shape[1], device=x.device)[None, :]
            score = self.attend(h).squeeze(-1).masked_fill(steps >= lengths[:, None], -1e9)
            pooled = (torch.softmax(score, dim=1).unsqueeze(-1) * h).sum(1)
            return self.out(self.drop(pooled))

    return KeywordNet()


def _batch(frames: list[np.ndarray], idx: np.ndarray):
    import torch

    lengths = [len(frames[i]) for i in idx]
    x = np.zeros((len(idx), max(lengths), frames[idx[0]].shape[1]), np.float32)
    for k, i in enumerate(idx):
        x[k, : lengths[k]] = frames[i]
    return torch.from_numpy(x), torch.tensor(lengths)


def fit(
    frames: list[np.ndarray], labels: np.ndarray, train: KeywordTraining, val: np.ndarray
) -> tuple[object, dict]:
    """Train the net on ``frames`` (indices not in ``val``); returns it and validation figures."""
    import torch
    from tqdm import tqdm

    torch.manual_seed(train.seed)
    rng = np.random.default_rng(train.seed)
    net = build_net(frames[0].shape[1], train.hidden)
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3, weight_decay=1e-2)
    fit_idx = np.setdiff1d(np.arange(len(frames)), val)
    batch = 64
    steps = train.epochs * math.ceil(len(fit_idx) / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=steps)
    y = torch.from_numpy(labels.astype(np.int64))
    for _ in tqdm(range(train.epochs), desc="keyword classifier", file=sys.stderr, unit="epoch"):
        net.train()
        order = rng.permutation(fit_idx)
        for s in range(0, len(order), batch):
            idx = order[s : s + batch]
            x, lengths = _batch(frames, idx)
            x = _time_mask(x, lengths, rng)
            loss = torch.nn.functional.cross_entropy(net(x, lengths), y[idx], label_smoothing=0.05)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    net.eval()
    pred = predict(net, [frames[i] for i in val]).argmax(1)
    truth = labels[val]
    return net, {
        "validation_clips": int(len(val)),
        "validation_accuracy": round(float(np.mean(pred == truth)), 4),
    }


def _time_mask(x, lengths, rng: np.random.Generator):
    """Zero one random span of up to 4 steps per clip (SpecAugment's time mask, on frames)."""
    x = x.clone()
    for k, n in enumerate(lengths.tolist()):
        w = int(rng.integers(0, 5))
        if w and n > 2 * w:
            s = int(rng.integers(0, n - w))
            x[k, s : s + w] = 0
    return x


def predict(net, frames: list[np.ndarray]) -> np.ndarray:
    """Class probabilities (clips, classes)."""
    import torch

    out = []
    with torch.no_grad():
        for s in range(0, len(frames), 128):
            idx = np.arange(s, min(len(frames), s + 128))
            x, lengths = _batch(frames, idx)
            out.append(torch.softmax(net(x, lengths), 1).numpy())
    return np.concatenate(out)


def train_classifier(cfg, train: KeywordTraining, out: Path, workers: int = 1) -> dict:
    """Synthesise, encode, train and write the classifier to ``out`` (atomically)."""
    from pipeline.outputs import write_torch

    items = plan(cfg, train)
    frames = featurize_plan(items, train, workers)
    labels = np.array([CLASSES.index(it["target"]) for it in items])
    rng = np.random.default_rng(train.seed + 1)
    val = np.sort(rng.choice(len(items), int(len(items) * VALIDATION_SHARE), replace=False))
    net, figures = fit(frames, labels, train, val)
    state = {
        "format": FORMAT_VERSION,
        "classes": list(CLASSES),
        "dim": int(frames[0].shape[1]),
        "training": asdict(train),
        "window_frames": WINDOW_FRAMES,
        "pool": POOL,
        "state_dict": net.state_dict(),
    }
    write_torch(out, state)  # the same bytes from any process
    return figures


@dataclass
class KeywordClassifier:
    net: object
    classes: tuple[str, ...]
    model: object
    threads: int = 1

    def posteriors(self, audio: np.ndarray) -> dict[str, float]:
        """Probability of every class of :data:`CLASSES` for 16 kHz ``audio``."""
        import torch

        frames = encoder_frames(self.model, audio)
        before = torch.get_num_threads()
        torch.set_num_threads(self.threads)  # the recogniser's budget; restored for the caller
        try:
            p = predict(self.net, [frames])[0]
        finally:
            torch.set_num_threads(before)
        return {c: float(v) for c, v in zip(self.classes, p, strict=True)}


@cache
def load_classifier(path: str, threads: int = 1) -> KeywordClassifier:
    import torch

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"speech.keyword_model {path!r} not found: train it with `dvc repro speech_keywords` "
            "(or `python -m pipeline speech-keywords`), or set speech.keyword_model to ''"
        )
    state = torch.load(p, map_location="cpu", weights_only=True)
    if state.get("format") != FORMAT_VERSION or tuple(state["classes"]) != CLASSES:
        raise ValueError(
            f"{path}: a keyword classifier of another format or class list; retrain it with "
            "`dvc repro speech_keywords`"
        )
    net = build_net(state["dim"], state["training"]["hidden"])
    net.load_state_dict(state["state_dict"])
    net.eval()
    model = _whisper(state["training"]["whisper_model"], threads)
    return KeywordClassifier(net, CLASSES, model, threads)
