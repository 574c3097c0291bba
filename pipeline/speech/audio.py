"""Reading, checking and degrading audio: every recogniser gets 16 kHz mono float32.

Only PCM WAV is accepted (read with the standard library); anything else gets a clear error
rather than a decoder's guess. Resampling is a windowed-sinc low-pass then linear interpolation,
which is plenty for speech recognition and needs nothing beyond numpy.
"""

from __future__ import annotations

import io
import wave
from pathlib import Path

import numpy as np

from pipeline.speech.errors import AudioFormatError, NoSpeechError

SAMPLE_RATE = 16_000
FRAME_SECONDS = 0.02
# A frame louder than this (RMS, full scale 1.0) counts as sound; espeak-ng speech peaks near
# 0.1-0.3 RMS, digital silence and dither sit below 1e-3.
SILENCE_RMS = 3e-3
MIN_SOUND_SECONDS = 0.1


def read_wav(path: Path | str) -> tuple[np.ndarray, int]:
    """Samples as float32 in [-1, 1], shape (frames, channels), and the sample rate."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such audio file: {path}")
    data = path.read_bytes()
    if not data:
        raise AudioFormatError(f"{path}: empty file")
    return decode_wav(data, str(path))


def decode_wav(data: bytes, name: str = "<bytes>") -> tuple[np.ndarray, int]:
    if data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        raise AudioFormatError(f"{name}: not a WAV file (no RIFF/WAVE header)")
    try:
        with wave.open(io.BytesIO(data)) as w:
            width, channels, rate = w.getsampwidth(), w.getnchannels(), w.getframerate()
            raw = w.readframes(w.getnframes())
    except (wave.Error, EOFError) as e:
        raise AudioFormatError(f"{name}: corrupt or unsupported WAV ({e})") from e
    if width == 1:  # 8-bit PCM is unsigned
        x = (np.frombuffer(raw, np.uint8).astype(np.float32) - 128.0) / 128.0
    elif width == 2:
        x = np.frombuffer(raw, "<i2").astype(np.float32) / 32768.0
    elif width == 3:
        b = np.frombuffer(raw, np.uint8).reshape(-1, 3).astype(np.int32)
        v = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        x = (np.where(v >= 1 << 23, v - (1 << 24), v)).astype(np.float32) / float(1 << 23)
    elif width == 4:
        x = np.frombuffer(raw, "<i4").astype(np.float32) / float(1 << 31)
    else:
        raise AudioFormatError(f"{name}: unsupported sample width {width} bytes")
    usable = len(x) // channels * channels
    return x[:usable].reshape(-1, channels), rate


def to_mono_16k(samples: np.ndarray, rate: int) -> np.ndarray:
    """Mix down to mono and resample to 16 kHz."""
    x = samples.mean(axis=1) if samples.ndim == 2 else samples
    return resample(x.astype(np.float32), rate, SAMPLE_RATE)


def resample(x: np.ndarray, rate: int, target: int) -> np.ndarray:
    if rate == target or len(x) == 0:
        return x.astype(np.float32)
    if rate > target:
        # Anti-aliasing: Hann-windowed sinc at the new Nyquist frequency.
        cutoff = 0.5 * target / rate
        n = np.arange(-32, 33)
        taps = 2 * cutoff * np.sinc(2 * cutoff * n) * np.hanning(len(n))
        x = np.convolve(x, taps / taps.sum(), mode="same")
    frames = int(round(len(x) * target / rate))
    return np.interp(np.arange(frames) * (rate / target), np.arange(len(x)), x).astype(np.float32)


def frame_rms(x: np.ndarray, rate: int = SAMPLE_RATE) -> np.ndarray:
    hop = max(1, int(rate * FRAME_SECONDS))
    frames = len(x) // hop
    if frames == 0:
        return np.zeros(0, np.float32)
    return np.sqrt(np.mean(x[: frames * hop].reshape(frames, hop) ** 2, axis=1))


def check_speech(x: np.ndarray, rate: int = SAMPLE_RATE) -> None:
    """Raise :class:`NoSpeechError` for empty or silent audio, so no recogniser guesses on it."""
    if len(x) == 0:
        raise NoSpeechError("no samples")
    loud = frame_rms(x, rate) > SILENCE_RMS
    if loud.sum() * FRAME_SECONDS < MIN_SOUND_SECONDS:
        raise NoSpeechError("silence")


def load_for_asr(path: Path | str) -> np.ndarray:
    """Read a WAV file, check it holds sound, and return 16 kHz mono float32."""
    samples, rate = read_wav(path)
    x = to_mono_16k(samples, rate)
    check_speech(x)
    return x


def write_wav(path: Path | str, x: np.ndarray, rate: int) -> None:
    """16-bit PCM mono, written to a temporary name and renamed (readers never see half a file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    pcm = (np.clip(x, -1.0, 1.0) * 32767.0).astype("<i2")
    with wave.open(str(tmp), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(pcm.tobytes())
    tmp.replace(path)


def pink_noise(n: int, rng: np.random.Generator) -> np.ndarray:
    """1/f noise (spectrum shaped from white), closer to room and fan noise than white noise."""
    spectrum = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spectrum), dtype=np.float64)
    f[0] = 1.0
    noise = np.fft.irfft(spectrum / np.sqrt(f), n)
    return (noise / (noise.std() + 1e-12)).astype(np.float32)


def add_noise(x: np.ndarray, snr_db: float, rng: np.random.Generator, rate: int) -> np.ndarray:
    """Mix pink noise at ``snr_db`` relative to the speech's active level.

    The signal power is taken over frames within 30 dB of the loudest one, an approximation of
    ITU-T P.56's active speech level: espeak-ng's leading and trailing silence would otherwise
    make the real SNR during speech higher than the one asked for.
    """
    rms = frame_rms(x, rate)
    active = rms[rms > rms.max() * 10 ** (-30 / 20)] if len(rms) else np.array([x.std()])
    speech_power = float(np.mean(active**2)) if len(active) else float(np.mean(x**2))
    noise = pink_noise(len(x), rng) * np.sqrt(speech_power / 10 ** (snr_db / 10))
    y = x + noise
    peak = np.abs(y).max()
    return (y / peak * 0.9 if peak > 0.99 else y).astype(np.float32)
