"""``python -m pipeline bench speech``: accuracy, refusals, wrong targets and latency on
development commands.

The commands are synthesised on the fly from the development side only (``DEV_TEMPLATES``,
``speech.dev_voices``, the development babble talkers, :data:`DEV_NON_TARGETS`), so nothing is
tuned on the test split. Every command is heard clean and under every noise condition of the
profile (``speech.noises`` x ``speech.snrs_db``, reverberation); commands naming a thing that is
not a target of the room type must be refused. ``--quick``: one command per target, the lowest
SNR only.
"""

from __future__ import annotations

import contextlib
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
from pipeline.speech.synth import synthesize
from pipeline.speech.vocabulary import DEV_NON_TARGETS, DEV_TEMPLATES, TARGET_NAMES

NON_TARGET = "none"
BENCH_SEED = 20240


def dev_commands(cfg: SpeechConfig, per_target: int) -> list[dict]:
    """(room type, target or ``none``, text, voice, speed, pitch) of the development commands."""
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
            template = DEV_TEMPLATES[int(rng.integers(len(DEV_TEMPLATES)))]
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


@benchmark("speech")
def bench_speech(args) -> dict:
    """Development accuracy / refusal / wrong-target rate per noise condition, and latency."""
    from pipeline.speech.understand import understand_audio

    cfg = speech_config(load_config(args.profile, args.params))
    conds = conditions(cfg)
    if args.quick:
        low = min(cfg.snrs_db) if cfg.snrs_db else None
        conds = [c for c in conds if c[1] in (None, low)]
    commands = dev_commands(cfg, 1 if args.quick else 2)
    talkers = babble_talkers("dev")
    rng = np.random.default_rng(BENCH_SEED + 1)
    figures: dict = {"threads": cfg.threads, "commands": len(commands), "data": "dev (synthesised)"}
    for backend in cfg.backends:
        warm = to_mono_16k(*_frames(synthesize("go to the fridge")))
        with contextlib.suppress(ValueError):  # load the model, WordNet and the CMU dictionary
            understand_audio(warm, cfg, None, backend)
        by: dict[str, list] = defaultdict(list)
        # Wall time depends on what else runs on the machine; CPU time of this one-thread
        # process is what a command costs on one free core.
        seconds, cpu_seconds = [], []
        jobs = [
            (c, k) for c in commands for k in (conds if c["target"] != NON_TARGET else conds[:2])
        ]
        clean_cache: dict[int, tuple] = {}
        for c, (kind, snr) in tqdm(jobs, desc=f"bench speech {backend}", file=sys.stderr):
            key = id(c)
            if key not in clean_cache:
                clean_cache[key] = synthesize(c["text"], c["voice"], c["speed"], c["pitch"])
            clean, rate = clean_cache[key]
            x = to_mono_16k(degrade(clean, rate, kind, snr, rng, talkers)[:, None], rate)
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                predicted = understand_audio(x, cfg, c["room_type"], backend)[1].target
            except ValueError:
                predicted = NON_TARGET
            seconds.append(time.perf_counter() - t0)
            cpu_seconds.append(time.process_time() - c0)
            group = "non_target" if c["target"] == NON_TARGET else condition_name(kind, snr)
            by[group].append((c["target"], predicted))
        figures[backend] = {
            "by_condition": {k: score(v) for k, v in by.items() if k != "non_target"},
            "targets": score([r for k, v in by.items() if k != "non_target" for r in v]),
            "non_target_refused": score(by["non_target"])["refusal_rate"],
            "seconds_per_command_mean": round(float(np.mean(seconds)), 4),
            "seconds_per_command_p95": round(float(np.percentile(seconds, 95)), 4),
            "cpu_seconds_per_command_mean": round(float(np.mean(cpu_seconds)), 4),
            "cpu_seconds_per_command_p95": round(float(np.percentile(cpu_seconds, 95)), 4),
        }
        for k, v in figures[backend]["by_condition"].items():
            print(
                f"{backend} {k}: accuracy {v['accuracy']:.3f}, refused {v['refusal_rate']:.3f}, "
                f"wrong {v['wrong_rate']:.3f} ({v['clips']} clips)",
                flush=True,
            )
        print(
            f"{backend}: non-targets refused {figures[backend]['non_target_refused']:.3f}; "
            f"{np.mean(seconds):.3f} s per command ({np.mean(cpu_seconds):.3f} s of CPU)",
            flush=True,
        )
    return figures


def _frames(pair):
    x, rate = pair
    return x[:, None], rate
