"""SPL and success against hand-computed episodes; intervals; the L >= 5 bucket; reference agents."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluate.agents import OracleAgent, RandomAgent
from evaluate.metrics import evaluate_metrics, mean_interval, spl_terms, summarize, wilson_interval
from evaluate.runner import max_steps, run_episode
from pipeline.sim.episodes import sample_episodes


def ep(success, L, P, room="kitchen"):
    return {"success": success, "episode_length": L, "optimal_length": P, "room_type": room}


def test_spl_by_hand():
    # (S, L, P): optimal -> 1; twice as long -> 0.5; failed -> 0; shorter than P cannot
    # happen for a success, but max(L, P) keeps SPL <= 1 anyway.
    eps = [ep(True, 4, 4), ep(True, 8, 4), ep(False, 3, 4), ep(True, 10, 2)]
    terms = spl_terms(
        [e["success"] for e in eps],
        [e["episode_length"] for e in eps],
        [e["optimal_length"] for e in eps],
    )
    np.testing.assert_allclose(terms, [1.0, 0.5, 0.0, 0.2])
    m = summarize(eps)
    assert m["success"] == pytest.approx(0.75)
    assert m["spl"] == pytest.approx((1 + 0.5 + 0 + 0.2) / 4)


def test_hard_bucket_and_room_types():
    eps = [
        ep(True, 4, 4),
        ep(True, 10, 5),
        ep(False, 30, 7, "bathroom"),
        ep(True, 5, 5, "bathroom"),
    ]
    m = evaluate_metrics(eps)
    assert m["hard"]["episodes"] == 3  # optimal lengths 5, 7, 5 (>= 5, Done counted)
    assert m["hard"]["success"] == pytest.approx(2 / 3)
    assert m["hard"]["spl"] == pytest.approx((0.5 + 0 + 1) / 3)
    assert m["by_room_type"]["bathroom"]["all"]["episodes"] == 2
    assert m["by_room_type"]["kitchen"]["hard"]["spl"] == pytest.approx(0.5)


def test_intervals():
    # Wilson, 8 of 10 at 95%: (0.4902, 0.9433), a textbook value.
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0
    lo, hi = mean_interval(np.array([0.0, 0.5, 1.0, 0.5]))
    half = 1.959963984540054 * np.std([0, 0.5, 1, 0.5], ddof=1) / 2
    assert lo == pytest.approx(0.5 - half) and hi == pytest.approx(0.5 + half)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


def test_bad_optimal_length_is_refused():
    with pytest.raises(ValueError, match="at least 1"):
        spl_terms([1], [3], [0])


def test_oracle_scores_one_and_random_scores_low(tiny_scene):
    scenes = [
        tiny_scene(i) for i in ("FloorPlan26", "FloorPlan226", "FloorPlan326", "FloorPlan426")
    ]
    episodes = sample_episodes(scenes, 6, seed=1)
    by_id = {s.id: s for s in scenes}
    oracle = [
        run_episode(OracleAgent(), by_id[e.scene_id], e, k).record for k, e in enumerate(episodes)
    ]
    m = evaluate_metrics(oracle)
    assert m["all"]["success"] == 1.0 and m["all"]["spl"] == pytest.approx(1.0)
    assert all(r["episode_length"] == r["optimal_length"] for r in oracle)
    rand = [
        run_episode(RandomAgent(), by_id[e.scene_id], e, k).record for k, e in enumerate(episodes)
    ]
    again = [
        run_episode(RandomAgent(), by_id[e.scene_id], e, k).record for k, e in enumerate(episodes)
    ]
    assert rand == again  # seeded per episode
    assert evaluate_metrics(rand)["all"]["spl"] < 0.5
    assert all(r["episode_length"] <= max_steps(r["room_type"]) for r in rand)
    # Random episodes end at Done (1 in 6 per step) or at the cap.
    for r in rand:
        assert r["actions"][-1] == "Done" or r["episode_length"] == max_steps(r["room_type"])


def test_attention_weights_for_fig6():
    import torch

    from evaluate.attention import attention_weights
    from featurize.modalities.region import RegionProcessor

    torch.manual_seed(0)
    proc = RegionProcessor(16, attention=True)
    feats = np.random.default_rng(0).normal(size=(3, 7, 16)).astype(np.float32)
    mask = np.zeros((3, 7), bool)
    mask[0, :3] = True
    mask[1, :] = True
    w = attention_weights(proc, feats, mask)
    assert w.shape == (3, 7)
    np.testing.assert_allclose(w[:2].sum(1), 1.0, rtol=1e-5)
    assert (w[~mask] == 0).all() and (w[2] == 0).all()
