"""Intervals for Table II rows trained with several seeds and evaluated on shared episodes.

A row's score varies with the seed it was trained with and with the episodes it is scored on.
``row_interval`` resamples both (a two-level bootstrap: seeds with replacement, then episodes
with replacement, the same episode draw for every seed, since all seeds play the same
episodes). ``paired_difference`` compares two rows on identical episodes: each bootstrap draw
takes one episode resample shared by both rows and an independent seed resample per row (the
seeds of two rows are independent training runs), so the episode-to-episode difficulty that
both rows see cancels out and only the rows' difference is left to vary.

With one seed the seed level is a constant and the intervals cover episodes only; the report
says how many seeds each row had. Every draw comes from a generator seeded by the caller, so a
report is the same bytes each time it is made.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

RESAMPLES = 4000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap interval."""

    mean: float
    low: float
    high: float

    def as_list(self) -> list[float]:
        return [self.mean, self.low, self.high]


def _as_matrix(values: Sequence[Sequence[float]] | np.ndarray, what: str) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"{what}: expected a (seeds, episodes) array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{what}: contains NaN or infinite values")
    return x


def _episode_weights(n_episodes: int, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """(resamples, episodes) counts of each episode in each bootstrap draw, divided by E."""
    counts = rng.multinomial(n_episodes, np.full(n_episodes, 1.0 / n_episodes), size=resamples)
    return counts / n_episodes


def _seed_means(x: np.ndarray, weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(resamples,) means over a seed resample of the episode-resampled per-seed means."""
    per_seed = weights @ x.T  # (resamples, seeds)
    seeds = x.shape[0]
    pick = rng.integers(0, seeds, size=(weights.shape[0], seeds))
    return np.take_along_axis(per_seed, pick, axis=1).mean(axis=1)


def _interval(point: float, draws: np.ndarray, confidence: float) -> Interval:
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(draws, [tail, 1.0 - tail])
    return Interval(float(point), float(low), float(high))


def row_interval(
    values: Sequence[Sequence[float]] | np.ndarray,
    seed: int = 0,
    resamples: int = RESAMPLES,
    confidence: float = CONFIDENCE,
) -> Interval:
    """Mean of a row's (seeds, episodes) scores with a two-level bootstrap interval."""
    x = _as_matrix(values, "row")
    rng = np.random.default_rng(seed)
    weights = _episode_weights(x.shape[1], resamples, rng)
    return _interval(x.mean(), _seed_means(x, weights, rng), confidence)


def paired_difference(
    row: Sequence[Sequence[float]] | np.ndarray,
    reference: Sequence[Sequence[float]] | np.ndarray,
    seed: int = 0,
    resamples: int = RESAMPLES,
    confidence: float = CONFIDENCE,
) -> Interval:
    """``row`` minus ``reference`` on the same episodes (columns aligned), with its interval.

    The two rows may have different numbers of seeds, never different episodes."""
    a = _as_matrix(row, "row")
    b = _as_matrix(reference, "reference")
    if a.shape[1] != b.shape[1]:
        raise ValueError(
            f"paired difference needs the same episodes: {a.shape[1]} against {b.shape[1]}"
        )
    rng = np.random.default_rng(seed)
    weights = _episode_weights(a.shape[1], resamples, rng)
    draws = _seed_means(a, weights, rng) - _seed_means(b, weights, rng)
    return _interval(a.mean() - b.mean(), draws, confidence)


def aligned(
    per_seed: Mapping[int, Mapping[str, float]], episode_ids: Sequence[str] | None = None
) -> tuple[list[str], np.ndarray]:
    """Per-seed ``{episode_id: value}`` maps as one (seeds, episodes) array in a shared order.

    Every seed must have played exactly the same episodes (and ``episode_ids`` when given):
    a mismatch is an error naming the seed and what differs, never a silent intersection."""
    if not per_seed:
        raise ValueError("no seeds to align")
    seeds = sorted(per_seed)
    ids = sorted(episode_ids) if episode_ids is not None else sorted(per_seed[seeds[0]])
    want = set(ids)
    for s in seeds:
        have = set(per_seed[s])
        if have != want:
            missing, extra = sorted(want - have), sorted(have - want)
            raise ValueError(
                f"seed {s} played other episodes than the reference set: "
                f"missing {missing[:3]}{'...' if len(missing) > 3 else ''} ({len(missing)}), "
                f"extra {extra[:3]}{'...' if len(extra) > 3 else ''} ({len(extra)}); "
                "evaluate every row and seed on the same episodes"
            )
    return ids, np.array([[per_seed[s][i] for i in ids] for s in seeds], dtype=np.float64)
