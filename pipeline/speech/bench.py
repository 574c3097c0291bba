"""``python -m pipeline bench speech``: seconds per command for each recogniser."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.bench import benchmark
from pipeline.config import load_config
from pipeline.speech.audio import write_wav
from pipeline.speech.config import speech_config
from pipeline.speech.synth import synthesize

COMMANDS = (
    ("go to the fridge", "kitchen"),
    ("can you take me to the television", "living_room"),
    ("I'd like to see the alarm clock", "bedroom"),
    ("please find the toilet roll for me", "bathroom"),
    ("head towards the coffee machine", "kitchen"),
)


@benchmark("speech")
def bench_speech(args) -> dict:
    """Audio check + recognition + extraction per command (models loaded beforehand)."""
    from pipeline.speech.evaluate import understand, warm_up

    cfg = speech_config(load_config(args.profile, args.params))
    repeats = 1 if args.quick else 3
    figures: dict = {"threads": cfg.threads, "commands": len(COMMANDS), "repeats": repeats}
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i, (text, _) in enumerate(COMMANDS):
            x, rate = synthesize(text, voice="en-gb-x-rp")
            paths.append(Path(tmp) / f"{i}.wav")
            write_wav(paths[-1], x, rate)
        for backend in cfg.backends:
            warm_up(cfg, backend, Path(tmp))
            seconds, correct = [], 0
            for _ in range(repeats):
                for path, (_, room_type) in zip(paths, COMMANDS, strict=True):
                    t0 = time.perf_counter()
                    try:
                        understand(path, cfg, room_type, backend)
                        correct += 1
                    except ValueError:
                        pass
                    seconds.append(time.perf_counter() - t0)
            figures[backend] = {
                "seconds_per_command_mean": round(float(np.mean(seconds)), 4),
                "seconds_per_command_max": round(float(np.max(seconds)), 4),
                "understood": correct,
            }
            print(f"{backend}: {np.mean(seconds):.3f} s per command", flush=True)
    return figures
