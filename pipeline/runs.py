"""Names of training runs: one variant trained with one seed.

A run's name is its DVC stage item (``train@NAME``, ``evaluate@NAME``) and its folder under
``datasets/models`` and ``datasets/eval``. Seed 0 keeps the variant's own name, so a profile
with one seed has the folders it always had.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

SEED_SUFFIX = "-seed"


def run_name(variant: str, seed: int) -> str:
    """``baseline`` for seed 0, ``baseline-seed2`` for seed 2."""
    if seed < 0:
        raise ValueError(f"a training seed is >= 0, got {seed}")
    return variant if seed == 0 else f"{variant}{SEED_SUFFIX}{seed}"


def parse_run_name(name: str) -> tuple[str, int]:
    """``run_name``'s inverse: ``baseline-seed2`` -> (``baseline``, 2), ``depth`` -> (``depth``, 0)."""
    variant, sep, seed = name.rpartition(SEED_SUFFIX)
    if sep and variant and seed.isdigit() and str(int(seed)) == seed and int(seed) > 0:
        return variant, int(seed)
    return name, 0


def runs(variants: list[str], seeds: list[int]) -> list[tuple[str, str, int]]:
    """(name, variant, seed) of every run, variant by variant, seeds in the given order."""
    return [(run_name(v, s), v, s) for v in variants for s in seeds]


def trained_variants(params: Mapping[str, Any]) -> list[str]:
    """The variants a profile trains: ``train.variants``, or every one when it is empty."""
    every = list((params.get("variants") or {}).keys())
    return list((params.get("train") or {}).get("variants") or every)


def trained_runs(params: Mapping[str, Any]) -> list[tuple[str, str, int]]:
    """(name, variant, seed) of every run a profile trains: each trained variant with each of
    ``train.seeds``."""
    seeds = list((params.get("train") or {}).get("seeds") or [0])
    return runs(trained_variants(params), seeds)
