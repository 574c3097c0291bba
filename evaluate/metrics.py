"""Success rate and SPL with 95% intervals, for All and L >= 5 and per room type.

SPL (Anderson et al. 2018) = mean of S_i * P_i / max(L_i, P_i), where P_i is the optimal
length and L_i the episode's length, both counted as SAVN counts them (actions including the
final Done). The MVV-IN paper writes the fraction upside down; that is a typo.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from pipeline.protocol import HARD_MIN_LENGTH, is_hard, spl_terms

__all__ = ["HARD_MIN_LENGTH", "evaluate_metrics", "spl_terms", "summarize"]

Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion (well behaved at 0 and 1, unlike mean +- 1.96 se)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_interval(values: np.ndarray, z: float = Z95) -> tuple[float, float]:
    """Normal-approximation interval of a mean, clipped to [0, 1] (SPL lies in [0, 1])."""
    values = np.asarray(values, dtype=float)
    n = len(values)
    if n == 0:
        return (math.nan, math.nan)
    if n == 1:
        return (float(values[0]), float(values[0]))
    half = z * values.std(ddof=1) / math.sqrt(n)
    m = values.mean()
    return (max(0.0, m - half), min(1.0, m + half))


def summarize(episodes: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Metrics of a list of episode records (``success``, ``episode_length``, ``optimal_length``)."""
    eps = list(episodes)
    n = len(eps)
    if n == 0:
        return {
            "episodes": 0,
            "success": math.nan,
            "spl": math.nan,
            "success_ci": [math.nan] * 2,
            "spl_ci": [math.nan] * 2,
        }
    s = np.array([bool(e["success"]) for e in eps])
    spl = spl_terms(s, [e["episode_length"] for e in eps], [e["optimal_length"] for e in eps])
    return {
        "episodes": n,
        "success": float(s.mean()),
        "success_ci": list(wilson_interval(int(s.sum()), n)),
        "spl": float(spl.mean()),
        "spl_ci": list(mean_interval(spl)),
    }


def evaluate_metrics(episodes: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """All, L >= 5, and per room type (each with All and L >= 5)."""
    eps = list(episodes)
    hard = [e for e in eps if is_hard(e["optimal_length"])]
    out: dict[str, Any] = {"all": summarize(eps), "hard": summarize(hard), "by_room_type": {}}
    for rt in sorted({e["room_type"] for e in eps}):
        mine = [e for e in eps if e["room_type"] == rt]
        out["by_room_type"][rt] = {
            "all": summarize(mine),
            "hard": summarize([e for e in mine if is_hard(e["optimal_length"])]),
        }
    return out
