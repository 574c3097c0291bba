"""Faults injected into training's inputs and outputs: each is refused with a message that
names the file and the command that mends it, or gives the right result.

The caches are generated (``train.synthetic``) for two tiny-profile scenes; where the real
featurize expectation is under test, a rollout dataset's metadata file stands in for the
dataset (its fingerprint is all the expectation reads).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.errors import UserError

REPO = Path(__file__).resolve().parents[1]


def with_train(cfg, **overrides):
    sections = dict(cfg.sections)
    sections["train"] = {**sections["train"], **overrides}
    return dataclasses.replace(cfg, sections=sections)


@pytest.fixture()
def setup(tmp_path, tiny_scene, tiny_cfg):
    from train.synthetic import synthetic_config, write_synthetic_caches

    root = tmp_path / "features"
    scenes = {"train": [tiny_scene("FloorPlan401")], "val": [tiny_scene("FloorPlan421")]}
    write_synthetic_caches(root, "train", scenes["train"])
    write_synthetic_caches(root, "val", scenes["val"], seed=1)
    cfg = with_train(synthetic_config(tiny_cfg), features=str(root), episodes=8, num_envs=4,
                     eval_every=4, pretrain_updates=2, pretrain_batch=8, imitation_episodes=4)  # fmt: skip
    return cfg, root, scenes


def train(cfg, out, scenes, **kw):
    from train.driver import train as run

    return run(cfg, "baseline", out, scenes=scenes, progress=False, **kw)


# The code revision is held still: the checkpoints record it (provenance), and a commit made
# in this working tree between the two children would change their bytes for no fault of
# training's.
TRAIN_IN_CHILD = """
import dataclasses, pickle, sys
from pathlib import Path
import pipeline.provenance
pipeline.provenance.git_revision = lambda: "held-still"
from train.driver import train
cfg, scenes, out = pickle.loads(Path(sys.argv[1]).read_bytes())
train(cfg, "segmentation_region", out, scenes=scenes, progress=False)
"""


def test_two_processes_train_the_same_model_bit_for_bit(setup, tmp_path):
    """Python salts str hashes per process; seeds must not depend on them."""
    import pickle

    from train.synthetic import write_synthetic_caches

    cfg, root, scenes = setup
    for split in ("train", "val"):  # segmentation_region reads three caches
        write_synthetic_caches(root, split, scenes[split], seed=int(split == "val"))
    cfg = with_train(cfg, learner="savn", episodes=8, dropout=0.25)
    outs, procs = [], []
    for hash_seed in ("1", "2"):  # side by side, one core each
        out = tmp_path / f"run{hash_seed}"
        job = tmp_path / f"job{hash_seed}.pkl"
        job.write_bytes(pickle.dumps((cfg, scenes, out)))
        env = {**os.environ, "PYTHONHASHSEED": hash_seed, "OMP_NUM_THREADS": "1"}
        procs.append(subprocess.Popen([sys.executable, "-c", TRAIN_IN_CHILD, str(job)], env=env,
                                      cwd=REPO))  # fmt: skip
        outs.append(out)
    for proc in procs:
        assert proc.wait(timeout=300) == 0
    for name in ("last.pt", "best.pt"):
        a = torch.load(outs[0] / "checkpoints" / name, weights_only=False)
        b = torch.load(outs[1] / "checkpoints" / name, weights_only=False)
        for part in ("model", "interaction_loss"):
            assert a[part].keys() == b[part].keys()
            for k, v in a[part].items():
                assert torch.equal(v, b[part][k]), (name, part, k)
        assert a["state"] == b["state"]
        # Nothing that changes from run to run is inside: the files are the same bytes.
        assert (outs[0] / "checkpoints" / name).read_bytes() == (
            outs[1] / "checkpoints" / name
        ).read_bytes()
    for f in ("curves.json", "metrics.json"):
        assert (outs[0] / f).read_bytes() == (outs[1] / f).read_bytes(), f
    # Wall-clock figures live beside the outputs, not in them.
    assert "seconds" in json.loads((outs[0] / "timing.json").read_text())
    assert "seconds" not in (outs[0] / "curves.json").read_text()


def test_a_cache_from_another_encoder_is_refused(tmp_path, tiny_scene, tiny_cfg):
    """The cache is written as featurize writes it under one encoder setting; training under
    another (encoder, weights, input size, or another rollout dataset) refuses it."""
    from featurize.cache import write_cache
    from featurize.expected import expected_for
    from pipeline.rollouts.layout import ROLLOUTS_META
    from train.synthetic import write_synthetic_caches

    rollouts = tmp_path / "rollouts"
    for split in ("train", "val"):
        meta = rollouts / split / ROLLOUTS_META
        meta.parent.mkdir(parents=True)
        meta.write_text(json.dumps({"split": split}))
    scenes = {"train": [tiny_scene("FloorPlan401")], "val": [tiny_scene("FloorPlan421")]}
    made_with = {"source": "model", "encoder": "resnet18", "weights": "random"}

    def cfg_with(rgb):
        sections = dict(tiny_cfg.sections)
        sections["featurize"] = {**sections["featurize"], "rgb": rgb}
        sections["train"] = {**sections["train"], "features": str(tmp_path / "features"),
                             "rollouts": str(rollouts), "episodes": 4, "num_envs": 4,
                             "eval_every": 4, "pretrain_updates": 0, "imitation_episodes": 0}  # fmt: skip
        return dataclasses.replace(tiny_cfg, sections=sections)

    made = cfg_with(made_with)
    for split in ("train", "val"):
        src = write_synthetic_caches(tmp_path / "gen", split, scenes[split], ("rgb",))["rgb"]
        from featurize.cache import open_cache

        c = open_cache(src)
        meta = {**expected_for(made, "rgb", split, rollouts), "split": split}
        write_cache(tmp_path / "features" / split / "rgb", {"features": np.asarray(c.features)},
                    c.meta["index"], meta)  # fmt: skip
    train(made, tmp_path / "ok", scenes)  # the matching config trains
    for other in (
        {"source": "model", "encoder": "efficientnet_lite0", "weights": "random"},
        {**made_with, "weights": str(tmp_path / "other_weights.pt")},
        {**made_with, "input_size": [160, 160]},
    ):
        if "other_weights" in str(other.get("weights")):
            torch.save({}, other["weights"])
        with pytest.raises(UserError, match=r"dvc repro featurize@rgb") as e:
            train(cfg_with(other), tmp_path / "bad", scenes)
        assert str(tmp_path / "features") in str(e.value)
    # Another rollout dataset (its metadata changed): the dataset fingerprint differs.
    (rollouts / "val" / ROLLOUTS_META).write_text(json.dumps({"split": "val", "more": 1}))
    with pytest.raises(UserError, match=r"dataset_fingerprint.*dvc repro featurize@rgb"):
        train(made, tmp_path / "bad2", scenes)
    # No rollout dataset at all: the cache cannot be checked, and training says so.
    (rollouts / "val" / ROLLOUTS_META).unlink()
    with pytest.raises(UserError, match=r"rollouts.json not found.*dvc repro rollouts"):
        train(made, tmp_path / "bad3", scenes)


def test_an_edited_cache_meta_is_refused(setup, tmp_path):
    cfg, root, scenes = setup
    meta = root / "val/rgb/meta.json"
    m = json.loads(meta.read_text())
    m["encoder"] = "resnet18"
    meta.write_text(json.dumps(m))
    with pytest.raises(UserError, match=r"val/rgb.*dvc repro featurize@rgb"):
        train(cfg, tmp_path / "m", scenes)


def test_a_nan_validation_cache_is_refused(setup, tmp_path):
    cfg, root, scenes = setup
    f = root / "val/rgb/features.npy"
    a = np.load(f)
    a[:] = np.nan
    np.save(f, a)
    with pytest.raises(
        UserError, match=r"val/rgb.*(NaN|non-finite|checksum).*dvc repro featurize@rgb"
    ):
        train(cfg, tmp_path / "m", scenes)
    assert not (tmp_path / "m/checkpoints/best.pt").exists()


def test_resume_refuses_checkpoints_of_other_caches(setup, tmp_path):
    from train.synthetic import write_synthetic_caches

    cfg, root, scenes = setup
    out = tmp_path / "m"
    train(cfg, out, scenes, stop_after=1)
    # The caches are made again from other scenes' signal (same shapes): another dataset.
    write_synthetic_caches(root, "train", scenes["train"], seed=7)
    ck = torch.load(out / "checkpoints/last.pt", weights_only=False)
    ck["inputs"]["train"]["rgb"]["dataset_fingerprint"] = "another"
    torch.save(ck, out / "checkpoints/last.pt")
    with pytest.raises(UserError, match=r"trained on other feature caches.*--fresh"):
        train(cfg, out, scenes)
    train(cfg, out, scenes, fresh=True)


@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_a_damaged_last_checkpoint_names_fresh(setup, tmp_path, damage):
    cfg, root, scenes = setup
    out = tmp_path / "m"
    train(cfg, out, scenes, stop_after=1)
    last = out / "checkpoints/last.pt"
    data = last.read_bytes()
    last.write_bytes(b"" if damage == "empty" else data[: len(data) // 3])
    with pytest.raises(UserError, match=r"last.pt is not a readable checkpoint.*--fresh"):
        train(cfg, out, scenes)
    train(cfg, out, scenes, fresh=True)
    assert (out / "metrics.json").exists()


def test_divergence_says_what_is_kept(setup, tmp_path, monkeypatch):
    from train import driver

    cfg, root, scenes = setup
    monkeypatch.setattr(driver, "expert_nll", lambda lp, label: lp[:, 0] * float("nan"))
    with pytest.raises(
        driver.TrainingDiverged, match=r"pretraining loss is nan.*no checkpoint was written yet"
    ):
        train(cfg, tmp_path / "m", scenes)
    monkeypatch.undo()
    cfg = with_train(cfg, pretrain_updates=0, imitation_episodes=0)
    out = tmp_path / "n"
    train(cfg, out, scenes, stop_after=1)
    monkeypatch.setattr(driver, "a3c_loss", lambda ro, c: (torch.tensor(float("nan")), {}))
    with pytest.raises(driver.TrainingDiverged, match=r"last.pt \(update 1\) is the last good"):
        train(cfg, out, scenes)


def test_a_second_training_of_the_same_output_is_refused(setup, tmp_path):
    import multiprocessing as mp

    from pipeline.outputs import OutputBusyError

    cfg, root, scenes = setup
    out = tmp_path / "m"
    ctx = mp.get_context("spawn")
    ready, release = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_hold_lock, args=(str(out), ready, release))
    p.start()
    try:
        assert ready.wait(60)
        with pytest.raises(OutputBusyError, match=r"being written by another process"):
            train(cfg, out, scenes)
    finally:
        release.set()
        p.join(30)
    train(cfg, out, scenes)


def _hold_lock(out, ready, release):
    from pipeline.outputs import output_lock

    with output_lock(Path(out)):
        ready.set()
        release.wait(60)


def test_pretraining_point_has_no_made_up_train_figures(setup, tmp_path):
    cfg, root, scenes = setup
    train(cfg, tmp_path / "m", scenes)
    curves = json.loads((tmp_path / "m/curves.json").read_text())
    assert curves[0]["phase"] == "pretrain"
    assert curves[0]["train_reward"] is None and curves[0]["train_success"] is None
    assert all(c["train_reward"] is not None for c in curves[1:])
    assert (tmp_path / "m/curves.png").stat().st_size > 1000


def test_a_300d_target_table_is_trained_with_and_kept_in_the_checkpoint(setup, tmp_path):
    from pipeline.constants import TARGET_CLASSES
    from pipeline.sim.episodes import sample_episodes
    from train.policy import load_policy, policy_split, run_episodes

    cfg, root, scenes = setup
    rng = np.random.default_rng(0)
    table = {t: rng.normal(size=300).round(4).tolist() for t in TARGET_CLASSES}
    path = tmp_path / "glove_300d.json"
    path.write_text(json.dumps(table))
    cfg300 = with_train(cfg, target_embedding=str(path))
    train(cfg300, tmp_path / "m", scenes)
    policy = load_policy(tmp_path / "m/checkpoints/best.pt")
    assert policy.model.target.in_features == 300
    assert torch.equal(policy.targets[TARGET_CLASSES.index("Sink")], torch.tensor(table["Sink"]))
    # Evaluation rebuilds it from the checkpoint alone, whatever the config says now.
    episodes = sample_episodes(scenes["val"], 2, seed=1)
    data = policy_split(policy, cfg, "val", scenes["val"])
    assert len(run_episodes(policy, data, episodes).results()) == 2
    del table["Sink"]
    path.write_text(json.dumps(table))
    with pytest.raises(UserError, match=r"no vector for \['Sink'\]"):
        train(cfg300, tmp_path / "n", scenes)
    with pytest.raises(UserError, match=r"cannot read .*import-savn"):
        train(with_train(cfg, target_embedding=str(tmp_path / "none.json")), tmp_path / "o", scenes)


def test_resume_names_the_settings_that_changed(tmp_path):
    """A checkpoint of other settings is refused naming each differing key: one whose value
    changed, and one the checkpoint lacks (a setting added since it was made)."""
    from train.checkpoint import check_resumable

    then = {"train": {"lr": 0.001, "episodes": 10}, "seed": 0}
    now = {"train": {"lr": 0.0005, "episodes": 10, "expert": "shortest"}, "seed": 0}
    ck = {"config": then, "shapes": {"rgb": [512, 7, 7]}, "inputs": {}}
    path = tmp_path / "last.pt"
    with pytest.raises(UserError) as e:
        check_resumable(ck, path, now, {"rgb": [512, 7, 7]}, {})
    msg = str(e.value)
    assert "config.train.expert: (absent) then, 'shortest' now" in msg
    assert "config.train.lr: 0.001 then, 0.0005 now" in msg
    assert "episodes" not in msg and msg.endswith("pass --fresh to start over")
    # Other cache shapes are named the same way; the same settings and shapes resume.
    with pytest.raises(UserError, match=r"shapes\.rgb: \[512, 7, 7\] then, \[64, 7, 7\] now"):
        check_resumable({**ck, "config": now}, path, now, {"rgb": [64, 7, 7]}, {})
    check_resumable({**ck, "config": now}, path, now, {"rgb": [512, 7, 7]}, {})
