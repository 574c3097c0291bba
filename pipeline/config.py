"""Typed configuration read from ``params.yaml``.

``params.yaml`` holds one section per stage (``scenes``, ``render``, ...) with the values of the
paper's scale, and ``profiles.NAME`` that override single keys of those sections. That is the
only level of composition: a setting is found either in its section or in the active profile.
The active profile is ``profile:`` in ``params.yaml`` unless a command names another.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from pipeline.constants import ROOM_TYPES, SPLIT_CAPACITY

DEFAULT_PARAMS = Path("params.yaml")


class ConfigError(ValueError):
    """A setting in ``params.yaml`` (or a command-line override) is wrong."""


@dataclass(frozen=True)
class ScenesConfig:
    """How procedural scenes are generated and split."""

    seed: int = 0
    """Base seed; a scene's own seed is derived from it and the scene id."""
    room_types: tuple[str, ...] = ROOM_TYPES
    """Room types to generate (any of kitchen, living_room, bedroom, bathroom)."""
    train_per_room_type: int = 20
    """Training scenes per room type (SAVN: 20)."""
    val_per_room_type: int = 5
    """Validation scenes per room type (SAVN: 5)."""
    test_per_room_type: int = 5
    """Test scenes per room type (SAVN: 5)."""
    agent_radius: float = 0.2
    """Radius of the agent's circular footprint in metres."""
    size_scale: float = 1.0
    """Multiplies the sampled room size (below 1 makes smaller rooms with fewer states)."""
    max_attempts: int = 50
    """Seeds tried for one scene before generation gives up."""

    def __post_init__(self) -> None:
        bad = [t for t in self.room_types if t not in ROOM_TYPES]
        if bad:
            raise ConfigError(f"scenes.room_types: unknown {bad}; valid: {list(ROOM_TYPES)}")
        for split, cap in SPLIT_CAPACITY.items():
            n = getattr(self, f"{split}_per_room_type")
            if not 0 <= n <= cap:
                raise ConfigError(f"scenes.{split}_per_room_type must be in 0..{cap}, got {n}")
        if not 0.05 <= self.agent_radius <= 0.4:
            raise ConfigError(
                f"scenes.agent_radius must be in [0.05, 0.4] m, got {self.agent_radius}"
            )
        if not 0.5 <= self.size_scale <= 1.5:
            raise ConfigError(f"scenes.size_scale must be in [0.5, 1.5], got {self.size_scale}")


@dataclass(frozen=True)
class RenderConfig:
    """The first-person camera."""

    width: int = 224
    """Image width in pixels."""
    height: int = 224
    """Image height in pixels."""
    fov_deg: float = 90.0
    """Horizontal field of view in degrees."""
    camera_height: float = 1.5
    """Camera height above the floor in metres."""

    def __post_init__(self) -> None:
        if not (8 <= self.width <= 2048 and 8 <= self.height <= 2048):
            raise ConfigError(f"render size must be 8..2048 pixels, got {self.width}x{self.height}")
        if not 20 <= self.fov_deg <= 150:
            raise ConfigError(f"render.fov_deg must be in [20, 150], got {self.fov_deg}")


@dataclass(frozen=True)
class VisibilityConfig:
    """When an object counts as visible (AI2-THOR: in view and within 1.0 m)."""

    resolution: int = 64
    """Square render size used to compute the visibility map."""
    min_pixels: int = 4
    """Pixels of the instance that must be in view, at ``resolution``."""
    max_distance: float = 1.0
    """The nearest of those pixels must be within this ray length (metres)."""

    def __post_init__(self) -> None:
        if self.resolution < 16 or self.min_pixels < 1 or self.max_distance <= 0:
            raise ConfigError(f"visibility settings out of range: {self}")


@dataclass(frozen=True)
class EpisodesConfig:
    """The seeded evaluation episode list (SAVN's protocol)."""

    seed: int = 0
    """Seed of the sampler."""
    per_room_type: int = 250
    """Episodes per room type (SAVN: 250, 1000 in all)."""
    split: str = "test"
    """Split the scenes are drawn from."""

    def __post_init__(self) -> None:
        if self.split not in SPLIT_CAPACITY:
            raise ConfigError(
                f"episodes.split must be one of {list(SPLIT_CAPACITY)}, got {self.split!r}"
            )
        if self.per_room_type < 1:
            raise ConfigError("episodes.per_room_type must be at least 1")


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return tuple(value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float, str, bool) and not isinstance(value, tp):
        raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}")
    return value


def build(cls: type, values: Mapping[str, Any] | None, section: str) -> Any:
    """Build dataclass ``cls`` from a mapping, refusing unknown keys by name."""
    values = dict(values or {})
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ConfigError(f"{section}: unknown setting(s) {unknown}; valid: {sorted(names)}")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(hints[k], v, f"{section}.{k}") for k, v in values.items()}
    return cls(**kwargs)


@dataclass(frozen=True)
class PipelineConfig:
    """Every stage's settings for one profile, resolved."""

    profile: str
    scenes: ScenesConfig = field(default_factory=ScenesConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    episodes: EpisodesConfig = field(default_factory=EpisodesConfig)
    sections: Mapping[str, Any] = field(default_factory=dict)
    """All resolved sections as plain dicts, for stages that parse their own."""

    def to_dict(self) -> dict[str, Any]:
        return {"profile": self.profile, **{k: v for k, v in self.sections.items()}}

    def section(self, name: str) -> dict[str, Any]:
        return dict(self.sections.get(name, {}))


TYPED_SECTIONS: dict[str, type] = {
    "scenes": ScenesConfig,
    "render": RenderConfig,
    "visibility": VisibilityConfig,
    "episodes": EpisodesConfig,
}


def read_params(path: Path | str = DEFAULT_PARAMS) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path} not found: run from the repository root or pass --params")
    with path.open() as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def resolve(params: Mapping[str, Any], profile: str | None = None) -> dict[str, Any]:
    """Merge ``profiles[profile]`` over the base sections (one level, key by key)."""
    profiles = params.get("profiles") or {}
    profile = profile or params.get("profile") or "default"
    if profile not in profiles:
        raise ConfigError(f"unknown profile {profile!r}; valid: {sorted(profiles)}")
    base = {k: v for k, v in params.items() if k not in ("profile", "profiles")}
    resolved: dict[str, Any] = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for section, overrides in (profiles[profile] or {}).items():
        if not isinstance(overrides, dict):
            raise ConfigError(f"profiles.{profile}.{section}: expected a mapping")
        if section not in resolved:
            raise ConfigError(
                f"profiles.{profile}.{section}: no such section; valid: {sorted(base)}"
            )
        resolved[section] = {**resolved[section], **overrides}
    return {"profile": profile, **resolved}


def load_config(
    profile: str | None = None, params_path: Path | str = DEFAULT_PARAMS
) -> PipelineConfig:
    resolved = resolve(read_params(params_path), profile)
    typed = {name: build(cls, resolved.get(name), name) for name, cls in TYPED_SECTIONS.items()}
    sections = {k: v for k, v in resolved.items() if k != "profile"}
    for name, obj in typed.items():
        sections[name] = dataclasses.asdict(obj)
    return PipelineConfig(profile=resolved["profile"], sections=sections, **typed)


def dumps(obj: Any) -> str:
    """Stable JSON, for fingerprints and provenance."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)


def _json_default(o: Any) -> Any:
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    if isinstance(o, tuple | set):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
