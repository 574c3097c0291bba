"""The perception probe (evaluate.probe): its AUC, its fit on planted signals, its masks, and
the per-state arrays it reads from a split."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from evaluate.probe import (
    auc,
    average_precision,
    fit_probe,
    mean_auc,
    per_class_auc,
    probe_scores,
    rank_correlation,
    split_data,
)


def brute_auc(scores, labels) -> float:
    pos = [s for s, y in zip(scores, labels, strict=True) if y]
    neg = [s for s, y in zip(scores, labels, strict=True) if not y]
    wins = sum(1.0 if p > n else 0.5 if p == n else 0.0 for p, n in itertools.product(pos, neg))
    return wins / (len(pos) * len(neg))


def test_auc_matches_pairwise_count_with_ties():
    rng = np.random.default_rng(0)
    scores = rng.integers(0, 5, 60).astype(float)  # many ties
    labels = rng.random(60) < 0.3
    assert auc(scores, labels) == pytest.approx(brute_auc(scores, labels))
    assert auc([0.1, 0.2, 0.9], [False, False, True]) == 1.0
    assert auc([0.9, 0.2, 0.1], [True, False, False]) == 1.0
    assert auc([0.9, 0.2, 0.1], [False, False, True]) == 0.0
    assert auc([1.0, 1.0], [True, False]) == 0.5
    assert np.isnan(auc([0.3, 0.4], [False, False]))


def test_rank_correlation_with_ties():
    assert rank_correlation([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert rank_correlation([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    # Ranks 1.5, 1.5, 3, 4 against 1, 2, 3, 4.
    assert rank_correlation([1, 1, 2, 3], [1, 2, 3, 4]) == pytest.approx(0.9486832980505139)


def test_average_precision_by_hand():
    # Ranked: P N P N -> precisions 1/1 and 2/3 at the positives.
    assert average_precision([0.9, 0.8, 0.7, 0.1], [True, False, True, False]) == pytest.approx(
        (1 + 2 / 3) / 2
    )
    # A tie of one positive and one negative on top counts both: precision 1/2, then 2/3.
    assert average_precision([0.9, 0.9, 0.5], [True, False, True]) == pytest.approx(
        (0.5 + 2 / 3) / 2
    )
    assert average_precision([0.1, 0.2], [True, True]) == 1.0
    assert np.isnan(average_precision([0.1, 0.2], [False, False]))
    # Chance: the positives' share, whatever the order, for constant scores.
    assert average_precision(np.zeros(50), np.arange(50) < 5) == pytest.approx(0.1)


def planted(n: int, seed: int, classes: int = 3, dim: int = 8):
    """(n, dim, 3, 3) noise maps; class c is in a frame iff channel c is raised in one cell."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, dim, 3, 3, generator=g)
    labels = torch.rand(n, classes, generator=g) < 0.3
    for i, c in labels.nonzero().tolist():
        cell = int(torch.randint(0, 9, (1,), generator=g))
        x[i, c].view(-1)[cell] += 4.0
    return x.to(torch.float16), labels, torch.ones_like(labels)


def test_probe_finds_a_planted_cell_in_frames_it_never_saw():
    x, y, m = planted(600, seed=0)
    probe = fit_probe(x, y, m, epochs=8, batch=64, seed=0, val=planted(200, seed=1))
    xt, yt, mt = planted(400, seed=2)
    res = per_class_auc(probe_scores(probe, xt), yt.numpy(), mt.numpy())
    assert set(res) == {"AlarmClock", "Book", "Bowl"}  # the first target classes
    assert min(r["auc"] for r in res.values()) > 0.97
    assert probe.best_val_auc > 0.97 and 1 <= probe.best_epoch <= 8
    # Channels that carry nothing give chance.
    noise = torch.randn(400, 8, 3, 3, generator=torch.Generator().manual_seed(3))
    shuffled = per_class_auc(probe_scores(probe, noise), yt.numpy(), mt.numpy())
    assert mean_auc(shuffled.values()) == pytest.approx(0.5, abs=0.1)


def test_masked_rows_do_not_move_the_probe():
    x, y, m = planted(300, seed=0)
    m[:100, 0] = False
    flipped = y.clone()
    flipped[:100, 0] = ~flipped[:100, 0]
    a = fit_probe(x, y, m, epochs=2, batch=64, seed=0)
    assert a.best_epoch == 2 and np.isnan(a.best_val_auc)  # no validation: the last epoch
    b = fit_probe(x, flipped, m, epochs=2, batch=64, seed=0)
    assert torch.equal(a.linear.weight, b.linear.weight)
    res = per_class_auc(np.zeros((300, 3)), y.numpy(), m.numpy())
    assert res["AlarmClock"]["rows"] == 200 and res["Book"]["rows"] == 300


def test_probe_refuses_disagreeing_shapes():
    x, y, m = planted(20, seed=0)
    with pytest.raises(ValueError, match="disagree"):
        fit_probe(x, y[:10], m[:10])


def two_scene_split(tiny_cfg, tmp_path):
    """A training split of two synthetic scenes with a synthetic rgb cache."""
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import get_scene
    from train.config import TrainConfig, VariantConfig
    from train.policy import load_split
    from train.synthetic import synthetic_config, write_synthetic_caches

    cfg = synthetic_config(tiny_cfg)
    scenes = [
        get_scene(i.id, cfg, store=None) for i in scene_ids(cfg.scenes) if i.split == "train"
    ][:2]
    write_synthetic_caches(tmp_path, "train", scenes, ("rgb",))
    tc = TrainConfig(features=str(tmp_path))
    return load_split(cfg, tc, VariantConfig(inputs=("rgb",)), "train", "cpu", scenes)


def test_split_data_reads_every_state_with_its_scene_targets(tiny_cfg, tmp_path):
    split = two_scene_split(tiny_cfg, tmp_path)
    x, visible, present = split_data(split, batch=7)
    tables = split.env.tables
    assert len(x) == tables.num_states and x.dtype == torch.float16
    first = split.store.gather(torch.arange(3), torch.float16)["rgb"]["features"]
    assert torch.equal(x[:3], first)
    assert visible.shape == present.shape == (tables.num_states, tables.present.shape[1])
    assert not (visible & ~present).any()  # a class is only in reach in a scene that holds it
    n0 = int(tables.offset[1])
    assert torch.equal(present[0], tables.present[0]) and torch.equal(
        present[n0], tables.present[1]
    )


def test_split_data_reads_a_subset_of_states_in_their_order(tiny_cfg, tmp_path):
    split = two_scene_split(tiny_cfg, tmp_path)
    x, visible, present = split_data(split, batch=5)
    n0 = int(split.env.tables.offset[1])
    states = torch.tensor([n0 + 1, 0, n0, 2, n0 - 1])  # both scenes, out of order
    xs, vs, ps = split_data(split, batch=2, states=states)
    assert xs.dtype == torch.float16 and len(xs) == len(states)
    assert torch.equal(xs, x[states]) and torch.equal(vs, visible[states])
    assert torch.equal(ps, present[states])
    assert torch.equal(ps[0], split.env.tables.present[1].bool())  # n0 + 1: the second scene
    assert torch.equal(ps[1], split.env.tables.present[0].bool())
    with pytest.raises(ValueError, match="no states"):
        split_data(split, states=torch.tensor([], dtype=torch.long))
