"""Whisper models from wheels: the base model's two parts joined once, checked, atomically."""

from __future__ import annotations

import hashlib

import pytest

from pipeline.config import ConfigError, build
from pipeline.speech import models
from pipeline.speech.config import SpeechConfig


def _fake_parts(tmp_path, monkeypatch, corrupt=False):
    one, two = tmp_path / "part1", tmp_path / "part2"
    one.mkdir()
    two.mkdir()
    (one / "model.bin.part1").write_bytes(b"first half|")
    (two / "model.bin.part2").write_bytes(b"second half")
    for name in models.WHISPER_BASE_FILES:
        (one / name).write_text(name)
    digest = hashlib.sha256(b"first half|second half" + (b"!" if corrupt else b"")).hexdigest()
    monkeypatch.setattr(models, "_part_dirs", lambda: (one, two))
    monkeypatch.setattr(models, "WHISPER_BASE_SHA256", digest)


def test_base_is_joined_once_beside_its_files(tmp_path, monkeypatch):
    _fake_parts(tmp_path, monkeypatch)
    root = tmp_path / "models"
    out = models.assemble_whisper_base(root)
    assert (out / "model.bin").read_bytes() == b"first half|second half"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["model.bin", *models.WHISPER_BASE_FILES]
    )
    stamp = (out / "model.bin").stat().st_mtime_ns
    assert models.assemble_whisper_base(root) == out
    assert (out / "model.bin").stat().st_mtime_ns == stamp  # not joined again
    assert [p.name for p in root.iterdir()] == ["whisper-base"]  # no temporary left


def test_a_wrong_checksum_leaves_no_model(tmp_path, monkeypatch):
    _fake_parts(tmp_path, monkeypatch, corrupt=True)
    root = tmp_path / "models"
    with pytest.raises(OSError, match="SHA-256"):
        models.assemble_whisper_base(root)
    assert list(root.iterdir()) == []


def test_installed_parts_match_the_checksum():
    one, two = models._part_dirs()
    h = hashlib.sha256()
    for part in (one / "model.bin.part1", two / "model.bin.part2"):
        h.update(part.read_bytes())
    assert h.hexdigest() == models.WHISPER_BASE_SHA256


def test_model_names_and_folders(tmp_path):
    assert (models.Path(models.whisper_model_dir("tiny.en")) / "model.bin").is_file()
    assert models.whisper_model_dir(str(tmp_path)) == str(tmp_path)
    with pytest.raises(FileNotFoundError, match="neither"):
        models.whisper_model_dir(str(tmp_path / "missing"))
    with pytest.raises(ConfigError, match="whisper_model"):
        build(SpeechConfig, {"whisper_model": "large-v9"}, "speech")
