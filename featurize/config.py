"""The ``featurize`` section of ``params.yaml``: which encoder makes each modality, and how."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from pipeline.config import ConfigError, PipelineConfig, build
from pipeline.constants import CLASSES, SPLITS

MODALITIES: tuple[str, ...] = ("rgb", "segmentation", "depth", "region")
SOURCES: tuple[str, ...] = ("model", "sensor")
PRECISIONS: tuple[str, ...] = ("float32", "bfloat16")
"""Numeric paths of a network encoder (``ModalityConfig.precision``; ``featurize.stage``
documents each one)."""
BACKBONE_CACHE = "cache"
"""``region.backbone`` value: pool from the rgb modality's feature cache (see ``backbone``)."""
CACHE_PREFIX = "cache:"
"""Prefix of a resolved cache backbone, ``cache:<rgb encoder>`` (``FeaturizeConfig.modality``)."""


@dataclass(frozen=True)
class ModalityConfig:
    """One modality's encoder. Keys an encoder does not use are ignored by it."""

    source: str = "model"
    """`model` (a network run on the RGB frame) or `sensor` (the simulator's own channel)."""
    encoder: str = ""
    """Encoder name in the registry (empty: the registry's default for modality and source)."""
    weights: str = "pretrained"
    """`pretrained` (local file or torch hub cache, else an error), `random`, or a file path."""
    input_size: tuple[int, ...] = (224, 224)
    """(height, width) the RGB frame is resized to before a network sees it."""
    map_size: tuple[int, ...] = (384, 512)
    """(height, width) of a depth map output (paper: 384x512). The training side resizes any
    map to 384x512 itself, so a smaller map (e.g. the render size) stores the same depth in
    fewer bytes."""
    grid: int = 7
    """Cells per side of the semantic occupancy grid."""
    regions: int = 7
    """Region slots per frame (paper: 7); fewer detections are padded and masked."""
    order: str = "nearest"
    """Which ground-truth instances fill the region slots first: `nearest` or `largest`."""
    backbone: str = "efficientnet_lite0"
    """RGB encoder whose feature map the sensor region features are RoIAligned from, run on the
    frames by this stage (``resnet18``, ``efficientnet_lite0``); or ``cache``: pool from the rgb
    modality's own feature cache (``FEATURES/SPLIT/rgb``, made by ``featurize@rgb``), so no
    network runs and no video is decoded (the region stage reads parquet object columns only).
    With ``cache`` the backbone, its weights and input size are ``featurize.rgb``'s (this
    mapping's ``backbone_weights`` and ``input_size`` are ignored), the stage refuses an rgb
    cache made from another dataset, subset or encoder than ``featurize.rgb`` asks for, and the
    region cache records the rgb cache's fingerprint (``rgb_cache`` in its meta.json)."""
    backbone_weights: str = "pretrained"
    """Weights of a backbone this stage runs (same meaning as ``weights``)."""
    precision: str = "float32"
    """What the network computes in: ``float32`` (true float32: no autocast, no TF32) or
    ``bfloat16`` (``torch.autocast`` bfloat16 on channels_last tensors: AMX/AVX-512 BF16 on
    Xeons, tensor cores on GPUs; features within ~3 % of float32, README). Recorded in the
    cache as ``compute_precision``, so training refuses a cache of another precision. Only
    encoders that run a network take ``bfloat16``; a region sensor with ``backbone: cache``
    takes the rgb modality's (what its map was computed in)."""
    exclude_classes: tuple[str, ...] = ("Floor", "Wall", "Ceiling")
    """Ground-truth classes never taken as regions."""

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ConfigError(
                f"featurize source must be one of {list(SOURCES)}, got {self.source!r}"
            )
        for name in ("input_size", "map_size"):
            v = getattr(self, name)
            if len(v) != 2 or not all(isinstance(x, int) and 8 <= x <= 4096 for x in v):
                raise ConfigError(f"featurize {name} must be [height, width] in 8..4096, got {v}")
        if not 1 <= self.grid <= 64:
            raise ConfigError(f"featurize grid must be in 1..64, got {self.grid}")
        if not 1 <= self.regions <= 100:
            raise ConfigError(f"featurize regions must be in 1..100, got {self.regions}")
        if self.order not in ("nearest", "largest"):
            raise ConfigError(f"featurize order must be nearest or largest, got {self.order!r}")
        if self.precision not in PRECISIONS:
            raise ConfigError(
                f"featurize precision must be one of {list(PRECISIONS)}, got {self.precision!r}"
            )
        bad = [c for c in self.exclude_classes if c not in CLASSES]
        if bad:
            raise ConfigError(f"featurize exclude_classes: unknown classes {bad}")


@dataclass(frozen=True)
class FeaturizeConfig:
    """How frames of the rollout datasets become cached per-modality tensors."""

    modalities: tuple[str, ...] = MODALITIES
    """Modalities the stage knows (the DVC stage runs one per entry)."""
    rgb: ModalityConfig = field(default_factory=ModalityConfig)
    """The RGB encoder (paper: ResNet-18's last conv block)."""
    segmentation: ModalityConfig = field(default_factory=ModalityConfig)
    """The segmentation encoder (paper: DeepLab-v3's last conv layer, averaged)."""
    depth: ModalityConfig = field(default_factory=ModalityConfig)
    """The depth encoder (paper: a MonoDepth depth map)."""
    region: ModalityConfig = field(default_factory=ModalityConfig)
    """The region encoder (paper: Faster R-CNN's 7 most confident boxes and features)."""
    splits: tuple[str, ...] = SPLITS
    """Rollout splits to featurize, one cache each."""
    batch_size: int = 16
    """Frames per forward pass."""
    workers: int = 2
    """DataLoader processes decoding frames while the encoder runs (0: decode in this process)."""
    device: str = "cpu"
    """Torch device of the encoders (cpu, cuda, cuda:1...)."""
    threads: int = 0
    """Torch intra-op threads of the encoder process (0: torch's default)."""
    shard_size: int = 256
    """Rows per shard; an interrupted run resumes after the last finished shard."""
    dtype: str = "float16"
    """Storage type of float features (float16 or float32)."""
    max_frames: int = 0
    """Distinct states featurized per split, evenly spread over the state index (0: all)."""

    def __post_init__(self) -> None:
        bad = [m for m in self.modalities if m not in MODALITIES]
        if bad:
            raise ConfigError(f"featurize.modalities: unknown {bad}; valid: {list(MODALITIES)}")
        bad = [s for s in self.splits if s not in SPLITS]
        if bad or not self.splits:
            raise ConfigError(f"featurize.splits: bad {bad or self.splits}; valid: {list(SPLITS)}")
        if self.batch_size < 1 or self.shard_size < 1:
            raise ConfigError("featurize.batch_size and featurize.shard_size must be at least 1")
        if self.workers < 0 or self.threads < 0 or self.max_frames < 0:
            raise ConfigError("featurize.workers, threads and max_frames must be >= 0")
        if self.dtype not in ("float16", "float32"):
            raise ConfigError(f"featurize.dtype must be float16 or float32, got {self.dtype!r}")

    def modality(self, name: str) -> ModalityConfig:
        """The spec of one modality as the encoders take it. A region sensor with
        ``backbone: cache`` comes back with ``backbone: cache:<rgb encoder>`` and the rgb
        modality's weights, input size and precision: what its features were pooled from."""
        if name not in MODALITIES:
            raise ConfigError(f"unknown modality {name!r}; valid: {list(MODALITIES)}")
        spec = getattr(self, name)
        if name == "region" and spec.source == "sensor" and spec.backbone == BACKBONE_CACHE:
            from featurize.encoders import encoder_name

            rgb = self.rgb
            spec = dataclasses.replace(
                spec,
                backbone=CACHE_PREFIX + encoder_name("rgb", rgb),
                backbone_weights=rgb.weights,
                input_size=rgb.input_size,
                precision=rgb.precision,
            )
        return spec


def featurize_config(cfg: PipelineConfig | dict) -> FeaturizeConfig:
    values = dict(cfg.section("featurize") if isinstance(cfg, PipelineConfig) else cfg)
    for m in MODALITIES:
        if m in values:
            v = values[m]
            if not isinstance(v, dict):
                raise ConfigError(f"featurize.{m}: expected a mapping, got {v!r}")
            values[m] = build(ModalityConfig, v, f"featurize.{m}")
    return build(FeaturizeConfig, values, "featurize")
