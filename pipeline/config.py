"""Typed configuration read from ``params.yaml``.

``params.yaml`` holds the resolved sections of one profile (``scenes``, ``render``, ...), what
the stages read key by key, and ``profile:``, the profile they were composed for. It is written
from ``conf/``: ``conf/config.yaml`` holds the paper's scale and ``conf/profile/NAME.yaml`` a
profile's overrides of single keys, composed by Hydra exactly as DVC composes them
(``dvc exp run -S profile=NAME``) or by ``python -m pipeline profile NAME``. A command run with
``--profile NAME`` for another profile than the file's composes that profile from the ``conf/``
beside the file, the same composition.
"""

from __future__ import annotations

import copy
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
    """A resolved section's values, remembering the file and section they were read from."""

    def __init__(self, values: Mapping[str, Any], origin: Mapping[str, str], source: str):
        super().__init__(values)
        self.origin = dict(origin)
        """Key -> the section it belongs to (``render``), for error messages."""
        self.source = source
        """The params file (or the profile's conf/ files) it was read from."""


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
    """Section -> key -> the section it belongs to (for error messages)."""
    source: str = str(DEFAULT_PARAMS)
    """The params file this was read from, or the profile's conf/ files it was composed from."""

    def to_dict(self) -> dict[str, Any]:
        return {"profile": self.profile, **{k: v for k, v in self.sections.items()}}

    def with_setting(self, section: str, key: str, value: Any) -> PipelineConfig:
        """This config with ``section.key`` set to ``value`` (a command-line override, e.g.
        ``train --seed``); only for sections a stage parses itself."""
        if section not in STAGE_SECTIONS:
            raise KeyError(f"with_setting: {section!r} is not a stage-parsed section")
        sections = {**self.sections, section: {**self.sections.get(section, {}), key: value}}
        origins = {**self.origins, section: {**self.origins.get(section, {}), key: "command line"}}
        return dataclasses.replace(self, sections=sections, origins=origins)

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
    "perception": "perception.config",
}
"""Sections a stage parses itself with ``cfg.section(NAME)``, and the module that does.

Together with :data:`TYPED_SECTIONS` these are the only sections ``params.yaml`` may hold, so a
typo'd section is refused instead of silently leaving a stage on its defaults. ``section()``
refuses a name missing here, and a test checks this table against every ``section("...")`` call
in the code, so the two cannot drift apart."""

PROFILE_KEY = "profile"
"""The one key of ``params.yaml`` that is not a section: the profile it was composed for."""

CONF_DIR = "conf"
"""Where the profiles are, beside ``params.yaml`` (Hydra's config folder, DVC's default)."""
CONFIG_NAME = "config"
"""``conf/config.yaml``: the paper's scale and the defaults list (DVC's ``hydra.config_name``)."""
PROFILE_GROUP = "profile"
"""The config group of the profiles: ``conf/profile/NAME.yaml``, chosen by ``profile=NAME``."""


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


def _check_section_name(name: Any, source: str) -> None:
    valid = known_sections()
    if name not in valid:
        raise ConfigError(
            f"{source}: unknown section '{name}'{did_you_mean(name, valid)}; "
            f"valid sections: {sorted(valid)}"
        )


def _display(path: Path) -> str:
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def conf_dir_of(params_path: Path | str) -> Path:
    """The ``conf/`` folder the profiles of ``params_path`` are composed from (beside it)."""
    return Path(params_path).resolve().parent / CONF_DIR


def profile_names(conf: Path | str = CONF_DIR) -> list[str]:
    return sorted(p.stem for p in (Path(conf) / PROFILE_GROUP).glob("*.yaml"))


def _conf_signature(conf: Path) -> tuple:
    return tuple(sorted((str(p), p.stat().st_mtime_ns) for p in conf.rglob("*.yaml")))


def compose(
    profile: str, conf: Path | str = CONF_DIR, overrides: typing.Sequence[str] = ()
) -> dict[str, Any]:
    """The ``params.yaml`` of ``profile``: ``conf/config.yaml`` with ``conf/profile/NAME.yaml``
    over it, then ``overrides`` (Hydra's syntax, ``train.episodes=64``), as plain data.

    These are the calls DVC makes for ``dvc exp run -S profile=NAME -S ...`` (Hydra's compose
    API on ``conf/config.yaml``), so the CLI's ``--profile NAME`` and DVC agree."""
    conf = Path(conf).resolve()
    if not (conf / f"{CONFIG_NAME}.yaml").is_file():
        raise ConfigError(
            f"{_display(conf / CONFIG_NAME)}.yaml not found: the profiles are composed from "
            f"{CONF_DIR}/ beside params.yaml"
        )
    names = profile_names(conf)
    if profile not in names:
        raise ConfigError(
            f"unknown profile {profile!r}{did_you_mean(profile, names)}; valid: {names} "
            f"({_display(conf / PROFILE_GROUP)}/NAME.yaml)"
        )
    key = (str(conf), profile, tuple(overrides), _conf_signature(conf))
    if key not in _COMPOSED:
        _COMPOSED[key] = _hydra_compose(conf, [f"{PROFILE_GROUP}={profile}", *overrides])
    data = copy.deepcopy(_COMPOSED[key])
    if data.get(PROFILE_KEY) != profile:
        raise ConfigError(
            f"{_display(conf / PROFILE_GROUP / profile)}.yaml must set `{PROFILE_KEY}: {profile}` "
            f"(it composes to {data.get(PROFILE_KEY)!r})"
        )
    return data


_COMPOSED: dict[tuple, dict[str, Any]] = {}


def _hydra_compose(conf: Path, overrides: list[str]) -> dict[str, Any]:
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(str(conf), version_base=None):
            cfg = hydra_compose(config_name=CONFIG_NAME, overrides=overrides)
        OmegaConf.resolve(cfg)
        return OmegaConf.to_container(cfg)
    except (HydraException, OmegaConfBaseException) as e:
        raise ConfigError(
            f"{_display(conf)}: cannot compose {overrides}: {' '.join(str(e).split())}"
        ) from None


def dump_params(data: Mapping[str, Any]) -> str:
    """``params.yaml``'s text for composed ``data``, byte for byte what DVC's composition
    writes (OmegaConf's YAML)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(OmegaConf.create(dict(data)))


def write_params(
    profile: str,
    params_path: Path | str = DEFAULT_PARAMS,
    overrides: typing.Sequence[str] = (),
) -> dict[str, Any]:
    """Compose ``profile`` from the ``conf/`` beside ``params_path`` and write it there
    atomically (a reader never sees half a file); the composed data is returned."""
    from pipeline.outputs import write_text

    data = compose(profile, conf_dir_of(params_path), overrides)
    _check_sections(data, str(params_path))
    write_text(Path(params_path), dump_params(data))
    return data


def _check_sections(data: Mapping[str, Any], source: str) -> None:
    if "profiles" in data:
        raise ConfigError(
            f"{source}: `profiles:` is not a section: profiles are conf/profile/NAME.yaml, "
            "and params.yaml holds one profile composed (`python -m pipeline profile NAME`)"
        )
    for name, value in data.items():
        if name == PROFILE_KEY:
            continue
        _check_section_name(name, source)
        if value is not None and not isinstance(value, dict):
            raise ConfigError(f"{source}: {name}: expected a mapping of settings, got {value!r}")


def resolved_params(
    profile: str | None = None, params_path: Path | str = DEFAULT_PARAMS
) -> tuple[str, dict[str, Any], str]:
    """The active profile, its sections and where they were read from.

    Without ``profile`` (or naming the file's own) that is ``params_path`` as it is, with any
    ``dvc exp run -S`` overrides in it; another profile is composed from ``conf/``."""
    path = Path(params_path)
    data = read_params(path)
    source = str(path)
    have = data.get(PROFILE_KEY)
    if profile is not None and profile != have:
        conf = conf_dir_of(path)
        if not (conf / f"{CONFIG_NAME}.yaml").is_file():
            raise ConfigError(
                f"{path} holds profile {have!r}, not {profile!r}, and there is no {CONF_DIR}/ "
                f"beside it to compose {profile!r} from: pass a params file composed for it "
                f"(pipeline.config.compose, `python -m pipeline profile {profile}`) or drop --profile"
            )
        data = compose(profile, conf)
        source = f"{_display(conf / PROFILE_GROUP / profile)}.yaml over {_display(conf / CONFIG_NAME)}.yaml"
    _check_sections(data, source)
    if not isinstance(data.get(PROFILE_KEY), str):
        raise ConfigError(
            f"{source}: no `{PROFILE_KEY}:` naming the profile it was composed for; compose it "
            "with `python -m pipeline profile NAME`"
        )
    sections = {k: dict(v or {}) for k, v in data.items() if k != PROFILE_KEY}
    return data[PROFILE_KEY], sections, source


def load_config(
    profile: str | None = None, params_path: Path | str = DEFAULT_PARAMS
) -> PipelineConfig:
    profile, sections, source = resolved_params(profile, params_path)
    origins = {k: dict.fromkeys(v, k) for k, v in sections.items()}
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
