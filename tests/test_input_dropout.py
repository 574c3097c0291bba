"""Modality dropout (``variants.V.input_dropout``): its settings are checked, a dropped input's
A-tensor is zero, the draw is one per training episode, and validation sees every input."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from test_train import SINK, ArrayStore, fake_obs, line_world, shapes_for, with_train

import train.learners as learners
from pipeline.config import ConfigError
from pipeline.constants import MOVE_AHEAD, TARGET_CLASSES
from train.config import INPUT_CACHE, TrainConfig, VariantConfig
from train.env import NavEnv
from train.learners import InnerLoop, forced, rollout
from train.model import KEEP, MVVIN, InteractionLoss


@pytest.mark.parametrize(
    "dropout, message",
    [
        ({"depth": 0.5}, "not one of its inputs"),
        ({"rgb": 1.0}, "probability in [0, 1)"),
        ({"rgb": -0.1}, "probability in [0, 1)"),
        ({"rgb": "half"}, "probability in [0, 1)"),
        ([0.5], "must map inputs to probabilities"),
    ],
)
def test_bad_input_dropout_is_refused(dropout, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace(")", r"\)")):
        VariantConfig(inputs=("rgb", "segmentation"), input_dropout=dropout)


def test_a_run_records_input_dropout_only_when_it_is_on():
    plain = VariantConfig(inputs=("rgb",))
    assert "input_dropout" not in plain.record()
    assert plain.record() == {k: v for k, v in dataclasses.asdict(plain).items()
                              if k != "input_dropout"}  # fmt: skip
    dropped = VariantConfig(inputs=("rgb", "segmentation"), input_dropout={"rgb": 0.5})
    assert dropped.record()["input_dropout"] == {"rgb": 0.5}


def model_with_dropout(p: float = 0.5) -> tuple[MVVIN, dict]:
    shapes = shapes_for("rgb", "segmentation")
    torch.manual_seed(0)
    model = MVVIN(("rgb", "segmentation"), shapes, INPUT_CACHE, hidden_size=8,
                  input_dropout={"rgb": p})  # fmt: skip
    return model, shapes


def test_a_dropped_input_is_a_zero_a_tensor():
    model, shapes = model_with_dropout()
    model.eval()  # no ordinary dropout: the comparison is exact
    n = 2
    obs = fake_obs(shapes, n)
    emb, prev = torch.rand(n, 50), torch.rand(n, 6)
    keep = {"rgb": torch.tensor([0.0, 1.0])}
    out = model.embed({**obs, KEEP: keep}, emb, prev)
    # Kept: as without any draw.
    assert torch.equal(out[1], model.embed(obs, emb, prev)[1])
    # Dropped: as if the rgb processor gave zeros, and blind to the rgb features.
    hook = model.processors["rgb"].register_forward_hook(lambda m, i, o: torch.zeros_like(o))
    zeroed = model.embed(obs, emb, prev)
    hook.remove()
    assert torch.equal(out[0], zeroed[0]) and not torch.equal(out[0], out[1])
    other = {**obs, "rgb": {"features": torch.rand_like(obs["rgb"]["features"])}}
    assert torch.equal(model.embed({**other, KEEP: keep}, emb, prev)[0], out[0])


def test_draws_only_in_training_at_the_configured_rate():
    model, _ = model_with_dropout(0.3)
    torch.manual_seed(1)
    keep = model.draw_keep(20000, "cpu", torch.float32)
    assert set(keep) == {"rgb"} and keep["rgb"].shape == (20000,)
    assert abs(float(1 - keep["rgb"].mean()) - 0.3) < 0.02
    model.eval()
    assert model.draw_keep(20000, "cpu", torch.float32) is None
    model.train()
    model.input_dropout = {}
    assert model.draw_keep(4, "cpu", torch.float32) is None


@pytest.mark.parametrize("learner", ["a3c", "savn"])
def test_one_draw_per_training_episode_and_none_in_evaluation(learner, monkeypatch):
    """Each episode keeps or drops rgb for all of its steps (savn's per-episode weights run
    under vmap with the draw in the observation); an evaluation (``eval``) draws nothing."""
    tables = line_world()
    n = 16
    shapes = {"rgb": {"features": [2, 7, 7]}, "segmentation": {"features": [2048]}}
    store = ArrayStore({"rgb": {"features": torch.rand(3, 2, 7, 7)},
                        "segmentation": {"features": torch.rand(3, 2048)}})  # fmt: skip
    torch.manual_seed(0)
    model = MVVIN(("rgb", "segmentation"), shapes, INPUT_CACHE, hidden_size=4,
                  input_dropout={"rgb": 0.5})  # fmt: skip
    cfg = TrainConfig(learner=learner, inner_every=2, inner_max=2, inner_lr=0.1,
                      adapt=("processors", "fuse", "actor"))  # fmt: skip
    seen = []
    real = learners.forward

    def recording(model, params, obs, *a):
        seen.append(None if KEEP not in obs else obs[KEEP]["rgb"].clone())
        return real(model, params, obs, *a)

    monkeypatch.setattr(learners, "forward", recording)
    targets = torch.rand(len(TARGET_CLASSES), 50)
    actions = torch.full((6, n), MOVE_AHEAD)

    def play(train: bool):
        seen.clear()
        model.train(train)
        env = NavEnv(tables)
        env.reset([0] * n, [SINK] * n, [0] * n, 6)
        inner = InnerLoop(InteractionLoss(2)) if learner == "savn" else None
        with torch.set_grad_enabled(True):
            rollout(model, env, store, targets, cfg, forced(actions), inner)
        return list(seen)

    steps = play(True)
    assert len(steps) == 6 and all(s is not None and s.shape == (n,) for s in steps)
    assert all(torch.equal(s, steps[0]) for s in steps)  # one draw per episode
    assert 0 < float(steps[0].sum()) < n  # some episodes dropped rgb, some kept it
    assert play(False) == [None] * 6


def test_training_with_input_dropout_resumes_exactly_and_records_it(tiny_setup, tmp_path):
    """Every phase (behaviour cloning, DAgger, savn) with rgb dropped in half the episodes:
    a cut and resumed run ends with the same weights as an uncut one, the checkpoint records
    the dropout, and the weights differ from the same row trained without it."""
    from train.driver import train

    cfg, root, scenes = tiny_setup
    cfg = with_train(cfg, features=str(root), learner="savn", episodes=16, num_envs=4,
                     eval_every=8, pretrain_updates=2, pretrain_batch=8, imitation_episodes=8)  # fmt: skip
    variants = dict(cfg.sections["variants"])
    variants["segmentation_drop"] = {"inputs": ["rgb", "segmentation"],
                                     "input_dropout": {"rgb": 0.5}}  # fmt: skip
    cfg = dataclasses.replace(cfg, sections={**cfg.sections, "variants": variants})
    train(cfg, "segmentation_drop", tmp_path / "a", scenes=scenes, progress=False)
    train(cfg, "segmentation_drop", tmp_path / "b", scenes=scenes, stop_after=2, progress=False)
    train(cfg, "segmentation_drop", tmp_path / "b", scenes=scenes, progress=False)
    train(cfg, "segmentation", tmp_path / "c", scenes=scenes, progress=False)
    a, b, c = (torch.load(tmp_path / r / "checkpoints/last.pt", weights_only=False)
               for r in "abc")  # fmt: skip
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert any(not torch.equal(v, c["model"][k]) for k, v in a["model"].items())
    assert a["config"]["variants"]["segmentation_drop"]["input_dropout"] == {"rgb": 0.5}
    assert "input_dropout" not in c["config"]["variants"]["segmentation"]


def test_withheld_inputs_are_zero_in_every_mode():
    """An evaluation's ``--without``: zeros whether or not the model trains, over the draw."""
    model, _ = model_with_dropout(0.5)
    model.withheld = frozenset({"rgb"})
    for train in (True, False):
        model.train(train)
        keep = model.draw_keep(64, "cpu", torch.float32)
        assert set(keep) == {"rgb"} and not keep["rgb"].any()
