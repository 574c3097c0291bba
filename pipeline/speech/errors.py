"""Errors of the speech stage; all are ``ValueError`` so the CLI prints them and exits 2."""

from __future__ import annotations


class SpeechError(ValueError):
    """A command could not be turned into a target."""


class AudioFormatError(SpeechError):
    """The file is empty, corrupt, or not a PCM WAV file."""


class NoSpeechError(SpeechError):
    """The audio holds silence (or nothing): we refuse to guess."""

    def __init__(self, detail: str = "") -> None:
        super().__init__("no speech detected" + (f" ({detail})" if detail else ""))


class NoTargetError(SpeechError):
    """The text names no target class (of the room type, when one is given)."""


class AmbiguousCommandError(NoTargetError):
    """The command names more than one target it may mean ("the toaster or the fridge")."""
