"""The ``rollouts`` section of ``params.yaml``."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import ConfigError, PipelineConfig, build
from pipeline.constants import SPLITS

RGB_CODECS = ("libsvtav1", "h264", "hevc")
"""Software encoders LeRobot configures (``lerobot.configs.video``), all decoded by pyav."""


@dataclass(frozen=True)
class RolloutsConfig:
    """How exploration rollouts are collected and stored."""

    policy: str = "coverage"
    """Exploration policy (a name in ``policies.POLICIES``: coverage, random)."""
    random_steps: int = 200
    """Frames per episode of the ``random`` policy (the last frame's action is Done)."""
    episodes_per_scene: int = 1
    """Episodes recorded per scene, each from its own seeded start state."""
    seed: int = 0
    """Base seed; each scene's start states and random actions derive from it and the scene id."""
    workers: int = 2
    """Render processes (0: render in the writing process); the data do not depend on it. On 2
    cores, 1: one process renders while the writing process encodes and writes."""
    fps: int = 10
    """Frame rate written into the dataset (one frame per agent step)."""
    max_objects: int = 64
    """Slots of the padded per-frame object arrays; a scene with more instances is refused."""
    rgb_codec: str = "h264"
    """Encoder of the RGB video, one of ``RGB_CODECS`` (LeRobot's names; libsvtav1 is AV1)."""
    rgb_crf: int = 23
    """Constant-quality factor of the RGB video (lower: better and bigger; codec-specific scale)."""
    rgb_preset: int | str | None = "veryfast"
    """Speed preset of the encoder (libsvtav1: 0..13, h264/hevc: ultrafast..veryslow; None:
    LeRobot's default, 12 for libsvtav1)."""
    video_gop: int = 2
    """Keyframe interval of the RGB video (LeRobot: 2; longer GOPs broke pyav frame seeking here)."""
    encoder_threads: int = 1
    """Threads of the RGB encoder (0: the codec decides). Frames of 128x128 are too small to
    split, and the render processes want the other cores."""
    chunk_frames: int = 128
    """Frames rendered per worker job (bounds the memory held between render and write)."""
    splits: tuple[str, ...] = SPLITS
    """Splits to record, one dataset each."""
    scenes: tuple[str, ...] = ()
    """Only these scene ids of the profile (empty: all of them)."""
    appearances: int = 1
    """Appearance samples of every training scene (``pipeline.sim.appearance``): each training
    episode is recorded once per sample, the same states under other materials and lighting
    (1: as generated). Validation and test scenes are recorded as generated."""

    def __post_init__(self) -> None:
        from pipeline.rollouts.policies import POLICIES

        if self.policy not in POLICIES:
            raise ConfigError(
                f"rollouts.policy: unknown {self.policy!r}; valid: {sorted(POLICIES)}"
            )
        if self.random_steps < 1:
            raise ConfigError(f"rollouts.random_steps must be at least 1, got {self.random_steps}")
        if not 1 <= self.appearances <= 64:
            raise ConfigError(f"rollouts.appearances must be in 1..64, got {self.appearances}")
        if self.episodes_per_scene < 1:
            raise ConfigError("rollouts.episodes_per_scene must be at least 1")
        if self.workers < 0:
            raise ConfigError(f"rollouts.workers must be >= 0, got {self.workers}")
        if not 1 <= self.fps <= 1000:
            raise ConfigError(f"rollouts.fps must be in 1..1000, got {self.fps}")
        if not 1 <= self.max_objects <= 4096:
            raise ConfigError(f"rollouts.max_objects must be in 1..4096, got {self.max_objects}")
        if self.rgb_codec not in RGB_CODECS:
            raise ConfigError(
                f"rollouts.rgb_codec: unknown {self.rgb_codec!r}; valid: {sorted(RGB_CODECS)}"
            )
        if self.rgb_preset is not None and not isinstance(self.rgb_preset, int | str):
            raise ConfigError(
                f"rollouts.rgb_preset: a number, a name or null, not {self.rgb_preset!r}"
            )
        if self.encoder_threads < 0:
            raise ConfigError(f"rollouts.encoder_threads must be >= 0, got {self.encoder_threads}")
        if not 0 <= self.rgb_crf <= 63:
            raise ConfigError(f"rollouts.rgb_crf must be in 0..63, got {self.rgb_crf}")
        if not 1 <= self.video_gop <= 300:
            raise ConfigError(f"rollouts.video_gop must be in 1..300, got {self.video_gop}")
        if self.chunk_frames < 1:
            raise ConfigError("rollouts.chunk_frames must be at least 1")
        bad = [s for s in self.splits if s not in SPLITS]
        if bad or not self.splits:
            raise ConfigError(f"rollouts.splits: bad {bad or self.splits}; valid: {list(SPLITS)}")


def rollouts_config(cfg: PipelineConfig) -> RolloutsConfig:
    return build(RolloutsConfig, cfg.section("rollouts"), "rollouts")
