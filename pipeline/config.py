"""Typed configuration read from ``params.yaml``.

``params.yaml`` holds one section per stage (``scenes``, ``render``, ...) with the values of the
paper's scale, and ``profiles.NAME`` that override single keys of those sections. That is the
only level of composition: a setting is found either in its section or in the active profile.
The active profile is ``profile:`` in ``params.yaml`` unless a command names another.
"""

from __future__ import annotations

import dataclasses
import difflib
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
    source: str = "procedural"
    """`procedural` (this simulator) or `savn` (SAVN's AI2-THOR release, imported from `savn_dir`)."""
    savn_dir: str = ""
    """SAVN's checkout or its data/ folder, read when `source` is `savn` (README: SAVN's release)."""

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
        if self.source not in ("procedural", "savn"):
            raise ConfigError(f"scenes.source must be procedural or savn, got {self.source!r}")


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


def did_you_mean(name: str, valid: typing.Iterable[str]) -> str:
    """`` (did you mean 'render'?)`` when ``name`` is close to one of ``valid``, else ``""``."""
    close = difflib.get_close_matches(str(name), [str(v) for v in valid], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class Section(dict):
    """A resolved section's values, remembering where in ``params.yaml`` each key was set."""

    def __init__(self, values: Mapping[str, Any], origin: Mapping[str, str], source: str):
        super().__init__(values)
        self.origin = dict(origin)
        """Key -> the mapping it was set in (``render`` or ``profiles.tiny.render``)."""
        self.source = source
        """The params file."""


def build(cls: type, values: Mapping[str, Any] | None, section: str) -> Any:
    """Build dataclass ``cls`` from a mapping, refusing unknown keys by name."""
    origin = getattr(values, "origin", {})
    source = getattr(values, "source", "")
    where = f"{source}: " if source else ""
    values = dict(values or {})
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(names), key=str)
    if unknown:
        bad = ", ".join(f"{origin.get(k, section)}.{k}{did_you_mean(k, names)}" for k in unknown)
        raise ConfigError(
            f"{where}unknown setting(s) {bad}; valid keys of {section}: {sorted(names)}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {
        k: _coerce(hints[k], v, f"{where}{origin.get(k, section)}.{k}") for k, v in values.items()
    }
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
    origins: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    """Section -> key -> where in ``params.yaml`` it was set (for error messages)."""
    source: str = str(DEFAULT_PARAMS)
    """The params file this was read from."""

    def to_dict(self) -> dict[str, Any]:
        return {"profile": self.profile, **{k: v for k, v in self.sections.items()}}

    def section(self, name: str) -> dict[str, Any]:
        """A stage's own section; ``name`` must be registered in :data:`STAGE_SECTIONS`."""
        if name not in TYPED_SECTIONS and name not in STAGE_SECTIONS:
            raise KeyError(
                f"section {name!r} is not registered: add it to pipeline.config.STAGE_SECTIONS "
                "so that params.yaml may hold it"
            )
        return Section(self.sections.get(name, {}), self.origins.get(name, {}), self.source)


TYPED_SECTIONS: dict[str, type] = {
    "scenes": ScenesConfig,
    "render": RenderConfig,
    "visibility": VisibilityConfig,
    "episodes": EpisodesConfig,
}

STAGE_SECTIONS: dict[str, str] = {
    "speech": "pipeline.speech.config",
    "rollouts": "pipeline.rollouts.config",
    "featurize": "featurize.config",
    "train": "train.config",
    "variants": "train.config",
}
"""Sections a stage parses itself with ``cfg.section(NAME)``, and the module that does.

Together with :data:`TYPED_SECTIONS` these are the only sections ``params.yaml`` may hold, so a
typo'd section is refused instead of silently leaving a stage on its defaults. ``section()``
refuses a name missing here, and a test checks this table against every ``section("...")`` call
in the code, so the two cannot drift apart."""

TOP_LEVEL_KEYS = ("profile", "profiles")
"""Keys of ``params.yaml`` that are not sections."""


def known_sections() -> list[str]:
    return [*TYPED_SECTIONS, *STAGE_SECTIONS]


def read_params(path: Path | str = DEFAULT_PARAMS) -> dict[str, Any]:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path} not found: run from the repository root or pass --params")
    if path.is_dir():
        raise ConfigError(f"{path} is a folder: pass the params.yaml file with --params")
    try:
        with path.open() as f:
            data = yaml.safe_load(f) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path} is not valid YAML: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def _check_section_name(name: Any, where: str, source: str) -> None:
    valid = known_sections()
    if name not in valid:
        raise ConfigError(
            f"{source}: unknown section '{where}{name}'{did_you_mean(name, valid)}; "
            f"valid sections: {sorted(valid)}"
        )


def resolve(
    params: Mapping[str, Any], profile: str | None = None, source: str = str(DEFAULT_PARAMS)
) -> dict[str, Any]:
    """Merge ``profiles[profile]`` over the base sections (one level, key by key).

    Every section name, at the top level and in every profile, must be a known section."""
    profile, resolved, _ = _resolve(params, profile, source)
    return {"profile": profile, **resolved}


def _resolve(
    params: Mapping[str, Any], profile: str | None, source: str
) -> tuple[str, dict[str, dict[str, Any]], dict[str, dict[str, str]]]:
    """The active profile, its resolved sections, and where each key of them was set."""
    profiles = params.get("profiles") or {}
    if not isinstance(profiles, dict):
        raise ConfigError(f"{source}: profiles: expected a mapping of profile names")
    for name, value in params.items():
        if name in TOP_LEVEL_KEYS:
            continue
        _check_section_name(name, "", source)
        if value is not None and not isinstance(value, dict):
            raise ConfigError(f"{source}: {name}: expected a mapping of settings, got {value!r}")
    for name, sections in profiles.items():
        if sections is not None and not isinstance(sections, dict):
            raise ConfigError(f"{source}: profiles.{name}: expected a mapping of sections")
        for section, overrides in (sections or {}).items():
            _check_section_name(section, f"profiles.{name}.", source)
            if overrides is not None and not isinstance(overrides, dict):
                raise ConfigError(f"{source}: profiles.{name}.{section}: expected a mapping")
    profile = profile or params.get("profile") or "default"
    if profile not in profiles:
        raise ConfigError(
            f"{source}: unknown profile {profile!r}{did_you_mean(profile, profiles)}; "
            f"valid: {sorted(profiles)}"
        )
    resolved: dict[str, Any] = {
        k: dict(v or {}) for k, v in params.items() if k not in TOP_LEVEL_KEYS
    }
    origins = {k: dict.fromkeys(v, k) for k, v in resolved.items()}
    for section, overrides in (profiles[profile] or {}).items():
        resolved[section] = {**resolved.get(section, {}), **(overrides or {})}
        origins.setdefault(section, {}).update(
            dict.fromkeys(overrides or {}, f"profiles.{profile}.{section}")
        )
    return profile, resolved, origins


def load_config(
    profile: str | None = None, params_path: Path | str = DEFAULT_PARAMS
) -> PipelineConfig:
    source = str(params_path)
    profile, sections, origins = _resolve(read_params(params_path), profile, source)
    typed = {}
    for name, cls in TYPED_SECTIONS.items():
        values = Section(sections.get(name, {}), origins.get(name, {}), source)
        try:
            typed[name] = build(cls, values, name)
        except ConfigError as e:
            msg = str(e)
            raise ConfigError(msg if msg.startswith(source) else f"{source}: {msg}") from None
        sections[name] = dataclasses.asdict(typed[name])
    return PipelineConfig(
        profile=profile, sections=sections, origins=origins, source=source, **typed
    )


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
