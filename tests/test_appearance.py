"""Appearance samples: the same geometry under other materials and lighting, recorded per
training scene, cached a row per (sample, state) and drawn per state by training."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from test_rollouts import tiny_rollouts

from pipeline.cli import main
from pipeline.sim.appearance import appearance_key, sample_appearance, split_appearance_key


def test_keys_round_trip_and_refuse_bad_ones():
    assert appearance_key("FloorPlan1", 0) == "FloorPlan1"
    assert appearance_key("FloorPlan1", 3) == "FloorPlan1@3"
    for sid, a in (("FloorPlan1", 0), ("FloorPlan230", 2)):
        assert split_appearance_key(appearance_key(sid, a)) == (sid, a)
    for bad in ("FloorPlan1@", "FloorPlan1@x", "FloorPlan1@0"):
        with pytest.raises(ValueError, match="appearance"):
            split_appearance_key(bad)
    with pytest.raises(ValueError):
        appearance_key("FloorPlan1", -1)


def test_a_sample_changes_the_rgb_frame_only(tiny_scene, tiny_cfg):
    scene = tiny_scene("FloorPlan201")
    pose = scene.graph.pose(scene.graph.num_states // 2)
    plain = scene.renderer(tiny_cfg.render).render(*pose)
    same = scene.renderer(tiny_cfg.render, 0, 5).render(*pose)
    assert np.array_equal(plain.rgb, same.rgb)  # sample 0 is the scene as generated
    a = scene.renderer(tiny_cfg.render, 1, 0).render(*pose)
    again = scene.renderer(tiny_cfg.render, 1, 0).render(*pose)
    other_seed = scene.renderer(tiny_cfg.render, 1, 1).render(*pose)
    assert np.array_equal(a.rgb, again.rgb)  # deterministic from (seed, scene, sample)
    assert np.abs(a.rgb.astype(int) - plain.rgb).mean() > 5
    assert np.abs(a.rgb.astype(int) - other_seed.rgb).mean() > 5
    for k in ("depth", "semantic", "instance"):
        assert np.array_equal(getattr(a, k), getattr(plain, k)), k
    look = sample_appearance(scene, 1, 0)
    assert len(look["materials"]) == len(scene.materials)
    assert np.abs(look["light"][1] - scene.light[1]) < 1e-9  # moved across the ceiling only
    assert 0.6 <= look["diffuse_gain"] <= 1.3 and 0.7 <= look["ambient_gain"] <= 1.3


@pytest.fixture(scope="module")
def sampled(tmp_path_factory, tiny_scene):
    """Tiny rollouts (one train, one val scene) recorded with two appearance samples."""
    env = tiny_rollouts(tmp_path_factory.mktemp("appearance"), tiny_scene, record=False)
    params = yaml.safe_load(env["params"].read_text())
    params["rollouts"]["appearances"] = 2
    env["params"].write_text(yaml.safe_dump(params))
    code = main(["rollouts", "--profile", "tiny", "--params", str(env["params"]),
                 "--scenes", str(env["root"] / "scenes"), "--out", str(env["out"])])  # fmt: skip
    assert code == 0
    return env


def test_training_scenes_are_recorded_once_per_sample(sampled):
    from pipeline.constants import APPEARANCE, OBS_RGB, STATE_KEY
    from pipeline.rollouts.reader import RolloutDataset

    train = RolloutDataset(sampled["out"] / "train")
    val = RolloutDataset(sampled["out"] / "val")
    assert train.appearances == 2 and val.appearances == 1
    t = train.table
    assert sorted(set(t[APPEARANCE])) == [0, 1]
    # The same walk under each sample: the same states in the same order.
    keys = [list(t[STATE_KEY][t[APPEARANCE] == a]) for a in (0, 1)]
    assert keys[0] == keys[1]
    assert [e["appearance"] for e in train.episodes] == [0, 1]
    assert set(val.table[APPEARANCE]) == {0}  # validation scenes as generated
    n = len(keys[0])
    first, second = train[0], train[n]
    assert first[STATE_KEY] == second[STATE_KEY]
    assert not torch.equal(first[OBS_RGB], second[OBS_RGB])
    for k in ("observation.depth", "observation.semantic"):
        assert torch.equal(first[k], second[k]), k


def test_caches_hold_a_row_per_sample_and_share_invariant_ones(sampled):
    from featurize.frames import RolloutFrames

    root = sampled["out"] / "train"
    rgb = RolloutFrames(root, ("rgb",))
    masks = RolloutFrames(root, ("semantic",))
    index = rgb.index()
    sid = "FloorPlan1"
    assert set(index) == {sid, f"{sid}@1"}
    visited = [r for r in index[sid] if r >= 0]
    assert len(rgb) == 2 * len(visited)
    assert set(index[sid]).isdisjoint({r for r in index[f"{sid}@1"] if r >= 0})
    # Masks do not see the RGB frame: one row per state, shared by both samples' keys.
    assert len(masks) == len(visited)
    assert masks.index()[f"{sid}@1"] == masks.index()[sid]


def _cache(tmp_path, index: dict, rows: int, name: str):
    from featurize.cache import open_cache, write_cache

    feats = np.arange(rows, dtype=np.float16)[:, None, None, None] * np.ones(
        (1, 2, 1, 1), np.float16
    )
    meta = {"modality": name, "encoder": "test", "source": "test", "weights_fingerprint": "x",
            "input_size": [1, 1], "dataset_fingerprint": "d", "dtype": "float16"}  # fmt: skip
    write_cache(tmp_path / name, {"features": feats}, index, meta)
    return open_cache(tmp_path / name)


def test_feature_store_draws_a_sample_per_state(tmp_path):
    from train.features import FeatureStore

    # Two scenes of 3 states, two samples: rows 0-5 sample 0, rows 6-11 sample 1.
    index = {"A": [0, 1, 2], "B": [3, 4, 5], "A@1": [6, 7, 8], "B@1": [9, 10, 11]}
    cache = _cache(tmp_path, index, 12, "rgb")
    states = torch.tensor([0, 1, 2, 3, 4, 5] * 50)
    for preload in (1 << 30, 0):  # preloaded tensors and memory-mapped rows alike
        store = FeatureStore({"rgb": cache}, ["A", "B"], preload_bytes=preload)
        assert store.appearances == 2
        torch.manual_seed(0)
        got = store.gather(states)["rgb"]["features"][:, 0, 0, 0].long()
        assert set((got - states).tolist()) == {0, 6}  # each state read under one of its two
        share = float(((got - states) == 6).float().mean())
        assert 0.35 < share < 0.65
        torch.manual_seed(0)
        again = store.gather(states)["rgb"]["features"][:, 0, 0, 0].long()
        assert torch.equal(got, again)  # drawn from torch's generator: seeded, reproducible
        fixed = FeatureStore({"rgb": cache}, ["A", "B"], preload_bytes=preload, appearance=1)
        assert torch.equal(fixed.gather(states)["rgb"]["features"][:, 0, 0, 0].long(), states + 6)


def test_feature_store_refuses_caches_of_other_samplings(tmp_path):
    from pipeline.errors import UserError
    from train.features import FeatureStore

    two = _cache(tmp_path, {"A": [0, 1], "A@1": [2, 3]}, 4, "rgb")
    one = _cache(tmp_path, {"A": [0, 1]}, 2, "depth")
    with pytest.raises(UserError, match="appearance samples"):
        FeatureStore({"rgb": two, "depth": one}, ["A"])
    with pytest.raises(UserError, match="2 sample"):
        FeatureStore({"rgb": two}, ["A"], appearance=2)
    assert json.loads((tmp_path / "rgb" / "meta.json").read_text())["index"]["A@1"] == [2, 3]


def test_feature_store_converts_once_and_gives_the_same_rows(tmp_path):
    from featurize.cache import open_cache, write_cache
    from train.features import FeatureStore
    from train.processors import pointwise

    rng = np.random.default_rng(0)
    feats = rng.standard_normal((10, 6, 3, 3)).astype(np.float16)
    meta = {"modality": "rgb", "encoder": "test", "source": "test", "weights_fingerprint": "x",
            "input_size": [1, 1], "dataset_fingerprint": "d", "dtype": "float16"}  # fmt: skip
    write_cache(tmp_path / "rgb", {"features": feats}, {"A": list(range(10))}, meta)
    cache = open_cache(tmp_path / "rgb")
    states = torch.tensor([3, 0, 9, 3, 7])
    want = torch.from_numpy(feats)[states]
    store = FeatureStore({"rgb": cache}, ["A"], preload_bytes=1 << 20)
    assert torch.equal(store.gather(states)["rgb"]["features"], want.float())
    assert not store.converted  # float32 is wider than the stored float16: no copy
    got = store.gather(states, torch.bfloat16)["rgb"]["features"]
    assert got.dtype == torch.bfloat16 and torch.equal(got, want.to(torch.bfloat16))
    assert got.is_contiguous(memory_format=torch.channels_last)
    (copy,) = store.converted.values()
    assert copy.shape == (11, 3, 3, 6)  # channels-last, with the all-zero row
    w, b = torch.randn(4, 6, 1, 1).to(torch.bfloat16), torch.randn(4).to(torch.bfloat16)
    assert torch.equal(pointwise(got, w, b), pointwise(want.to(torch.bfloat16), w, b))
    store.drop_converted()
    assert not store.converted
    # A copy that does not fit what preloading leaves: each batch converted, the same values.
    tight = FeatureStore({"rgb": cache}, ["A"], preload_bytes=feats.nbytes + 100)
    again = tight.gather(states, torch.bfloat16)["rgb"]["features"]
    assert not tight.converted and torch.equal(again, got)
