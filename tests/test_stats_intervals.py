"""Two-level bootstrap intervals over seeds and episodes, and paired row differences."""

from __future__ import annotations

import numpy as np
import pytest

from evaluate.stats import aligned, paired_difference, row_interval


def _bernoulli(p, seeds, episodes, seed):
    return (np.random.default_rng(seed).random((seeds, episodes)) < p).astype(float)


def test_one_seed_interval_matches_the_binomial_normal_approximation():
    x = _bernoulli(0.3, 1, 2000, seed=1)
    iv = row_interval(x, seed=0)
    p = x.mean()
    half = 1.96 * np.sqrt(p * (1 - p) / x.shape[1])
    assert iv.mean == pytest.approx(p)
    assert iv.low == pytest.approx(p - half, abs=0.006)
    assert iv.high == pytest.approx(p + half, abs=0.006)


def test_seed_spread_widens_the_interval():
    episodes = 400
    shared = _bernoulli(0.3, 1, episodes, seed=2)
    alike = np.repeat(shared, 3, axis=0)
    # Three seeds of very different quality: the row's mean is uncertain beyond episodes.
    spread = np.stack(
        [_bernoulli(p, 1, episodes, seed=3 + i)[0] for i, p in enumerate([0.1, 0.3, 0.5])]
    )
    narrow = row_interval(alike, seed=0)
    wide = row_interval(spread, seed=0)
    assert (wide.high - wide.low) > 1.5 * (narrow.high - narrow.low)
    assert wide.low < 0.2 and wide.high > 0.4


def test_a_row_against_itself_differs_by_exactly_zero():
    x = _bernoulli(0.4, 2, 300, seed=4)
    d = paired_difference(x, x, seed=0)
    # Same seeds resampled independently per row: the point is 0 and the interval straddles it.
    assert d.mean == 0.0
    assert d.low <= 0.0 <= d.high
    one = x[:1]
    d1 = paired_difference(one, one, seed=0)
    assert (d1.mean, d1.low, d1.high) == (0.0, 0.0, 0.0)


def test_pairing_on_episodes_narrows_the_difference_interval():
    rng = np.random.default_rng(5)
    episodes = 600
    hard = rng.random(episodes) < 0.5  # half the episodes are hard for every row
    base = ((~hard) & (rng.random(episodes) < 0.8)).astype(float)[None]
    better = np.maximum(base, ((~hard) & (rng.random(episodes) < 0.3)).astype(float)[None])
    d = paired_difference(better, base, seed=0)
    a, b = row_interval(better, seed=0), row_interval(base, seed=0)
    unpaired_half = np.hypot((a.high - a.low) / 2, (b.high - b.low) / 2)
    assert d.mean == pytest.approx(better.mean() - base.mean())
    assert d.low > 0.0  # the gain is real and the paired interval sees it
    assert (d.high - d.low) / 2 < 0.6 * unpaired_half


def test_draws_are_reproducible_and_seeded():
    x = _bernoulli(0.3, 3, 200, seed=6)
    assert row_interval(x, seed=1) == row_interval(x, seed=1)
    assert row_interval(x, seed=1) != row_interval(x, seed=2)


def test_mismatched_episodes_are_refused():
    with pytest.raises(ValueError, match="same episodes"):
        paired_difference(np.zeros((1, 10)), np.zeros((1, 11)))
    with pytest.raises(ValueError, match="seed 1 played other episodes.*missing \\['b'\\]"):
        aligned({0: {"a": 1.0, "b": 0.0}, 1: {"a": 1.0, "c": 0.0}})
    with pytest.raises(ValueError, match="NaN"):
        row_interval([[0.0, float("nan")]])
    ids, x = aligned({3: {"b": 0.0, "a": 1.0}, 1: {"a": 0.5, "b": 0.25}})
    assert ids == ["a", "b"]
    assert x.tolist() == [[0.5, 0.25], [1.0, 0.0]]
