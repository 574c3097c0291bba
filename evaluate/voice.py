"""Vision and voice, end to end: each episode's target is spoken, recognised and extracted.

The command for an episode is drawn (seeded by the episode) from the held-out test phrasings,
names and voices of the speech stage, synthesised with espeak-ng, and run through the speech
stage's recogniser and NLTK extractor with the episode's room type. The agent is then told the
recognised target; success is still judged on the true one.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.speech.audio import write_wav
from pipeline.speech.config import SpeechConfig
from pipeline.speech.errors import SpeechError
from pipeline.speech.evaluate import understand
from pipeline.speech.synth import synthesize
from pipeline.speech.vocabulary import TARGET_NAMES, TEST_TEMPLATES


@dataclass(frozen=True)
class SpokenCommand:
    text: str
    voice: str
    speed: int
    pitch: int


@dataclass(frozen=True)
class Heard:
    transcript: str
    target: str | None
    """The recognised target class, or None when nothing usable was heard."""
    confidence: float
    seconds: float
    error: str | None = None


class VoiceCommander:
    """Speaks episodes' targets and recognises them, caching repeated commands."""

    def __init__(self, cfg: SpeechConfig, seed: int = 0):
        self.cfg = cfg
        self.seed = seed
        self._cache: dict[tuple[SpokenCommand, str], Heard] = {}
        # Scratch for each command's audio, removed when the commander goes (or at exit).
        self._scratch = tempfile.TemporaryDirectory(prefix="mvvin-voice-")
        self._dir = Path(self._scratch.name)

    def command_for(self, episode_index: int, target: str) -> SpokenCommand:
        rng = np.random.default_rng([self.seed, episode_index])
        template = TEST_TEMPLATES[int(rng.integers(len(TEST_TEMPLATES)))]
        names = TARGET_NAMES[target]
        name = names[int(rng.integers(len(names)))]
        voice = self.cfg.test_voices[int(rng.integers(len(self.cfg.test_voices)))]
        speed = int(self.cfg.speeds[int(rng.integers(len(self.cfg.speeds)))])
        pitch = int(self.cfg.pitches[int(rng.integers(len(self.cfg.pitches)))])
        return SpokenCommand(template.format(name), voice, speed, pitch)

    def hear(self, command: SpokenCommand, room_type: str) -> Heard:
        key = (command, room_type)
        if key not in self._cache:
            self._cache[key] = self._hear(command, room_type)
        return self._cache[key]

    def _hear(self, command: SpokenCommand, room_type: str) -> Heard:
        x, rate = synthesize(command.text, command.voice, command.speed, command.pitch)
        path = self._dir / "command.wav"
        write_wav(path, x, rate)
        t0 = time.perf_counter()
        try:
            transcript, found = understand(path, self.cfg, room_type)
        except SpeechError as e:
            return Heard("", None, 0.0, time.perf_counter() - t0, str(e))
        return Heard(transcript, found.target, float(found.confidence), time.perf_counter() - t0)


def hear_episodes(
    commander: VoiceCommander, episodes, progress: bool = True, workers: int = 1
) -> tuple[list[dict], list[float]]:
    """Speak and recognise every episode's command once (variants then share the results).
    Returns one record per episode and, apart, each command's wall-clock seconds: the records
    are an output DVC hashes, so they hold nothing that changes from run to run.

    With ``workers`` > 1 the commands are heard by that many processes, each with its own
    recogniser (``speech.threads`` threads each) and cache: every command is drawn and heard as
    in one process, so the records are the same, in episode order."""
    import sys

    from tqdm import tqdm

    jobs = [(k, ep.target, ep.room_type) for k, ep in enumerate(episodes)]
    bar = dict(total=len(jobs), desc="spoken commands", file=sys.stderr, disable=not progress)
    if workers <= 1 or len(jobs) < 2:
        results = [_heard_job(commander, job) for job in tqdm(jobs, **bar)]
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        init = (commander.cfg, commander.seed)
        with ctx.Pool(min(workers, len(jobs)), _init_hearer, init) as pool:
            # Contiguous chunks: an episode's repeats of a command (same target and room
            # type, nearby episodes) mostly fall to one process's cache.
            chunk = max(1, len(jobs) // (4 * workers))
            results = list(tqdm(pool.imap(_hear_in_worker, jobs, chunksize=chunk), **bar))
    out, seconds = [], []
    for ep, (command, heard) in zip(episodes, results, strict=True):
        out.append(
            {
                "episode_id": ep.episode_id,
                "target": ep.target,
                "command": command.text,
                "voice": command.voice,
                "speed": command.speed,
                "pitch": command.pitch,
                "transcript": heard.transcript,
                "recognised_target": heard.target,
                "confidence": heard.confidence,
                "error": heard.error,
            }
        )
        seconds.append(heard.seconds)
    return out, seconds


def _heard_job(commander: VoiceCommander, job: tuple[int, str, str]):
    k, target, room_type = job
    command = commander.command_for(k, target)
    return command, commander.hear(command, room_type)


_HEARER: dict[str, VoiceCommander] = {}


def _init_hearer(cfg: SpeechConfig, seed: int) -> None:
    _HEARER["commander"] = VoiceCommander(cfg, seed)


def _hear_in_worker(job: tuple[int, str, str]):
    return _heard_job(_HEARER["commander"], job)
