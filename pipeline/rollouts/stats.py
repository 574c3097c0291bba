"""LeRobot's per-episode statistics of integer features, from exact value counts.

LeRobot computes an episode's statistics when it is saved, from the whole episode at once:
for an image-shaped numeric feature (depth, masks) a histogram of 5,000 bins per column,
each filled by sorting that column of every frame. That is most of ``save_episode``'s time,
spent after the last frame, when nothing else runs. The values here are integers of at most
16 bits, so counting how often each value occurs in each column (``np.bincount``) while the
chunks arrive gives everything those statistics are made of; at the end LeRobot's own
``RunningQuantileStats`` turns the counts into its statistics. Quantiles, min, max and count are
the ones LeRobot computes; mean and std are exact (LeRobot accumulates them in float32, so its
own differ in the last digits).
"""

from __future__ import annotations

import numpy as np

_DTYPES = (np.uint8, np.uint16)


def value_counts(columns: np.ndarray, levels: int) -> np.ndarray:
    """(C, levels) int64: how often each value 0..levels-1 occurs in each column, where
    ``columns`` is (..., C) of non-negative integers below ``levels``."""
    return _value_major_counts(columns, levels).T


def _value_major_counts(columns: np.ndarray, levels: int | None = None) -> np.ndarray:
    """(V, C) int64 counts of the values 0..V-1 per column, V = ``levels`` or the largest value
    + 1 (value-major keys: the counts are only as long as the values are large)."""
    c = columns.shape[-1]
    flat = columns.reshape(-1, c)
    v = int(flat.max()) + 1 if levels is None else levels
    keys = flat.astype(np.int64) * c + np.arange(c, dtype=np.int64)
    return np.bincount(keys.ravel(), minlength=v * c).reshape(v, c)


def channel_counts(rgb: np.ndarray) -> np.ndarray:
    """(3, 256) int64: how many pixels of ``rgb`` (H, W, 3) uint8 have each value, per channel."""
    return value_counts(rgb, 256)


def stats_from_counts(counts: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's statistics (``RunningQuantileStats.get_statistics``) of the samples that
    ``counts`` (C, L) counted per column, as one batch of float32 values 0..L-1 would give;
    ``count`` is the number of samples per column."""
    from lerobot.datasets.compute_stats import RunningQuantileStats

    counts = np.asarray(counts, np.int64)
    total = int(counts[0].sum())
    s = RunningQuantileStats()
    bins = s._num_quantile_bins
    present = [np.flatnonzero(row) for row in counts]
    if total < 2 or any(len(p) == 0 for p in present):
        raise ValueError("statistics need at least 2 samples per column")
    # float32 like LeRobot's (it promotes integers to float32), bin edges made as it makes them
    s._count = total
    s._min = np.array([p[0] for p in present], np.float32)
    s._max = np.array([p[-1] for p in present], np.float32)
    values = np.arange(counts.shape[1], dtype=np.float64)
    s._mean = (counts @ values / total).astype(np.float32)
    s._mean_of_squares = (counts @ values**2 / total).astype(np.float32)
    s._bin_edges = [
        np.linspace(lo - 1e-10, hi + 1e-10, bins + 1) for lo, hi in zip(s._min, s._max, strict=True)
    ]
    s._histograms = []
    for row, p, edges in zip(counts, present, s._bin_edges, strict=True):
        # np.histogram's bins: edges[i] <= x < edges[i + 1], the last one closed
        idx = np.minimum(np.searchsorted(edges, p.astype(np.float32), side="right") - 1, bins - 1)
        s._histograms.append(np.bincount(idx, weights=row[p], minlength=bins).astype(np.float64))
    return s.get_statistics()


class EpisodeCounts:
    """Value counts per column of an episode's integer image features, added chunk by chunk;
    ``feature_stats`` gives what LeRobot's ``get_feature_stats(data, axis=0, keepdims=False)``
    gives for an (N, H, W) feature (statistics per image column, count N)."""

    def __init__(self, features: dict):
        self.levels = {
            k: int(np.iinfo(np.dtype(f["dtype"])).max) + 1
            for k, f in features.items()
            if f["dtype"] in {np.dtype(d).name for d in _DTYPES} and len(f["shape"]) == 2
        }
        self.reset()

    def reset(self) -> None:
        self.counts: dict[str, np.ndarray] = {}
        self.frames = 0

    def add(self, frames: list[dict]) -> None:
        for k in self.levels:
            new = _value_major_counts(np.stack([f[k] for f in frames]))
            old = self.counts.get(k)
            if old is not None and len(old) > len(new):
                old, new = new, old
            if old is not None:
                new[: len(old)] += old
            self.counts[k] = new
        self.frames += len(frames)

    def feature_stats(self, key: str, frames: int) -> dict[str, np.ndarray]:
        if self.frames != frames:
            raise RuntimeError(f"{key}: counted {self.frames} frames, the episode has {frames}")
        stats = stats_from_counts(self.counts[key].T)
        stats["count"] = np.array([frames])
        return stats
