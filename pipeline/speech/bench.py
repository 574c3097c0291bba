"""``python -m pipeline bench speech``: accuracy, refusals, wrong targets and latency on
held-out development commands, with each lever of the recogniser on and off side by side.

Honest development figures need phrasings that nothing was built from: the development
phrasings are split in two halves (:data:`DEV_TEMPLATES_A`, :data:`DEV_TEMPLATES_B`). The
pocketsphinx grammar is cut from half A here (``speech.grammar_phrasings: dev_a``) and every
command is phrased from half B, in the development voices and babble talkers, plus
:data:`DEV_NON_TARGETS`, which must be refused. The test split is never touched. Every command
is heard clean and under every noise condition of the profile (``speech.noises`` x
``speech.snrs_db``, reverberation); each variant (Whisper with ``speech.denoise`` on / off and
``speech.second_opinion`` pocketsphinx / none, and pocketsphinx alone) hears the same noisy
audio, so the differences are the levers', not the noise draws'. The configured pipeline and
the other Whisper model (tiny.en / base) are also measured on a second held-out check
(:mod:`devcheck`: phrasings, voices and babble of neither corpus split, plus negated and
two-choice commands), which nothing is tuned on. ``--quick``: one command per target, the
lowest SNR only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections import defaultdict

import numpy as np
from tqdm import tqdm

from pipeline.bench import benchmark
from pipeline.config import load_config
from pipeline.constants import TARGETS
from pipeline.speech.audio import to_mono_16k
from pipeline.speech.config import SpeechConfig, speech_config
from pipeline.speech.corpus import babble_talkers, condition_name, conditions, degrade
from pipeline.speech.devcheck import CHECK_SEED, check_commands, check_talkers
from pipeline.speech.models import DEFAULT_WHISPER_MODEL, WHISPER_MODELS
from pipeline.speech.synth import synthesize
from pipeline.speech.vocabulary import DEV_NON_TARGETS, DEV_TEMPLATES_B, TARGET_NAMES

NON_TARGET = "none"
TARGET_KIND, NON_TARGET_KIND, COMPOSED_KIND = "target", "non_target", "composed"
BENCH_SEED = 20240


def dev_commands(
    cfg: SpeechConfig, per_target: int, templates: tuple[str, ...] = DEV_TEMPLATES_B
) -> list[dict]:
    """(room type, target or ``none``, text, voice, speed, pitch) of development commands
    phrased from ``templates``."""
    rng = np.random.default_rng(BENCH_SEED)
    out = []
    for room_type in cfg.room_types:
        picks = [
            (t, TARGET_NAMES[t][(k + i) % len(TARGET_NAMES[t])])
            for i, t in enumerate(TARGETS[room_type])
            for k in range(per_target)
        ]
        picks += [(NON_TARGET, n) for n in DEV_NON_TARGETS[room_type]]
        for target, name in picks:
            template = templates[int(rng.integers(len(templates)))]
            out.append(
                {
                    "room_type": room_type,
                    "target": target,
                    "text": template.format(name),
                    "voice": cfg.dev_voices[int(rng.integers(len(cfg.dev_voices)))],
                    "speed": int(rng.choice(cfg.speeds)),
                    "pitch": int(rng.choice(cfg.pitches)),
                }
            )
    return out


def score(results: list[tuple[str, str]]) -> dict:
    """Accuracy, refusal and wrong-target rates of (target, predicted) pairs."""
    n = len(results)
    right = sum(t == p for t, p in results)
    refused = sum(p == NON_TARGET for _, p in results)
    return {
        "clips": n,
        "accuracy": round(right / n, 4),
        "refusal_rate": round(refused / n, 4),
        "wrong_rate": round((n - right - refused) / n, 4),
    }


def lever_variants(cfg: SpeechConfig) -> dict[str, tuple[str, SpeechConfig]]:
    """Name -> (backend, config) of every variant the bench compares; grammars from half A.

    Whisper with ``speech.denoise`` and ``speech.second_opinion`` on and off, without the
    keyword classifier (where one is configured), the other Whisper model at the configured
    levers, and pocketsphinx alone."""
    base = dataclasses.replace(cfg, grammar_phrasings="dev_a")
    model = cfg.whisper_model or DEFAULT_WHISPER_MODEL
    out = {}
    for denoise in (True, False):
        for second in ("pocketsphinx", ""):
            name = f"whisper {model} denoise={'on' if denoise else 'off'} second={second or 'none'}"
            out[name] = (
                "whisper",
                dataclasses.replace(base, denoise=denoise, second_opinion=second),
            )
    if cfg.keyword_model:
        out[f"whisper {model} keywords=off"] = (
            "whisper",
            dataclasses.replace(base, keyword_model=""),
        )
    for other in WHISPER_MODELS:
        if other != model:
            out[f"whisper {other} as configured"] = (
                "whisper",
                dataclasses.replace(base, whisper_model=other),
            )
    for denoise in (True, False):
        name = f"pocketsphinx denoise={'on' if denoise else 'off'}"
        out[name] = ("pocketsphinx", dataclasses.replace(base, denoise=denoise, second_opinion=""))
    return out


def configured_variant(variants: dict) -> str:
    """The variant that runs as params.yaml says (denoise and second opinion as configured)."""
    return next(iter(variants))


def measure(
    commands: list[dict],
    conds: list,
    talkers: list[np.ndarray],
    variants: dict[str, tuple[str, SpeechConfig]],
    seed: int,
    desc: str,
) -> dict:
    """Every variant on every command under every condition (the same noisy audio for all):
    rates per condition, over all target commands, of negated / two-choice commands and the
    share of non-target commands refused, and CPU seconds per command."""
    from pipeline.speech.understand import understand_audio

    rng = np.random.default_rng(seed)
    by: dict[str, dict[str, list]] = {v: defaultdict(list) for v in variants}
    # Wall time depends on what else runs on the machine; CPU time of this one-thread
    # process is what a command costs on one free core.
    cpu_seconds: dict[str, list[float]] = {v: [] for v in variants}
    jobs = []
    for c in commands:
        kind = c.get("kind", NON_TARGET_KIND if c["target"] == NON_TARGET else TARGET_KIND)
        # Commands that are not one plain target: clean and the first noise condition.
        jobs += [(c, kind, k) for k in (conds if kind == TARGET_KIND else conds[:2])]
    clean_cache: dict[int, tuple] = {}
    for c, kind, (noise, snr) in tqdm(jobs, desc=desc, file=sys.stderr):
        key = id(c)
        if key not in clean_cache:
            clean_cache[key] = synthesize(c["text"], c["voice"], c["speed"], c["pitch"])
        clean, rate = clean_cache[key]
        x = to_mono_16k(degrade(clean, rate, noise, snr, rng, talkers)[:, None], rate)
        group = kind if kind != TARGET_KIND else condition_name(noise, snr)
        for name, (backend, vcfg) in variants.items():
            c0 = time.process_time()
            try:
                predicted = understand_audio(x, vcfg, c["room_type"], backend)[1].target
            except ValueError:
                predicted = NON_TARGET
            cpu_seconds[name].append(time.process_time() - c0)
            by[name][group].append((c["target"], predicted))
    out = {}
    for name in variants:
        groups = by[name]
        plain = {k: v for k, v in groups.items() if k not in (NON_TARGET_KIND, COMPOSED_KIND)}
        out[name] = {
            "by_condition": {k: score(v) for k, v in plain.items()},
            "targets": score([r for v in plain.values() for r in v]),
            "non_target_refused": score(groups[NON_TARGET_KIND])["refusal_rate"],
            "cpu_seconds_per_command_mean": round(float(np.mean(cpu_seconds[name])), 4),
            "cpu_seconds_per_command_p95": round(float(np.percentile(cpu_seconds[name], 95)), 4),
        }
        if groups.get(COMPOSED_KIND):
            out[name]["composed"] = score(groups[COMPOSED_KIND])
    return out


@benchmark("speech")
def bench_speech(args) -> dict:
    """Accuracy / refusal / wrong-target rate per noise condition and latency, for every lever
    variant on development half B, and for the configured pipeline and the other Whisper model
    on the second held-out check (:mod:`devcheck`)."""
    from pipeline.speech.understand import understand_audio

    cfg = speech_config(load_config(args.profile, args.params))
    conds = conditions(cfg)
    if args.quick:
        low = min(cfg.snrs_db) if cfg.snrs_db else None
        conds = [c for c in conds if c[1] in (None, low)]
    per_target = 1 if args.quick else 2
    commands = dev_commands(cfg, per_target)
    variants = lever_variants(cfg)
    warm = to_mono_16k(*_frames(synthesize("go to the fridge")))
    for backend, vcfg in variants.values():
        with contextlib.suppress(ValueError):  # load the models, WordNet and the CMU dictionary
            understand_audio(warm, vcfg, None, backend)
    figures: dict = {
        "threads": cfg.threads,
        "commands": len(commands),
        "data": "dev half B (synthesised); grammar from dev half A",
        "variants": measure(
            commands, conds, babble_talkers("dev"), variants, BENCH_SEED + 1, "bench dev B"
        ),
    }
    _print_table("development half B", figures["variants"])
    check = check_commands(cfg, per_target)
    configured = configured_variant(variants)
    chosen = {n: v for n, v in variants.items() if n == configured or "as configured" in n}
    figures["check"] = {
        "commands": len(check),
        "data": "held-out check: phrasings, voices, speeds and babble of neither corpus split",
        "variants": measure(check, conds, check_talkers(), chosen, CHECK_SEED + 1, "bench check"),
    }
    _print_table("held-out check", figures["check"]["variants"])
    return figures


def _print_table(title: str, variants: dict) -> None:
    """accuracy/refused/wrong per condition (rows) and variant (columns)."""
    names = list(variants)
    conds = list(next(iter(variants.values()))["by_condition"])
    print(f"{title}: accuracy / refused / wrong per condition")
    for i, name in enumerate(names):
        print(f"  [{i}] {name}")
    print(f"{'condition':<14}" + "".join(f"{f'[{i}]':>18}" for i in range(len(names))))
    rows = [(k, [variants[n]["by_condition"][k] for n in names]) for k in conds]
    rows.append(("all targets", [variants[n]["targets"] for n in names]))
    if all("composed" in variants[n] for n in names):
        rows.append(("negation/or", [variants[n]["composed"] for n in names]))
    for k, cells in rows:
        text = "".join(
            f"{v['accuracy']:>6.2f}/{v['refusal_rate']:.2f}/{v['wrong_rate']:.2f}" for v in cells
        )
        print(f"{k:<14}{text}", flush=True)
    print(
        f"{'non-targets':<14}"
        + "".join(
            f"{'refused ' + format(variants[n]['non_target_refused'], '.2f'):>18}" for n in names
        )
    )
    print(
        f"{'cpu s/command':<14}"
        + "".join(f"{variants[n]['cpu_seconds_per_command_mean']:>18.3f}" for n in names),
        flush=True,
    )


def _frames(pair):
    x, rate = pair
    return x[:, None], rate
