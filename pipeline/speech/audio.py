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

from pipeline.outputs import replace, temporary_path
from pipeline.speech.errors import AudioFormatError, NoSpeechError

SAMPLE_RATE = 16_000
FRAME_SECONDS = 0.02
# A frame louder than this (RMS, full scale 1.0) counts as sound; espeak-ng speech peaks near
# 0.1-0.3 RMS, digital silence and dither sit below 1e-3.
SILENCE_RMS = 3e-3
MIN_SOUND_SECONDS = 0.1
# The longest clip accepted as one command (``speech.max_audio_seconds`` overrides it). Whisper
# reads 30 s windows; a command is a few seconds, so anything longer is not one command.
MAX_AUDIO_SECONDS = 30.0


def read_wav(path: Path | str, max_seconds: float = MAX_AUDIO_SECONDS) -> tuple[np.ndarray, int]:
    """Samples as float32 in [-1, 1], shape (frames, channels), and the sample rate.

    The header is checked before any sample is read: a clip longer than ``max_seconds`` is
    refused (a command lasts seconds; an hour of audio would tie the recogniser up for minutes),
    and so is a file holding fewer samples than its header announces (a truncated copy).
    """
    path = Path(path)
    if path.is_dir():
        raise AudioFormatError(f"{path} is a folder, not a WAV file: give one .wav file")
    if not path.exists():
        raise FileNotFoundError(f"no such audio file: {path}")
    size = path.stat().st_size
    if size == 0:
        raise AudioFormatError(f"{path}: empty file")
    with path.open("rb") as f:
        head = f.read(12)
        if head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            raise AudioFormatError(f"{path}: not a WAV file (no RIFF/WAVE header)")
        f.seek(0)
        return _decode(f, str(path), max_seconds)


def decode_wav(
    data: bytes, name: str = "<bytes>", max_seconds: float = MAX_AUDIO_SECONDS
) -> tuple[np.ndarray, int]:
    if data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        raise AudioFormatError(f"{name}: not a WAV file (no RIFF/WAVE header)")
    return _decode(io.BytesIO(data), name, max_seconds)


def _decode(f, name: str, max_seconds: float) -> tuple[np.ndarray, int]:
    try:
        with wave.open(f) as w:
            width, channels, rate = w.getsampwidth(), w.getnchannels(), w.getframerate()
            announced = w.getnframes()
            if rate <= 0 or channels <= 0:
                raise AudioFormatError(f"{name}: corrupt WAV header ({channels} ch, {rate} Hz)")
            # Sizes of 0 or near 2**31 are what streaming writers (espeak-ng --stdout) leave
            # in the header: the length is then only known by reading, up to the limit.
            streaming = announced == 0 or announced * width * channels >= 0x7FFF0000
            limit = int(max_seconds * rate) + 1
            if not streaming and announced > limit:
                raise _too_long(name, announced / rate, max_seconds)
            raw = w.readframes(limit if streaming else announced)
    except (wave.Error, EOFError) as e:
        raise AudioFormatError(f"{name}: corrupt or unsupported WAV ({e})") from e
    frames = len(raw) // max(1, width * channels)
    if streaming and frames >= limit:
        raise _too_long(name, frames / rate, max_seconds, "over ")
    if frames < announced and not streaming:
        raise AudioFormatError(
            f"{name}: truncated WAV (the header announces {announced / rate:.2f} s, the file "
            f"holds {frames / rate:.2f} s); copy or record the file again"
        )
    if width == 1:  # 8-bit PCM is unsigned
        x = (np.frombuffer(raw, np.uint8).astype(np.float32) - 128.0) / 128.0
    elif width == 2:
        x = np.frombuffer(raw[: len(raw) // 2 * 2], "<i2").astype(np.float32) / 32768.0
    elif width == 3:
        b = np.frombuffer(raw[: len(raw) // 3 * 3], np.uint8).reshape(-1, 3).astype(np.int32)
        v = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        x = (np.where(v >= 1 << 23, v - (1 << 24), v)).astype(np.float32) / float(1 << 23)
    elif width == 4:
        x = np.frombuffer(raw[: len(raw) // 4 * 4], "<i4").astype(np.float32) / float(1 << 31)
    else:
        raise AudioFormatError(f"{name}: unsupported sample width {width} bytes")
    usable = len(x) // channels * channels
    return x[:usable].reshape(-1, channels), rate


def _too_long(name: str, seconds: float, limit: float, over: str = "") -> AudioFormatError:
    return AudioFormatError(
        f"{name}: {over}{seconds:.1f} s of audio, longer than the {limit:g} s a spoken command "
        "may last (speech.max_audio_seconds)"
    )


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


def load_for_asr(path: Path | str, max_seconds: float = MAX_AUDIO_SECONDS) -> np.ndarray:
    """Read a WAV file, check it holds sound, and return 16 kHz mono float32."""
    samples, rate = read_wav(path, max_seconds)
    x = to_mono_16k(samples, rate)
    check_speech(x)
    return x


def write_wav(path: Path | str, x: np.ndarray, rate: int) -> None:
    """16-bit PCM mono, written to a temporary name and renamed (readers never see half a file)."""
    path = Path(path)
    tmp = temporary_path(path)
    pcm = (np.clip(x, -1.0, 1.0) * 32767.0).astype("<i2")
    with wave.open(str(tmp), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(pcm.tobytes())
    replace(tmp, path)


NOISE_KINDS = ("white", "pink", "babble")


def white_noise(n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.standard_normal(n).astype(np.float32)


def pink_noise(n: int, rng: np.random.Generator) -> np.ndarray:
    """1/f noise (spectrum shaped from white), closer to room and fan noise than white noise."""
    spectrum = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spectrum), dtype=np.float64)
    f[0] = 1.0
    noise = np.fft.irfft(spectrum / np.sqrt(f), n)
    return (noise / (noise.std() + 1e-12)).astype(np.float32)


def babble_noise(
    n: int, rng: np.random.Generator, talkers: list[np.ndarray], voices: int = 5
) -> np.ndarray:
    """Several talkers at once (a canteen, a television): ``voices`` clips of ``talkers``, each
    looped from a random offset, summed at random levels within 6 dB of each other."""
    if not talkers:
        raise ValueError("babble noise needs at least one talker clip")
    out = np.zeros(n, np.float64)
    for _ in range(voices):
        clip = talkers[int(rng.integers(len(talkers)))]
        clip = clip / (clip.std() + 1e-12)
        start = int(rng.integers(len(clip)))
        looped = np.resize(np.roll(clip, -start), n)
        out += looped * 10 ** (rng.uniform(-6, 0) / 20)
    return (out / (out.std() + 1e-12)).astype(np.float32)


def speech_level(x: np.ndarray, rate: int) -> float:
    """Power of the active speech: frames within 30 dB of the loudest one, an approximation of
    ITU-T P.56's active speech level (espeak-ng's leading and trailing silence would otherwise
    make the real SNR during speech higher than the one asked for)."""
    rms = frame_rms(x, rate)
    active = rms[rms > rms.max() * 10 ** (-30 / 20)] if len(rms) else np.array([x.std()])
    return float(np.mean(active**2)) if len(active) else float(np.mean(x**2))


def mix_at_snr(x: np.ndarray, noise: np.ndarray, snr_db: float, rate: int) -> np.ndarray:
    """``x`` plus unit-variance ``noise`` scaled to ``snr_db`` below the active speech level."""
    y = x + noise[: len(x)] * np.sqrt(speech_level(x, rate) / 10 ** (snr_db / 10))
    peak = np.abs(y).max()
    return (y / peak * 0.9 if peak > 0.99 else y).astype(np.float32)


def add_noise(
    x: np.ndarray,
    snr_db: float,
    rng: np.random.Generator,
    rate: int,
    kind: str = "pink",
    talkers: list[np.ndarray] | None = None,
) -> np.ndarray:
    """Mix noise of ``kind`` (white, pink or babble of ``talkers``) at ``snr_db``."""
    if kind == "white":
        noise = white_noise(len(x), rng)
    elif kind == "pink":
        noise = pink_noise(len(x), rng)
    elif kind == "babble":
        noise = babble_noise(len(x), rng, talkers or [])
    else:
        raise ValueError(f"unknown noise kind {kind!r}; valid: {list(NOISE_KINDS)}")
    return mix_at_snr(x, noise, snr_db, rate)


def reverberate(
    x: np.ndarray,
    rng: np.random.Generator,
    rate: int,
    rt60_s: tuple[float, float] = (0.2, 0.5),
    drr_db: tuple[float, float] = (0.0, 8.0),
) -> np.ndarray:
    """Mild room reverberation: a synthetic impulse response, the direct path then exponentially
    decaying noise reaching -60 dB after an RT60 drawn from ``rt60_s``, its energy set by a
    direct-to-reverberant ratio drawn from ``drr_db`` (a diffuse-tail model, no early
    reflections; a small living room sits near RT60 0.3-0.5 s, DRR a few dB at 1-2 m)."""
    rt60 = rng.uniform(*rt60_s)
    t = np.arange(int(rt60 * rate)) / rate
    tail = rng.standard_normal(len(t)) * np.exp(-6.9 * t / rt60)
    tail *= np.sqrt(10 ** (-rng.uniform(*drr_db) / 10) / np.sum(tail**2))
    delay = int(0.003 * rate)  # the tail starts a few ms after the direct sound
    ir = np.zeros(len(t) + delay)
    ir[0] = 1.0
    ir[delay:] += tail
    y = np.convolve(x, ir)[: len(x) + int(0.3 * rate)]
    y *= np.sqrt(speech_level(x, rate) / max(speech_level(y, rate), 1e-12))
    peak = np.abs(y).max()
    return (y / peak * 0.9 if peak > 0.99 else y).astype(np.float32)


def denoise(
    x: np.ndarray,
    frame: int = 400,
    hop: int = 160,
    oversubtract: float = 1.5,
    floor: float = 0.15,
    noise_percentile: float = 15.0,
) -> np.ndarray:
    """Spectral subtraction (Boll 1979) for steady noise (fans, hiss, traffic hum), 16 kHz.

    The noise power of each frequency is the ``noise_percentile`` of its power over the clip's
    25 ms frames (a command leaves gaps between words, so the quiet frames are noise), and each
    frame keeps ``sqrt(max(1 - a * noise / power, floor**2))`` of its magnitude, the gain
    smoothed over neighbouring frames against musical noise. On digital silence the noise
    estimate is zero and the audio passes unchanged.
    """
    if len(x) < 4 * frame:
        return x
    window = np.hanning(frame).astype(np.float32)
    n = 1 + (len(x) - frame) // hop
    index = np.arange(frame)[None, :] + hop * np.arange(n)[:, None]
    spectrum = np.fft.rfft(x[index] * window, axis=1)
    power = np.abs(spectrum) ** 2
    noise = np.percentile(power, noise_percentile, axis=0, keepdims=True)
    gain = np.sqrt(np.maximum(1.0 - oversubtract * noise / np.maximum(power, 1e-12), floor**2))
    g = np.pad(gain, ((1, 1), (0, 0)), mode="edge")
    gain = 0.25 * g[:-2] + 0.5 * g[1:-1] + 0.25 * g[2:]
    frames = np.fft.irfft(spectrum * gain, frame, axis=1) * window
    y = np.zeros(len(x), np.float64)
    norm = np.zeros(len(x), np.float64)
    for i in range(n):  # weighted overlap-add
        y[i * hop : i * hop + frame] += frames[i]
        norm[i * hop : i * hop + frame] += window**2
    covered = norm > 1e-3
    out = x.astype(np.float64).copy()
    out[covered] = y[covered] / norm[covered]
    return out.astype(np.float32)
