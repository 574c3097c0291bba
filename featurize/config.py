"""The ``featurize`` section of ``params.yaml``: which encoder makes each modality, and how.

The section holds the stage's own keys (``FeaturizeConfig``'s fields) and one mapping per
modality, ``featurize.<name>``, built into that modality's settings class (``ModalityConfig``
or a subclass its module declares, ``featurize.registry``). A mapping is typed when that
modality is used (``FeaturizeConfig.settings``), so a stage imports only the modules of the
modalities it touches; its name is checked at once against the registered ones.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from featurize import registry
from pipeline.config import ConfigError, PipelineConfig, Section, build, did_you_mean, dumps
from pipeline.constants import SPLITS

SOURCES: tuple[str, ...] = ("model", "sensor")
PRECISIONS: tuple[str, ...] = ("float32", "bfloat16", "openvino_bfloat16")
"""Numeric paths of a network encoder (``ModalityConfig.precision``;
``featurize.expected.COMPUTE_PATHS`` documents each one)."""


def check_size(name: str, v: tuple[int, ...]) -> None:
    if len(v) != 2 or not all(isinstance(x, int) and 8 <= x <= 4096 for x in v):
        raise ConfigError(f"featurize {name} must be [height, width] in 8..4096, got {v}")


@dataclass(frozen=True)
class ModalityConfig:
    """The settings every modality has (a modality's module may add its own in a subclass).
    Keys an encoder does not use are ignored by it."""

    source: str = "model"
    """`model` (a network run on the RGB frame) or `sensor` (the simulator's own channel)."""
    encoder: str = ""
    """Encoder name in the registry (empty: the modality's default for its source)."""
    weights: str = "pretrained"
    """`pretrained` (local file or torch hub cache, else an error), `random`, or a file path."""
    input_size: tuple[int, ...] = (224, 224)
    """(height, width) the RGB frame is resized to before a network sees it."""
    precision: str = "float32"
    """What the network computes in: ``float32`` (true float32: no autocast, no TF32) or
    ``bfloat16`` (``torch.autocast`` bfloat16 on channels_last tensors: AMX/AVX-512 BF16 on
    Xeons, tensor cores on GPUs; features within ~3 % of float32, README) or
    ``openvino_bfloat16`` (the network compiled by OpenVINO for the CPU in bf16, pre-processing
    in the graph; ``featurize.openvino``). Recorded in the cache as ``compute_precision`` and
    ``compute_path``, so training refuses a cache of another precision or runtime. Only
    encoders that run a network take the bfloat16 paths."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """Keys the settings class lacks, for a modality that allows them (``Modality.extra_keys``);
    recorded in the cache's ``spec`` like every other key."""

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ConfigError(
                f"featurize source must be one of {list(SOURCES)}, got {self.source!r}"
            )
        check_size("input_size", self.input_size)
        if self.precision not in PRECISIONS:
            raise ConfigError(
                f"featurize precision must be one of {list(PRECISIONS)}, got {self.precision!r}"
            )


def settings_record(spec: ModalityConfig) -> dict:
    """A modality's resolved settings as a cache's meta.json holds them (``spec``): every key
    the encoder takes, extra keys included."""
    values = {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec) if f.name != "extra"}
    return json.loads(dumps({**values, **dict(spec.extra)}))


def build_settings(modality: registry.Modality, values: Mapping[str, Any]) -> ModalityConfig:
    """``featurize.<name>`` as ``modality.settings``: unknown keys refused by name, unless the
    modality allows extra keys (then kept in ``extra``)."""
    where = f"featurize.{modality.name}"
    if isinstance(values, modality.settings):
        return values
    if not isinstance(values, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {values!r}")
    known = {f.name for f in dataclasses.fields(modality.settings) if f.init} - {"extra"}
    values = dict(values)
    extra = {k: values.pop(k) for k in list(values) if k not in known and modality.extra_keys}
    unknown = sorted(set(values) - known, key=str)
    if unknown:
        bad = ", ".join(f"{where}.{k}{did_you_mean(k, known)}" for k in unknown)
        raise ConfigError(f"unknown setting(s) {bad}; valid keys of {where}: {sorted(known)}")
    spec = build(modality.settings, values, where)
    return dataclasses.replace(spec, extra=extra) if extra else spec


def _check_names(names, where: str) -> None:
    known = registry.modality_names()
    for n in names:
        if n not in known:
            raise ConfigError(
                f"{where}: unknown modality {n!r}{did_you_mean(n, known)}; registered: "
                f"{list(known)}"
            )


@dataclass(frozen=True)
class FeaturizeConfig:
    """How frames of the rollout datasets become cached per-modality tensors."""

    modalities: tuple[str, ...] = field(default_factory=registry.modality_names)
    """Modalities the stage knows (the DVC stage runs one per entry); default: all registered."""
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
    modality_settings: Mapping[str, Any] = field(default_factory=dict)
    """``featurize.<name>`` of each modality that has one (a mapping, or its settings object);
    a modality without one takes its settings class's defaults."""

    def __post_init__(self) -> None:
        _check_names(self.modalities, "featurize.modalities")
        _check_names(self.modality_settings, "featurize")
        bad = [s for s in self.splits if s not in SPLITS]
        if bad or not self.splits:
            raise ConfigError(f"featurize.splits: bad {bad or self.splits}; valid: {list(SPLITS)}")
        if self.batch_size < 1 or self.shard_size < 1:
            raise ConfigError("featurize.batch_size and featurize.shard_size must be at least 1")
        if self.workers < 0 or self.threads < 0 or self.max_frames < 0:
            raise ConfigError("featurize.workers, threads and max_frames must be >= 0")
        if self.dtype not in ("float16", "float32"):
            raise ConfigError(f"featurize.dtype must be float16 or float32, got {self.dtype!r}")

    def settings(self, name: str) -> ModalityConfig:
        """``featurize.<name>`` typed by the modality's settings class (its module imported)."""
        try:
            modality = registry.load(name)
        except registry.UnknownModalityError as e:
            raise ConfigError(str(e)) from None
        return build_settings(modality, self.modality_settings.get(name, {}))

    def modality(self, name: str) -> ModalityConfig:
        """The settings of one modality as its encoders take them: ``settings(name)``, resolved
        by the modality where they depend on another's (a region sensor pooling from the rgb
        cache takes the rgb encoder's name, weights, input size and precision)."""
        spec = self.settings(name)
        resolve = registry.load(name).resolve
        return resolve(spec, self) if resolve is not None else spec

    def with_settings(self, **specs: Any) -> FeaturizeConfig:
        """A copy with ``featurize.<name>`` replaced for each keyword."""
        return dataclasses.replace(self, modality_settings={**self.modality_settings, **specs})

    def check(self) -> None:
        """Type every listed modality's settings (imports all their modules)."""
        for name in dict.fromkeys([*self.modalities, *self.modality_settings]):
            self.modality(name)


def featurize_config(cfg: PipelineConfig | dict) -> FeaturizeConfig:
    """The ``featurize`` section: its own keys, and one mapping per registered modality."""
    section = cfg.section("featurize") if isinstance(cfg, PipelineConfig) else cfg
    origin = getattr(section, "origin", {})
    own = {f.name for f in dataclasses.fields(FeaturizeConfig)} - {"modality_settings"}
    names = registry.modality_names()
    values, per = {}, {}
    for k, v in dict(section).items():
        if k in own:
            values[k] = v
        elif k in names:
            if not isinstance(v, Mapping):
                raise ConfigError(f"featurize.{k}: expected a mapping, got {v!r}")
            per[k] = dict(v)
        elif isinstance(v, Mapping):
            where = origin.get(k, "featurize")
            raise ConfigError(
                f"{where}.{k}: unknown modality {k!r}{did_you_mean(k, names)}; registered: "
                f"{list(names)}"
            )
        else:
            values[k] = v  # refused by ``build``, naming the valid keys
    values = Section(values, origin, getattr(section, "source", ""))
    return dataclasses.replace(build(FeaturizeConfig, values, "featurize"), modality_settings=per)
