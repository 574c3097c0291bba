"""Speech synthesis with espeak-ng (the corpus's speakers and ``say``)."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np

from pipeline.speech.audio import decode_wav


def espeak_available() -> bool:
    return shutil.which("espeak-ng") is not None


def synthesize(
    text: str, voice: str = "en-us", speed: int = 160, pitch: int = 50
) -> tuple[np.ndarray, int]:
    """Mono float32 samples and their rate (espeak-ng's 22050 Hz) for ``text``."""
    if not espeak_available():
        raise FileNotFoundError(
            "espeak-ng not found: run scripts/setup.sh (apt-get install espeak-ng)"
        )
    if not text.strip():
        raise ValueError("nothing to say: empty text")
    proc = subprocess.run(
        ["espeak-ng", "-v", voice, "-s", str(speed), "-p", str(pitch), "--stdout", text],
        capture_output=True,
        timeout=60,
    )
    if proc.returncode != 0 or not proc.stdout:
        raise ValueError(f"espeak-ng failed for voice {voice!r}: {proc.stderr.decode().strip()}")
    # espeak-ng streams a WAV header with unknown sizes; patch them so the wave module reads it.
    data = bytearray(proc.stdout)
    data[4:8] = (len(data) - 8).to_bytes(4, "little")
    data[40:44] = (len(data) - 44).to_bytes(4, "little")
    samples, rate = decode_wav(bytes(data), "espeak-ng output")
    return samples[:, 0], rate
