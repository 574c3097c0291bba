"""What produced an output: the settings its stage reads, package versions, input fingerprints.

Nothing here changes from run to run or machine to machine (no times, no host, no code
revision): outputs that DVC hashes embed it, and the same inputs must give the same bytes.
Which settings a stage reads is :func:`stage_params`, the table dvc.yaml's ``params:`` are
generated from (``python -m pipeline dvc-yaml``), so a setting that changes an output's bytes
is one DVC reruns the stage for, and a setting that does not is one it does not.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES = ("numpy", "torch", "embreex", "lerobot", "dvc", "mcap", "nltk", "opencv-python-headless")

SCENE_SECTIONS = ("scenes", "render", "visibility")
"""What a stored scene is checked against when a stage loads it (``get_scene``)."""

FEATURIZE_SHARED_EXCLUDED = ("modalities",)
"""Shared featurize keys no single cache depends on (which caches exist is dvc.yaml's matter)."""

EXECUTION_KEYS = ("rollouts.workers", "featurize.workers")
"""Settings of how a stage runs, not of what it makes: the processes that render frames or
decode them, whose number changes no byte of the outputs (tests compare runs with different
numbers). They are kept out of every stage's params, so changing one reruns nothing, and out of
the provenance an output embeds."""


def execution_keys(section: str) -> frozenset[str]:
    """The keys of params section ``section`` that are :data:`EXECUTION_KEYS`."""
    return frozenset(k.partition(".")[2] for k in EXECUTION_KEYS if k.startswith(f"{section}."))


CACHE_CHECK_KEYS = ("featurize.max_frames", "featurize.dtype")
"""Shared featurize keys a cache is checked against by the stages that read it, besides the
modality's own mapping."""


def package_versions() -> dict[str, str | None]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def file_fingerprint(path: Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def _sections(cfg: Any) -> dict[str, Any]:
    if hasattr(cfg, "to_dict"):
        cfg = cfg.to_dict()
    return {k: v for k, v in dict(cfg).items() if k != "profile"}


def featurize_keys(params: Mapping[str, Any], modality: str) -> list[str]:
    """What ``featurize@modality`` reads: its own mapping, the mappings of the caches it reads,
    and the shared keys (not the other modalities' mappings)."""
    from pipeline.caches import cache_inputs

    section = params.get("featurize") or {}
    own = [modality, *cache_inputs(modality, params)]
    shared = [
        k
        for k, v in section.items()
        if not isinstance(v, Mapping) and k not in FEATURIZE_SHARED_EXCLUDED
    ]
    return [f"featurize.{m}" for m in dict.fromkeys(own) if m in section] + [
        f"featurize.{k}" for k in shared
    ]


def cache_check_keys(params: Mapping[str, Any], caches: list[str]) -> list[str]:
    """What a stage that opens ``caches`` checks them against (their modalities' mappings,
    those of the caches they were made from, and the numeric storage)."""
    from pipeline.caches import cache_inputs

    section = params.get("featurize") or {}
    names: list[str] = []
    for c in caches:
        names += [c, *cache_inputs(c, params)]
    own = [f"featurize.{m}" for m in dict.fromkeys(names) if m in section]
    return own + [k for k in CACHE_CHECK_KEYS if k.split(".")[1] in section]


KEYWORD_TRAINING_KEYS = ("keyword_clips", "keyword_epochs", "keyword_hidden", "keyword_seed")


def stage_params(stage: str, params: Mapping[str, Any]) -> list[str]:
    """The params keys (``section`` or ``section.key``) stage ``stage`` reads, ``NAME@ITEM``
    for a matrix stage (``featurize@rgb``, ``train@baseline``); a bare ``train``,
    ``evaluate`` or ``featurize`` reads the sections of every item whole. No
    :data:`EXECUTION_KEYS`: a section holding one is listed key by key without it."""
    params = _sections(params)
    out = []
    for key in _stage_params(stage, params):
        section, _, sub = key.partition(".")
        held = execution_keys(section)
        if sub:
            out += [] if sub in held else [key]
        elif held and isinstance(params.get(section), Mapping):
            out += [f"{section}.{k}" for k in params[section] if k not in held]
        else:
            out.append(key)
    return out


def _stage_params(stage: str, params: Mapping[str, Any]) -> list[str]:
    name, _, item = stage.partition("@")
    if not item and name == "featurize":
        return ["featurize", "render"]
    if not item and name in ("train", "evaluate"):
        # Every variant's: the sections whole, which imports no modality module.
        extra = ["episodes"] if name == "evaluate" else []
        return [*SCENE_SECTIONS, *extra, "train", "variants", "featurize"]
    if name == "scenes":
        return list(SCENE_SECTIONS)
    if name == "rollouts":
        return [*SCENE_SECTIONS, "rollouts"]
    if name == "featurize":
        return [*featurize_keys(params, item), "render"]
    if name == "speech":
        return ["speech"]
    if name == "speech_keywords":
        # What the classifier's training commands are drawn from; the voices it must not use.
        keys = ("dev_voices", "test_voices", "whisper_model", "denoise", *KEYWORD_TRAINING_KEYS)
        return [f"speech.{k}" for k in keys]
    if name == "perception":
        return [*SCENE_SECTIONS, "rollouts", "perception"]
    if name == "commands":
        return [*SCENE_SECTIONS, "episodes", "speech"]
    # One run's stages (a variant and a seed, ``pipeline.runs.run_name``) read every training
    # setting but the lists of variants and seeds trained; their command names the seed.
    train = [f"train.{k}" for k in params.get("train") or {} if k not in RUN_LIST_KEYS]
    if name in ("train", "evaluate"):
        from pipeline.caches import variant_caches
        from pipeline.runs import parse_run_name

        variant, _ = parse_run_name(item)
        caches = variant_caches(params, variant)
        extra = ["episodes"] if name == "evaluate" else []
        return [
            *SCENE_SECTIONS,
            *extra,
            *train,
            f"variants.{variant}",
            *cache_check_keys(params, caches),
        ]
    if name == "reference":
        return [*SCENE_SECTIONS, "episodes"]
    if name == "report":
        from pipeline.runs import trained_variants

        return [
            "train.variants",
            "train.seeds",
            *(f"variants.{v}" for v in trained_variants(params)),
        ]
    raise KeyError(f"no stage {stage!r} in pipeline.provenance.stage_params")


RUN_LIST_KEYS = ("variants", "seeds", "seed")
"""``train`` keys a single run's stages do not depend on: which variants and seeds a profile
trains, and ``seed``, which the stage's command gives (``--seed``)."""


def select(params: Mapping[str, Any], keys: list[str]) -> dict[str, Any]:
    """The values of ``keys`` (``section`` or ``section.key``), nested as in params.yaml."""
    out: dict[str, Any] = {}
    for key in keys:
        section, _, sub = key.partition(".")
        if section not in params:
            continue
        if not sub:
            out[section] = params[section]
        elif sub in (params[section] or {}):
            out.setdefault(section, {})[sub] = params[section][sub]
    return out


def provenance(cfg: Any, stage: str, inputs: dict[str, Any] | None = None) -> dict[str, Any]:
    """What an output of ``stage`` (``train@baseline``, or ``train`` for every item) embeds:
    the settings it reads, package versions and its inputs' fingerprints."""
    params = _sections(cfg)
    keys = stage_params(stage, params)
    if stage.startswith(("train@", "evaluate@")):
        keys.append("train.seed")  # the run's own seed (``--seed``): what made the output
    return {
        "stage": stage,
        "config": select(params, keys),
        "python": sys.version.split()[0],
        "packages": package_versions(),
        "inputs": inputs or {},
    }
