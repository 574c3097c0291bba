"""The ``perception`` section of ``params.yaml``: the networks that estimate the paper's
modalities (segmentation, depth, object detections) from RGB, trained on the simulator's ground
truth of the training split."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.config import ConfigError, PipelineConfig, build

TASKS = ("segmentation", "depth", "detection")
"""What the perception stage trains, one checkpoint each (``datasets/perception/TASK.pt``)."""
PRECISIONS = ("float32", "bfloat16")


@dataclass(frozen=True)
class PerceptionConfig:
    """How the perception networks are trained and scored."""

    tasks: tuple[str, ...] = TASKS
    """Networks to train (a subset of ``TASKS``)."""
    segmentation_steps: int = 20000
    """Optimiser steps of the segmentation network (each of ``batch_size`` training frames)."""
    depth_steps: int = 20000
    """Optimiser steps of the depth network."""
    detection_steps: int = 20000
    """Optimiser steps of the detector."""
    batch_size: int = 16
    lr: float = 0.001
    """AdamW's peak learning rate: a linear warm-up over the first 5 % of the steps, then a
    cosine decay to zero."""
    weight_decay: float = 0.0001
    train_frames: int = 0
    """Training frames the networks learn from, spread evenly over the training split (0:
    every frame). They are decoded once and held in memory (about 100 KB each)."""
    eval_frames: int = 0
    """Frames of each of the validation and test splits the metrics are computed on, spread
    evenly (0: every frame)."""
    input_size: tuple[int, ...] = ()
    """(height, width) the networks see (empty: the frames' own size); frames of another size
    are resized (labels by nearest neighbour). The checkpoint records it, and the featurize
    encoders resize to it."""
    backbone_weights: str = "pretrained"
    """EfficientNet-Lite0's weights every network starts from: ``pretrained`` (ImageNet, the
    PyPI wheel), ``random`` or a file."""
    precision: str = "bfloat16"
    """Numeric path of training: ``bfloat16`` (autocast; AMX on these CPUs) or ``float32``.
    Evaluation and the featurize encoders run float32."""
    min_box_pixels: int = 16
    """Instances with fewer visible pixels are not detection targets (nor scored)."""
    detections: int = 50
    """Detections kept per frame (most confident first) for the mAP."""
    flip: bool = True
    """Mirror half the training frames left to right (boxes, masks and depth with them)."""
    jitter: float = 0.2
    """Brightness, contrast and saturation of each training frame scaled by a factor drawn in
    [1 - jitter, 1 + jitter] (0: none): colour is not what the networks should learn."""
    seed: int = 0
    threads: int = 0
    """torch intra-op threads (0: torch's default, one per core)."""
    device: str = "cpu"
    """Where the networks train and run (``cuda`` on a GPU machine)."""

    def __post_init__(self) -> None:
        bad = [t for t in self.tasks if t not in TASKS]
        if bad or not self.tasks:
            raise ConfigError(f"perception.tasks: {bad or 'empty'}; valid: {list(TASKS)}")
        if self.precision not in PRECISIONS:
            raise ConfigError(
                f"perception.precision: {self.precision!r}; valid: {list(PRECISIONS)}"
            )
        for name in ("segmentation_steps", "depth_steps", "detection_steps", "batch_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"perception.{name} must be at least 1")
        for name in ("train_frames", "eval_frames", "threads", "min_box_pixels"):
            if getattr(self, name) < 0:
                raise ConfigError(f"perception.{name} must be >= 0")
        if not 1 <= self.detections <= 300:
            raise ConfigError("perception.detections must be in 1..300")
        if not 0 <= self.jitter < 1:
            raise ConfigError("perception.jitter must be in [0, 1)")
        if self.input_size and (len(self.input_size) != 2 or min(self.input_size) < 32):
            raise ConfigError("perception.input_size must be [height, width], each >= 32, or []")

    def steps_of(self, task: str) -> int:
        """Optimiser steps of network ``task`` (``TASK_steps``)."""
        return getattr(self, f"{task}_steps")


def perception_config(cfg: PipelineConfig) -> PerceptionConfig:
    return build(PerceptionConfig, cfg.section("perception"), "perception")
