"""Audio checks, both recognisers on synthesised commands, the CLI and a tiny stage run.

Clips are synthesised with espeak-ng into a temporary folder, so nothing is skipped for want of
data.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import wave

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.speech.asr import get_recognizer
from pipeline.speech.audio import SAMPLE_RATE, load_for_asr, read_wav, to_mono_16k, write_wav
from pipeline.speech.config import SpeechConfig
from pipeline.speech.errors import AudioFormatError, NoSpeechError
from pipeline.speech.extract import extract_target
from pipeline.speech.synth import synthesize


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    root = tmp_path_factory.mktemp("speech")
    out = {}
    for key, text, voice in (
        ("fridge", "go to the fridge", "en-us"),
        ("television", "please move to the television", "en-gb"),
    ):
        x, rate = synthesize(text, voice=voice, speed=150)
        out[key] = root / f"{key}.wav"
        write_wav(out[key], x, rate)
    # Stereo 44.1 kHz 16-bit: the left channel speaks, the right is silent.
    x, rate = synthesize("find the toilet roll", voice="en-us", speed=150)
    n = int(len(x) * 44100 / rate)
    left = np.interp(np.arange(n) * rate / 44100, np.arange(len(x)), x)
    stereo = np.stack([left, np.zeros_like(left)], axis=1)
    out["stereo"] = root / "stereo.wav"
    with wave.open(str(out["stereo"]), "wb") as w:
        w.setnchannels(2)
        w.setsampwidth(2)
        w.setframerate(44100)
        w.writeframes((stereo * 32767).astype("<i2").tobytes())
    out["silence"] = root / "silence.wav"
    write_wav(out["silence"], np.zeros(SAMPLE_RATE), SAMPLE_RATE)
    out["empty"] = root / "empty.wav"
    out["empty"].write_bytes(b"")
    out["text"] = root / "notes.wav"
    out["text"].write_text("this is not audio\n")
    out["truncated"] = root / "truncated.wav"
    out["truncated"].write_bytes(out["fridge"].read_bytes()[:30])
    out["gibberish"] = root / "gibberish.wav"
    x, rate = synthesize("blorf snarg wibble gronk", voice="en-us")
    write_wav(out["gibberish"], x, rate)
    return out


def test_stereo_44k_is_mixed_down_and_resampled(clips):
    samples, rate = read_wav(clips["stereo"])
    assert samples.shape[1] == 2 and rate == 44100
    x = load_for_asr(clips["stereo"])
    assert x.ndim == 1 and x.dtype == np.float32
    assert abs(len(x) - len(samples) * SAMPLE_RATE / 44100) <= 1


def test_resample_keeps_a_tone_in_band():
    t = np.arange(22050) / 22050
    x = to_mono_16k(np.sin(2 * np.pi * 440 * t)[:, None].astype(np.float32), 22050)
    peak = np.argmax(np.abs(np.fft.rfft(x))) * SAMPLE_RATE / len(x)
    assert len(x) == SAMPLE_RATE and abs(peak - 440) < 2


def test_silence_is_no_speech(clips):
    with pytest.raises(NoSpeechError, match="no speech detected"):
        load_for_asr(clips["silence"])


@pytest.mark.parametrize(
    ("key", "message"),
    [("empty", "empty file"), ("text", "not a WAV file"), ("truncated", "corrupt")],
)
def test_bad_files_are_refused(clips, key, message):
    with pytest.raises(AudioFormatError, match=message):
        load_for_asr(clips[key])


def test_missing_file():
    with pytest.raises(FileNotFoundError):
        load_for_asr("/nonexistent/command.wav")


@pytest.mark.parametrize("backend", ["whisper", "pocketsphinx"])
def test_recognisers_understand_a_synthesised_command(clips, backend):
    rec = get_recognizer(SpeechConfig(), backend)
    text = rec.transcribe(load_for_asr(clips["fridge"]))
    assert extract_target(text, "kitchen").target == "Fridge", text


def test_whisper_on_resampled_stereo(clips):
    text = get_recognizer(SpeechConfig(), "whisper").transcribe(load_for_asr(clips["stereo"]))
    assert extract_target(text, "bathroom").target == "ToiletPaper", text


def test_listen_json(clips, capsys):
    argv = ["listen", str(clips["television"]), "--room-type", "living_room", "--json"]
    assert main([*argv, "--profile", "tiny"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["target"] == "Television"
    assert set(out) >= {"transcript", "target", "confidence", "seconds"}
    assert 0 < out["confidence"] <= 1 and out["seconds"] > 0


@pytest.mark.parametrize("key", ["silence", "empty", "text", "truncated", "gibberish"])
def test_listen_bad_input_exits_non_zero(clips, key, capsys):
    assert main(["listen", str(clips[key]), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith("error: ")


def test_listen_wrong_room_type_exits_non_zero(clips, capsys):
    assert (
        main(["listen", str(clips["fridge"]), "--room-type", "bathroom", "--profile", "tiny"]) == 2
    )
    assert "no known target of room type bathroom" in capsys.readouterr().err


def test_say_subprocess_json():
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline",
            "say",
            "go to the fridge",
            "--json",
            "--profile",
            "tiny",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["target"] == "Fridge"


def test_say_text_without_target_exits_non_zero(capsys):
    assert main(["say", "the weather is nice today", "--profile", "tiny"]) == 2
    assert re.search("no (known|sure) target", capsys.readouterr().err)


def test_speech_stage_tiny(tmp_path):
    metrics = tmp_path / "metrics.json"
    plot = tmp_path / "confusion.png"
    argv = ["speech", "--profile", "tiny", "--corpus", str(tmp_path / "corpus")]
    argv += ["--metrics", str(metrics), "--plot", str(plot), "--results", str(tmp_path / "r.jsonl")]
    assert main(argv) == 0
    m = json.loads(metrics.read_text())
    # DVC's metrics: per backend, the headline figures overall and per noise condition.
    assert set(m) == {"whisper", "pocketsphinx"}
    w = m["whisper"]
    assert set(w) == {"clips", "target_accuracy", "refusal_rate", "wrong_rate", "noise"}
    assert w["target_accuracy"] + w["refusal_rate"] + w["wrong_rate"] == pytest.approx(1.0)
    assert set(w["noise"]) == {"clean", "white_snr10"}
    for rates in w["noise"].values():
        assert set(rates) == {"accuracy", "refusal_rate", "wrong_rate"}
        assert sum(rates.values()) == pytest.approx(1.0)
    assert plot.stat().st_size > 1000
    # Numbers only, and few; what made them, the breakdowns and the latency lie beside them.
    leaves = []
    todo = [m]
    while todo:
        for v in todo.pop().values():
            (todo if isinstance(v, dict) else leaves).append(v)
    assert all(isinstance(v, int | float) and not isinstance(v, bool) for v in leaves)
    assert len(leaves) == 2 * (4 + 2 * 3)
    breakdown = json.loads((tmp_path / "breakdown.json").read_text())
    assert set(breakdown) == {"whisper", "pocketsphinx"}
    assert breakdown["whisper"]["wer"] >= 0.0 and breakdown["whisper"]["refused"] >= 0
    by = breakdown["whisper"]["by"]
    assert set(by) == {"room_type", "voice", "noise", "split", "target"}
    assert set(by["noise"]["clean"]) == {"clips", "accuracy", "refusal_rate", "wrong_rate"}
    assert sum(r["clips"] for r in by["voice"].values()) == w["clips"]
    assert by["noise"]["white_snr10"]["accuracy"] == w["noise"]["white_snr10"]["accuracy"]
    prov = json.loads((tmp_path / "provenance.json").read_text())
    assert prov["backend"] == "whisper" and prov["config"] == {"speech": prov["config"]["speech"]}
    assert "latency_s" in json.loads((tmp_path / "timing.json").read_text())["whisper"]
    per_clip = [json.loads(x) for x in (tmp_path / "r.jsonl").read_text().splitlines()]
    assert len(per_clip) == sum(b["clips"] for b in m.values())
    assert all("seconds" not in r and r["backend"] in m for r in per_clip)  # no times in it
    rows = [
        json.loads(x) for x in (tmp_path / "corpus" / "manifest.jsonl").read_text().splitlines()
    ]
    dev = [r for r in rows if r["split"] == "dev"]
    test = [r for r in rows if r["split"] == "test"]
    assert dev and test
    assert not {r["voice"] for r in dev} & {r["voice"] for r in test}
    assert not {r["template"] for r in dev} & {r["template"] for r in test}
    assert all((tmp_path / "corpus" / r["path"]).exists() for r in rows)
