"""Hostile audio inputs: each is refused with one clear line naming the file, fast."""

from __future__ import annotations

import struct
import time
import wave

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.speech.audio import MAX_AUDIO_SECONDS, SAMPLE_RATE, read_wav, write_wav
from pipeline.speech.errors import AudioFormatError
from pipeline.speech.synth import synthesize


@pytest.fixture(scope="module")
def command_wav(tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "fridge.wav"
    x, rate = synthesize("go to the fridge", voice="en-us")
    write_wav(path, x, rate)
    return path


def _announce_frames(path, frames: int) -> None:
    """Rewrite the RIFF and data sizes of a 44-byte-header WAV to announce ``frames`` 16-bit
    mono frames, whatever the file holds."""
    data = bytearray(path.read_bytes())
    assert data[36:40] == b"data"
    data[4:8] = struct.pack("<I", 36 + 2 * frames)
    data[40:44] = struct.pack("<I", 2 * frames)
    path.write_bytes(bytes(data))


def test_an_hour_of_noise_is_refused_before_decoding(tmp_path, capsys):
    # The header announces an hour (the samples are not all there: nothing may read them).
    path = tmp_path / "hour.wav"
    write_wav(path, np.random.default_rng(0).uniform(-0.5, 0.5, SAMPLE_RATE), SAMPLE_RATE)
    _announce_frames(path, 3600 * SAMPLE_RATE)
    t0 = time.perf_counter()
    assert main(["listen", str(path), "--profile", "tiny"]) == 2
    assert time.perf_counter() - t0 < 5
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "3600.0 s of audio" in err and str(path) in err
    assert "speech.max_audio_seconds" in err


def test_audio_just_over_the_limit_is_refused(tmp_path):
    path = tmp_path / "long.wav"
    seconds = MAX_AUDIO_SECONDS + 1
    noise = np.random.default_rng(1).uniform(-0.3, 0.3, int(seconds * 8000))
    write_wav(path, noise, 8000)
    with pytest.raises(AudioFormatError, match="longer than the 30 s"):
        read_wav(path)
    assert read_wav(path, max_seconds=40)[0].shape[0] == len(noise)


def test_streaming_header_is_read_up_to_the_limit(tmp_path):
    # espeak-ng --stdout leaves 0x7FFFFFFF-ish sizes in the header: read what is there.
    path = tmp_path / "stream.wav"
    write_wav(path, np.zeros(SAMPLE_RATE, np.float32), SAMPLE_RATE)
    data = bytearray(path.read_bytes())
    data[4:8] = data[40:44] = struct.pack("<I", 0x7FFFFFFF)
    path.write_bytes(bytes(data))
    assert read_wav(path)[0].shape == (SAMPLE_RATE, 1)


def test_a_truncated_wav_is_called_truncated_not_silence(command_wav, tmp_path, capsys):
    path = tmp_path / "cut.wav"
    path.write_bytes(command_wav.read_bytes()[: 44 + 2 * 4000])
    with wave.open(str(command_wav)) as w:
        assert w.getnframes() > 4000  # the header still announces the whole clip
    with pytest.raises(AudioFormatError, match="truncated WAV"):
        read_wav(path)
    assert main(["listen", str(path), "--profile", "tiny"]) == 2
    err = capsys.readouterr().err
    assert "truncated" in err and "silence" not in err and str(path) in err


def test_listen_a_folder(tmp_path, capsys):
    assert main(["listen", str(tmp_path), "--profile", "tiny"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "is a folder" in err and str(tmp_path) in err
    assert err.count("\n") == 1


def test_a_second_speech_run_on_the_same_corpus_is_refused(tmp_path, capsys):
    from pipeline.outputs import output_lock

    corpus = tmp_path / "corpus"
    argv = ["speech", "--profile", "tiny", "--corpus", str(corpus)]
    argv += ["--metrics", str(tmp_path / "m.json"), "--plot", str(tmp_path / "c.png")]
    with output_lock(corpus, "a test"):
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert "being written by another process" in err and str(corpus) in err
