"""Which feature caches a stage reads, from the modality registry and the resolved params.

Shared by dvc.yaml's generator and provenance, so that the deps DVC tracks and the settings an
output embeds are the same. Each function imports only the modality modules it asks about.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def input_cache(input_name: str) -> str:
    """The cache training input ``input_name`` reads (``region_feature`` -> ``region``)."""
    from featurize import registry

    return registry.input_cache(input_name)


SYNTHETIC = "synthetic"
"""The featurize source of generated test caches (``train.synthetic``): made from nothing."""


def _made_featurize_config(modality: str, params: Mapping[str, Any]):
    """The typed featurize section without the synthetic caches (made from nothing, so not
    checked), or None when ``modality`` itself is synthetic."""
    from featurize.config import featurize_config

    section = dict(params.get("featurize") or {})
    spec = section.get(modality)
    if isinstance(spec, Mapping) and spec.get("source") == SYNTHETIC:
        return None
    made = {k: v for k, v in section.items()
            if not (isinstance(v, Mapping) and v.get("source") == SYNTHETIC)}  # fmt: skip
    return featurize_config(made)


def cache_inputs(modality: str, params: Mapping[str, Any]) -> tuple[str, ...]:
    """The other caches ``featurize@modality`` reads under ``params``' featurize settings."""
    from featurize import registry

    fcfg = _made_featurize_config(modality, params)
    return () if fcfg is None else registry.cache_inputs(modality, fcfg)


def cache_files(modality: str, params: Mapping[str, Any]) -> tuple[str, ...]:
    """Files besides caches that ``featurize@modality`` reads (a perception checkpoint)."""
    from featurize import registry

    fcfg = _made_featurize_config(modality, params)
    return () if fcfg is None else tuple(registry.load(modality).files(fcfg.settings(modality)))


def reads_perception(params: Mapping[str, Any]) -> bool:
    """Whether a cache the profile makes reads a perception checkpoint: dvc.yaml then has the
    perception stage (and the estimate costs it)."""
    return any(cache_files(m, params) for m in featurized_modalities(params))


def caches_read(modalities: list[str], params: Mapping[str, Any]) -> list[str]:
    """``modalities`` and, transitively, the caches they were made from."""
    out: list[str] = []
    todo = list(modalities)
    while todo:
        m = todo.pop(0)
        if m not in out:
            out.append(m)
            todo += list(cache_inputs(m, params))
    return out


def variant_caches(params: Mapping[str, Any], variant: str) -> list[str]:
    """The feature caches variant ``variant``'s inputs read."""
    inputs = ((params.get("variants") or {}).get(variant) or {}).get("inputs") or []
    return list(dict.fromkeys(input_cache(i) for i in inputs))


def featurized_modalities(params: Mapping[str, Any]) -> list[str]:
    """The caches a profile makes: ``featurize.modalities`` and those its trained variants
    read (with the caches they are made from)."""
    from pipeline.runs import trained_variants

    listed = list((params.get("featurize") or {}).get("modalities") or [])
    needed = [c for v in trained_variants(params) for c in variant_caches(params, v)]
    return caches_read(list(dict.fromkeys([*listed, *needed])), params)
