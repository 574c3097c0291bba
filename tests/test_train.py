"""The MVV-IN agent: env rules (golden episodes), Table I shapes, attention masking, the
meta-gradient against finite differences, resume determinism, bad input, evaluation API."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from featurize.modalities.region import RegionProcessor, masked_softmax
from pipeline.constants import DONE, LOOK_DOWN, MOVE_AHEAD, ROTATE_LEFT, TARGET_CLASSES
from pipeline.errors import UserError
from train.config import INPUT_CACHE, TrainConfig
from train.env import STEP_PENALTY, SUCCESS_REWARD, GraphTables, NavEnv
from train.learners import InnerLoop, forced, rollout
from train.model import MVVIN, InteractionLoss

C = len(TARGET_CLASSES)
SINK = TARGET_CLASSES.index("Sink")


def line_world() -> GraphTables:
    """Hand-made: 3 states in a corridor, MoveAhead 0 -> 1 -> 2, the wall at 2 (MoveAhead
    fails there), rotations and looks are self-loops; the Sink is visible only from state 2."""
    nxt = np.array([[1, 0, 0, 0, 0, 0], [2, 1, 1, 1, 1, 1], [2, 2, 2, 2, 2, 2]])
    vis = np.zeros((3, C), bool)
    vis[2, SINK] = True
    opt = np.full((3, C), -1)
    opt[:, SINK] = [3, 2, 1]
    present = np.zeros(C, bool)
    present[SINK] = True
    return GraphTables.from_arrays(
        [nxt], [vis], [opt], [np.zeros(3, int)], [present], ["FloorPlan401"], ["bathroom"]
    )


def play(env: NavEnv, actions: list[int]) -> list[float]:
    rewards = []
    for a in actions:
        r, _ = env.step(torch.tensor([a]))
        rewards.append(round(float(r[0]), 4))
    return rewards


def test_env_golden_episodes():
    env = NavEnv(line_world())
    # Walk to the sink and stop: 2 moves then a successful Done, length 3 = optimal, SPL 1.
    env.reset([0], [SINK], [0], 30)
    assert play(env, [MOVE_AHEAD, MOVE_AHEAD, DONE]) == [STEP_PENALTY] * 2 + [SUCCESS_REWARD]
    assert env.success.tolist() == [True] and env.length.tolist() == [3]
    assert env.done.tolist() == [True] and float(env.spl()[0]) == 1.0
    # After Done the episode is over: further actions do nothing and earn nothing.
    assert play(env, [MOVE_AHEAD]) == [0.0] and env.length.tolist() == [3]
    # Done where the sink is not visible fails, costs a step, and ends the episode.
    env.reset([0], [SINK], [0], 30)
    assert play(env, [DONE]) == [STEP_PENALTY]
    assert env.done.tolist() == [True] and env.success.tolist() == [False]
    assert float(env.spl()[0]) == 0.0
    # A failed move (wall at 2) keeps the state; a detour gives SPL 3 / 5.
    env.reset([0], [SINK], [0], 30)
    play(env, [MOVE_AHEAD, MOVE_AHEAD, MOVE_AHEAD, ROTATE_LEFT])
    assert env.state.tolist() == [2] and not env.done[0]
    play(env, [DONE])
    assert env.success[0] and abs(float(env.spl()[0]) - 3 / 5) < 1e-6
    # The step cap ends an episode without success.
    env.reset([0], [SINK], [0], 2)
    assert play(env, [LOOK_DOWN, MOVE_AHEAD]) == [STEP_PENALTY] * 2
    assert env.done.tolist() == [True] and env.success.tolist() == [False]


def test_failed_done_reward_costs_only_a_wrong_done():
    env = NavEnv(line_world(), failed_done_reward=-1.0)
    env.reset([0, 0, 0, 0], [SINK] * 4, [0, 1, 2, 0], 30)
    r, done = env.step(torch.tensor([DONE, MOVE_AHEAD, DONE, LOOK_DOWN]))
    # A Done out of view pays -1; a move, a look and a Done in view keep SAVN's rewards.
    assert r.tolist() == pytest.approx([-1.0, STEP_PENALTY, SUCCESS_REWARD, STEP_PENALTY])
    assert done.tolist() == [True, False, True, False]
    # A finished episode earns nothing, whatever it is sent.
    r, _ = env.step(torch.tensor([DONE, DONE, DONE, DONE]))
    assert r.tolist() == pytest.approx([0.0, SUCCESS_REWARD, 0.0, -1.0])
    with pytest.raises(Exception, match="failed_done_reward"):
        TrainConfig(failed_done_reward=0.5)


def test_env_steps_many_episodes_at_once():
    env = NavEnv(line_world())
    env.reset([0, 0, 0], [SINK] * 3, [0, 1, 2], 30)
    r, done = env.step(torch.tensor([DONE, MOVE_AHEAD, DONE]))
    assert r.tolist() == pytest.approx([STEP_PENALTY, STEP_PENALTY, SUCCESS_REWARD])
    assert done.tolist() == [True, False, True] and env.state.tolist() == [0, 2, 2]
    env.sample(64, 30, torch.Generator().manual_seed(0))
    assert (env.target == SINK).all() and (env.state == env.start).all()


def shapes_for(*caches, d=12):
    table = {
        "rgb": {"features": [512, 7, 7]},
        "segmentation": {"features": [2048]},
        "depth": {"features": [1, 48, 64]},
        "region": {"features": [7, d], "boxes": [7, 4], "mask": [7]},
    }
    return {c: table[c] for c in caches}


def fake_obs(shapes, n):
    obs = {}
    for m, arrays in shapes.items():
        obs[m] = {k: torch.rand(n, *s) for k, s in arrays.items()}
        if "mask" in obs[m]:
            obs[m]["mask"] = torch.rand(n, 7) > 0.3
    return obs


@pytest.mark.parametrize(
    "inputs, a_channels",
    [
        (("rgb",), 64 + 64 + 10),  # SAVN: 138 channels before the pointwise conv
        (("rgb", "segmentation"), 138 + 64),
        (("rgb", "depth"), 138 + 64),
        (("rgb", "depth_native"), 138 + 64),
        (("rgb", "region_attention", "region_proposal"), 138 + 64 + 10),
        (("rgb", "segmentation", "region_feature"), 138 + 64 + 64),
    ],
)
def test_model_shapes_table_i(inputs, a_channels):
    caches = tuple(dict.fromkeys(INPUT_CACHE[i] for i in inputs))
    shapes = shapes_for(*caches)
    model = MVVIN(inputs, shapes, INPUT_CACHE, hidden_size=512)
    assert model.fuse.in_channels == a_channels and model.fuse.out_channels == 64
    assert model.lstm.ih.in_features == 64 * 7 * 7 and model.lstm.hh.in_features == 512
    n = 3
    obs = fake_obs(shapes, n)
    e = model.embed(obs, torch.rand(n, 50), torch.rand(n, 6))
    assert e.shape == (n, 3136)
    logits, value, hx, cx = model(
        obs, torch.rand(n, 50), torch.rand(n, 6), *[torch.zeros(n, 512)] * 2
    )
    assert logits.shape == (n, 6) and value.shape == (n,) and hx.shape == cx.shape == (n, 512)
    for name, proc in model.processors.items():
        x = obs[INPUT_CACHE[name]]
        x = x if isinstance(proc, torch.nn.Module) and name.startswith("region") else x["features"]
        assert proc(x).shape == (n, proc.out_channels, 7, 7)


def test_depth_stack_is_table_i():
    model = MVVIN(("depth",), shapes_for("depth"), INPUT_CACHE, hidden_size=8)
    convs = model.processors["depth"].convs
    assert [c.stride for c in convs] == [(3, 3), (2, 3), (2, 3), (2, 1), (2, 2)]
    assert all(c.kernel_size == (3, 3) and c.padding == (0, 0) for c in convs)
    x = torch.rand(2, 1, 384, 512)
    for c in convs:
        x = c(x)
    assert x.shape == (2, 64, 7, 7)  # the paper's 384x512 map -> exactly 7x7


def test_native_depth_stack_keeps_the_map_size():
    from featurize.modalities.depth import native_stack

    # 128x128 (the default's render): 63, 31, 15, 7 with four stride-2 unpadded 3x3 convs.
    proc = MVVIN(("depth_native",), {"depth": {"features": [1, 128, 128]}}, INPUT_CACHE,
                 hidden_size=8).processors["depth_native"]  # fmt: skip
    convs = proc.convs
    assert [c.stride for c in convs] == [(2, 2)] * 4 and native_stack((128, 128)) == 4
    assert [c.out_channels for c in convs] == [16, 32, 64, 64]
    assert all(c.kernel_size == (3, 3) and c.padding == (0, 0) for c in convs)
    # No resize: the map goes into the first conv as it is (the Table I input resizes it).
    x = torch.rand(2, 1, 128, 128)
    y = x
    for c in convs:
        y = torch.relu(c(y))
    assert y.shape == (2, 64, 7, 7)
    torch.testing.assert_close(proc(x), y)
    # Sides still above 7 are average-pooled: 48x64 -> 23x31 -> 11x15 -> pooled 7x7.
    proc = MVVIN(("depth_native",), shapes_for("depth"), INPUT_CACHE,
                 hidden_size=8).processors["depth_native"]  # fmt: skip
    assert len(proc.convs) == 2
    x = torch.rand(3, 1, 48, 64)
    y = torch.relu(proc.convs[1](torch.relu(proc.convs[0](x))))
    assert y.shape == (3, 64, 11, 15)
    torch.testing.assert_close(proc(x), torch.nn.functional.adaptive_avg_pool2d(y, 7))
    assert native_stack((15, 15)) == 1  # 15 -> 7: the smallest map that takes one conv
    with pytest.raises(ValueError, match="too small"):
        native_stack((14, 64))


def test_attention_masks_padded_regions():
    proc = RegionProcessor(12, attention=True)
    feats = torch.rand(4, 7, 12)
    mask = torch.tensor([[1, 1, 0, 0, 0, 0, 0]] * 3 + [[0] * 7], dtype=torch.bool)
    values = torch.relu(proc.fc(feats))
    w = proc.weights(values, mask)
    assert (w[~mask] == 0).all()
    assert torch.allclose(w[:3].sum(-1), torch.ones(3)) and (w[3] == 0).all()
    # Changing a padded region's feature changes nothing.
    out = proc({"features": feats, "mask": mask})
    feats2 = feats.clone()
    feats2[:, 3:] = 100.0
    assert torch.equal(out, proc({"features": feats2, "mask": mask}))
    assert (masked_softmax(torch.zeros(1, 3), torch.zeros(1, 3, dtype=torch.bool)) == 0).all()
    # A state with nothing in view (every region masked) must not make gradients NaN, also
    # the second-order ones savn's meta-gradient takes through its inner step.
    params = list(proc.parameters())
    (g,) = torch.autograd.grad(
        proc({"features": feats, "mask": mask}).pow(2).sum(), [params[0]], create_graph=True
    )
    g.pow(2).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in params if p.grad is not None)


class ArrayStore:
    """Features from plain tensors indexed by global state (a FeatureStore stand-in)."""

    def __init__(self, arrays):
        self.arrays = arrays

    def gather(self, states, dtype=torch.float32):
        return {m: {k: _as(v[states], dtype) for k, v in a.items()} for m, a in self.arrays.items()}


def _as(v: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return v.to(dtype) if v.is_floating_point() else v


FORCED_ACTIONS = torch.tensor([[4, 1], [1, 0], [0, 3], [3, 0], [0, 5], [5, 5]])
"""(T, N) actions of the float64 gradient tests: both episodes end with Done."""


def float64_line_setup():
    """Seeded float64 corridor world, random 2x7x7 features, a tiny model and learned loss."""
    torch.manual_seed(0)
    tables = line_world()
    shapes = {"rgb": {"features": [2, 7, 7]}}
    store = ArrayStore({"rgb": {"features": torch.rand(3, 2, 7, 7, dtype=torch.float64)}})
    model = MVVIN(("rgb",), shapes, INPUT_CACHE, hidden_size=4).double()
    return tables, store, model, InteractionLoss(2).double()


STAGGERED_ACTIONS = torch.tensor([[5, 4, 1], [5, 1, 0], [5, 5, 3], [5, 5, 0], [5, 5, 4], [5, 5, 5]])
"""(T, N) actions of three episodes: one done before the first inner step, one between the
first and the second (so the second holds fewer episodes' weights), one to the cap."""


@pytest.mark.parametrize("actions", [FORCED_ACTIONS, STAGGERED_ACTIONS], ids=["two", "staggered"])
def test_meta_gradient_matches_finite_differences(actions):
    """d L_nav(theta - lr * d L_int(theta, phi)/d theta) / d(theta, phi), eq. (5), through two
    inner steps with create_graph, against central differences (float64, forced actions)."""
    tables, store, model, loss_net = float64_line_setup()
    cfg = TrainConfig(inner_every=2, inner_max=2, inner_lr=0.5)
    targets, n = torch.rand(C, 50, dtype=torch.float64), actions.shape[1]
    w = torch.rand(3, 6, n, dtype=torch.float64)

    def outer_loss():
        env = NavEnv(tables)
        env.reset([0] * n, [SINK] * n, [i % 2 for i in range(n)], 6)
        ro = rollout(model, env, store, targets, cfg, forced(actions), InnerLoop(loss_net))
        # A3C's loss detaches its advantages (so finite differences would not see the same
        # function); a fixed mix of the same per-step terms tests the path through the
        # inner steps all the same.
        return (ro.log_prob * w[0] + ro.value**2 * w[1] + ro.entropy * w[2]).sum()

    loss = outer_loss()
    probes = [(model.actor.weight, (1, 2)), (model.fuse.weight, (3, 0, 0, 0)),
              (loss_net.conv1.weight, (0, 1, 0)), (model.lstm.ih.weight, (2, 5))]  # fmt: skip
    grads = torch.autograd.grad(loss, [p for p, _ in probes])
    eps = 1e-6
    for (p, idx), g in zip(probes, grads, strict=True):
        # Not under no_grad: the inner steps differentiate the learned loss themselves.
        p.data[idx] += eps
        up = float(outer_loss().detach())
        p.data[idx] -= 2 * eps
        down = float(outer_loss().detach())
        p.data[idx] += eps
        fd = (up - down) / (2 * eps)
        assert abs(float(g[idx]) - fd) < 1e-6 * max(1.0, abs(fd)), (idx, float(g[idx]), fd)
    # phi gets a gradient only through the inner steps: it must be non-zero.
    assert float(grads[2].abs().sum()) > 0


def with_train(cfg, **overrides):
    sections = dict(cfg.sections)
    sections["train"] = {**sections["train"], **overrides}
    return dataclasses.replace(cfg, sections=sections)


@pytest.mark.parametrize("learner", ["a3c", "savn"])
def test_resume_is_exact(tiny_setup, tmp_path, learner):
    from train.driver import train

    cfg, root, scenes = tiny_setup
    # Every phase: behaviour cloning, DAgger (the first 8 episodes), then the learner.
    cfg = with_train(cfg, features=str(root), learner=learner, episodes=16, num_envs=4,
                     eval_every=8, dropout=0.25, pretrain_updates=2, pretrain_batch=8,
                     imitation_episodes=8, normalize_features=True)  # fmt: skip
    a = train(cfg, "segmentation_region", tmp_path / "a", scenes=scenes, progress=False)
    train(cfg, "segmentation_region", tmp_path / "b", scenes=scenes, stop_after=2, progress=False)
    b = train(cfg, "segmentation_region", tmp_path / "b", scenes=scenes, progress=False)
    assert a["update"] == b["update"] == 4
    assert [c["phase"] for c in a["curves"]] == ["pretrain", "imitation", learner]
    wa = torch.load(tmp_path / "a/checkpoints/last.pt", weights_only=False)
    wb = torch.load(tmp_path / "b/checkpoints/last.pt", weights_only=False)
    for k, v in wa["model"].items():
        assert torch.equal(v, wb["model"][k]), k
    for k, v in wa["interaction_loss"].items():
        assert torch.equal(v, wb["interaction_loss"][k]), k
    assert wa["config"]["train"]["learner"] == learner and "val" in wa["inputs"]
    assert (tmp_path / "a/checkpoints/best.pt").exists()
    for f in ("metrics.json", "curves.json", "curves.png"):
        assert (tmp_path / "a" / f).exists()
    import json

    assert json.loads((tmp_path / "a/metrics.json").read_text())["world_size"] == 1


def test_policy_api_and_bad_input(tiny_setup, tmp_path, monkeypatch):
    from pipeline.sim.episodes import sample_episodes
    from train import driver
    from train.policy import load_policy, policy_split, run_episodes

    cfg, root, scenes = tiny_setup
    cfg = with_train(cfg, features=str(root), episodes=8, num_envs=4, eval_every=4)
    driver.train(cfg, "baseline", tmp_path / "m", scenes=scenes, progress=False)
    policy = load_policy(tmp_path / "m/checkpoints/best.pt")
    episodes = sample_episodes(scenes["val"], 3, seed=5)
    data = policy_split(policy, cfg, "val", scenes["val"])
    results = run_episodes(policy, data, episodes).results()
    assert len(results) == len(episodes)
    for r, e in zip(results, episodes, strict=True):
        assert r.episode_id == e.episode_id and len(r.actions) == r.length <= 100
        assert r.success == (r.actions[-1] == DONE and r.spl > 0)
    # Told another target, an episode is still judged on its own (true) target.
    others = [next(t for t in TARGET_CLASSES if t != e.target) for e in episodes]
    told = run_episodes(policy, data, episodes, told=others)
    for r, e, k in zip(told.results(), episodes, range(len(episodes)), strict=True):
        scene = next(s for s in scenes["val"] if s.id == e.scene_id)
        seen = bool(scene.target_visible(e.target)[r.final_state])
        assert r.success == (r.actions[-1] == DONE and seen)
        want = e.optimal_length / max(r.length, e.optimal_length) if r.success else 0.0
        assert r.spl == pytest.approx(want, rel=1e-6)
        assert told.final_state[k] == r.final_state
    # savn adapts at test time over a whole capped episode (Done made unlikely).
    policy.model.actor.bias.data[DONE] = -1e3
    long = run_episodes(policy, data, episodes[:2]).results()
    from pipeline.protocol import max_steps

    caps = [max_steps(e.room_type) for e in episodes[:2]]  # SAVN's evaluation caps
    assert [r.length for r in long] == caps and not any(r.success for r in long)
    # A cache whose shape disagrees with the checkpoint is refused.
    from train.synthetic import write_synthetic_caches

    other = tmp_path / "other"
    write_synthetic_caches(
        other, "val", scenes["val"], ("rgb",), shapes={"rgb": {"features": (3, 7, 7)}}
    )
    with pytest.raises(UserError, match="checkpoint was trained on"):
        policy_split(policy, cfg, "val", scenes["val"], features=other)
    # A variant whose modality has no cache: the error names the featurize stage.
    cfg_missing = with_train(cfg, features=str(tmp_path / "nowhere"))
    with pytest.raises(UserError, match=r"dvc repro featurize@rgb"):
        driver.train(cfg_missing, "baseline", tmp_path / "x", scenes=scenes, progress=False)
    # A NaN loss stops training and keeps the last good checkpoint (the RL phase: no warm start).
    cfg = with_train(cfg, pretrain_updates=0, imitation_episodes=0)
    out = tmp_path / "nan"
    driver.train(cfg, "baseline", out, scenes=scenes, progress=False, stop_after=1)
    good = (out / "checkpoints/last.pt").read_bytes()
    monkeypatch.setattr(driver, "a3c_loss", lambda ro, c: (torch.tensor(float("nan")), {}))
    with pytest.raises(driver.TrainingDiverged):
        driver.train(cfg, "baseline", out, scenes=scenes, progress=False)
    assert (out / "checkpoints/last.pt").read_bytes() == good


def branch_world() -> GraphTables:
    """Hand-made: from state 0 MoveAhead leads to 1 and RotateLeft to 3, both one move from
    the sink's view at 2 (1 -> 2 by MoveAhead, 3 -> 2 by MoveAhead); RotateRight fails (stays);
    the looks lead to 4, a dead end from which nothing is reachable. Optimal lengths by hand:
    2: 1 (Done), 1 and 3: 2, 0: 3, 4: unreachable (-1)."""
    nxt = np.array(
        [[1, 3, 0, 4, 4, 0], [2, 1, 1, 1, 1, 1], [2, 2, 2, 2, 2, 2], [2, 3, 3, 3, 3, 3],
         [4, 4, 4, 4, 4, 4]]
    )  # fmt: skip
    vis = np.zeros((5, C), bool)
    vis[2, SINK] = True
    opt = np.full((5, C), -1)
    opt[:, SINK] = [3, 2, 1, 2, -1]
    present = np.zeros(C, bool)
    present[SINK] = True
    return GraphTables.from_arrays(
        [nxt], [vis], [opt], [np.zeros(5, int)], [present], ["FloorPlan401"], ["bathroom"]
    )


def test_expert_labels_every_shortest_path_action():
    env = NavEnv(branch_world())
    env.reset([0] * 5, [SINK] * 5, [0, 1, 2, 3, 4], 30)
    labels = env.expert().int().tolist()
    assert labels[0] == [1, 1, 0, 0, 0, 0]  # MoveAhead and RotateLeft both save a step
    assert labels[1] == [1, 0, 0, 0, 0, 0]
    assert labels[2] == [0, 0, 0, 0, 0, 1]  # in view: Done alone
    assert labels[3] == [1, 0, 0, 0, 0, 0]
    assert labels[4] == [0] * 6  # nothing reachable: no label
    # Following any labelled action reaches the view and succeeds in the optimal length.
    env.reset([0], [SINK], [0], 30)
    while not env.done[0]:
        env.step(env.expert().float().argmax(-1))
    assert env.success[0] and float(env.spl()[0]) == 1.0


def test_imitation_loss_is_expert_nll():
    from train.learners import imitation_loss

    torch.manual_seed(0)
    env = NavEnv(branch_world())
    shapes = shapes_for("rgb")
    model = MVVIN(("rgb",), shapes, INPUT_CACHE, hidden_size=8)
    obs = fake_obs(shapes, 1)

    class Store:
        def gather(self, states, dtype=torch.float32):
            return {m: {k: _as(v.expand(len(states), *v.shape[1:]), dtype) for k, v in a.items()}
                    for m, a in obs.items()}  # fmt: skip

    cfg = TrainConfig(learner="a3c")
    env.reset([0, 0], [SINK] * 2, [0, 4], 3)
    targets = torch.randn(C, 50)
    actions = torch.tensor([[MOVE_AHEAD, ROTATE_LEFT], [MOVE_AHEAD, MOVE_AHEAD], [DONE, DONE]])
    ro = rollout(model, env, Store(), targets, cfg, forced(actions), expert=True)
    # Episode 0: states 0, 1, 2 with expert sets {Ahead, Left}, {Ahead}, {Done}; episode 1
    # sits in the dead end (no label, so no imitation term) until its cap.
    assert ro.imitation[:, 1].tolist() == [0.0, 0.0, 0.0]
    assert (ro.imitation[:, 0] > 0).all()
    loss, info = imitation_loss(ro, cfg)
    assert info["imitation_loss"] == pytest.approx(
        float(ro.imitation[:, 0].detach().sum()) / 2, rel=1e-5
    )
    loss.backward()
    assert model.actor.weight.grad.abs().sum() > 0


def test_feature_standardisation_is_in_the_checkpoint():
    from train.model import feature_stats

    shapes = shapes_for("rgb", "region")
    rgb = np.random.default_rng(0).normal(3.0, 2.0, (64, 512, 7, 7)).astype(np.float16)
    region = np.random.default_rng(1).normal(-1.0, 0.5, (64, 7, 12)).astype(np.float32)
    mask = np.zeros((64, 7), bool)
    mask[:, :3] = True
    region[~mask] = 0
    stats = feature_stats({"rgb": {"features": rgb}, "region": {"features": region, "mask": mask}})
    assert stats["rgb"][0].shape == (512, 1, 1) and stats["region"][0].shape == (12,)
    assert float(stats["rgb"][0].mean()) == pytest.approx(3.0, abs=0.05)
    assert float(stats["region"][0].mean()) == pytest.approx(-1.0, abs=0.05)  # valid rows only
    # Folded into the first layers, the standardisation gives what a plain model gives on
    # standardised inputs, and it travels in the state dict.
    inputs = ("rgb", "region_attention")
    torch.manual_seed(0)
    model = MVVIN(inputs, shapes, INPUT_CACHE, hidden_size=8, normalize=True)
    model.set_feature_stats(stats)
    again = MVVIN(inputs, shapes, INPUT_CACHE, hidden_size=8, normalize=True)
    again.load_state_dict(model.state_dict())
    plain = MVVIN(inputs, shapes, INPUT_CACHE, hidden_size=8)
    plain.load_state_dict(model.state_dict(), strict=False)
    for m in (again, plain):
        m.eval()
    raw = {
        "rgb": {"features": torch.from_numpy(rgb[:2]).float()},
        "region": {"features": torch.from_numpy(region[:2]), "mask": torch.from_numpy(mask[:2]),
                   "boxes": torch.rand(2, 7, 4)},
    }  # fmt: skip
    std = {
        "rgb": {"features": (raw["rgb"]["features"] - stats["rgb"][0]) / stats["rgb"][1]},
        "region": {**raw["region"],
                   "features": (raw["region"]["features"] - stats["region"][0]) / stats["region"][1]},
    }  # fmt: skip
    args = (torch.randn(2, 50), torch.zeros(2, 6), torch.zeros(2, 8), torch.zeros(2, 8))
    a, b = again(raw, *args), plain(std, *args)
    for x, y in zip(a, b, strict=True):
        assert torch.allclose(x, y, atol=1e-4)


def test_behaviour_cloning_step(tiny_setup):
    import copy

    from train.config import variant_config
    from train.driver import pretrain_step
    from train.policy import build_model, load_split, target_table

    cfg, root, scenes = tiny_setup
    cfg = with_train(cfg, features=str(root), pretrain_batch=256, dropout=0.0)
    tc, vc = train_config_of(cfg), variant_config(cfg, "baseline")
    split = load_split(cfg, tc, vc, "train", "cpu", scenes["train"])
    split.targets = target_table()
    torch.manual_seed(0)
    model, _ = build_model(vc, tc, {"rgb": {"features": list(split.caches["rgb"].shape)}})
    before = copy.deepcopy(model)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss = pretrain_step(model, opt, split, tc, torch.Generator().manual_seed(0))
    env = split.env  # holds the batch: states drawn from the whole scene, not only starts
    assert len(set(env.state.tolist())) > 100
    assert (env.tables.present[env.scene, env.target]).all()
    label = env.expert()
    n = len(env.state)
    obs = split.store.gather(env.state)
    with torch.no_grad():
        logits = before(obs, split.targets[env.target], torch.zeros(n, 6),
                        torch.zeros(n, tc.hidden_size), torch.zeros(n, tc.hidden_size))[0]  # fmt: skip
    p = logits.softmax(-1)
    ok = label.any(-1)
    expect = -torch.log((p * label).sum(-1))[ok].mean()
    assert loss == pytest.approx(float(expect), rel=1e-4)
    moved = [
        not torch.equal(a, b) for a, b in zip(model.parameters(), before.parameters(), strict=True)
    ]
    assert any(moved)


def train_config_of(cfg):
    from train.config import train_config

    return train_config(cfg)


@pytest.mark.parametrize("learner", ["a3c", "savn"])
def test_time_batched_gates_give_the_plain_gradients(learner, monkeypatch):
    """The LSTM gates' weight gradient taken once per batch of episodes (``TimeBatchedGates``;
    savn with the LSTM shared, the rest adapted) equals autograd's per-step sum, and so do
    all other gradients (float64, forced actions, through savn's inner steps)."""
    import train.learners as learners

    tables, store, model, loss_net = float64_line_setup()
    cfg = TrainConfig(learner=learner, inner_every=2, inner_max=2, inner_lr=0.5,
                      adapt=("processors", "target", "action", "fuse", "actor", "critic"))  # fmt: skip
    targets, actions = torch.rand(C, 50, dtype=torch.float64), FORCED_ACTIONS
    params = list(model.parameters()) + list(loss_net.parameters())

    def gradients():
        env = NavEnv(tables)
        env.reset([0, 0], [SINK, SINK], [0, 1], 6)
        inner = InnerLoop(loss_net) if learner == "savn" else None
        ro = rollout(model, env, store, targets, cfg, forced(actions), inner)
        assert model.lstm.time_batched is None  # set for the rollout only
        for p in params:
            p.grad = None
        learners.a3c_loss(ro, cfg)[0].backward()
        return [torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in params]

    from train.model import TimeBatchedGates

    made, calls = TimeBatchedGates.recorded, []
    monkeypatch.setattr(
        TimeBatchedGates, "recorded", lambda self: calls.append(made(self)) or calls[-1]
    )
    batched = gradients()
    if learner == "savn":  # the inner steps' recorded weights: one concatenation per rollout
        assert len(calls) > 1 and len({id(w) for w in calls}) == 1
    real = learners.time_batched_gates
    monkeypatch.setattr(learners, "time_batched_gates", lambda m, c, d, on: real(m, c, d, False))
    per_step = gradients()
    names = [k for k, _ in model.named_parameters()] + [k for k, _ in loss_net.named_parameters()]
    for name, a, b in zip(names, batched, per_step, strict=True):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12), name
    assert float(batched[names.index("lstm.ih.weight")].abs().sum()) > 0


def test_shared_lstm_outside_vmap_is_the_same_function():
    """savn with the LSTM not adapted runs it (and the heads) batched outside vmap: the same
    outputs as vmap over the whole network with every episode's copy of the same weights."""
    from train.learners import forward

    torch.manual_seed(0)
    shapes = shapes_for("rgb")
    model = MVVIN(("rgb",), shapes, INPUT_CACHE, hidden_size=8).double().eval()
    n = 3
    obs = {"rgb": {"features": torch.rand(n, 512, 7, 7, dtype=torch.float64)}}
    args = (torch.rand(n, 50, dtype=torch.float64), torch.rand(n, 6, dtype=torch.float64),
            torch.rand(n, 8, dtype=torch.float64), torch.rand(n, 8, dtype=torch.float64))  # fmt: skip
    per_episode = {k: v.unsqueeze(0).expand(n, *v.shape) + 0.01 * torch.randn(n, *v.shape)
                   for k, v in model.named_parameters()}  # fmt: skip
    heads = {k: v for k, v in per_episode.items() if not k.startswith("lstm.")}
    lstm = {k: v[0].expand_as(v) for k, v in per_episode.items() if k.startswith("lstm.")}
    with torch.no_grad():
        for k, v in model.named_parameters():
            if k.startswith("lstm."):
                v.copy_(lstm[k][0])
    split = forward(model, heads, obs, *args)
    whole = forward(model, {**heads, **lstm}, obs, *args)
    for a, b in zip(split, whole, strict=True):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)


def test_adaptation_keeps_no_step_weights_once_no_inner_step_is_left(monkeypatch):
    """Test-time savn: after the last inner step the per-step weights are not kept (they
    would hold every step's copy for the rest of the episodes); the rollout is the same."""
    import train.learners as learners

    made = []

    class Recorded(learners.EpisodeWeights):
        def __init__(self, *args):
            super().__init__(*args)
            made.append(self)

    monkeypatch.setattr(learners, "EpisodeWeights", Recorded)
    tables, store, model, loss_net = float64_line_setup()
    cfg = TrainConfig(inner_every=2, inner_max=1, inner_lr=0.5)
    targets = torch.rand(C, 50, dtype=torch.float64)

    def run():
        env = NavEnv(tables)
        env.reset([0, 0], [SINK, SINK], [0, 1], 6)
        inner = InnerLoop(loss_net, create_graph=False)
        return rollout(model, env, store, targets, cfg, forced(FORCED_ACTIONS), inner)

    lean = run()
    assert not made[-1].adapting and made[-1].views == []
    monkeypatch.setattr(Recorded, "stop_adapting", lambda self: None)
    kept = run()
    assert len(made[-1].views) > 0
    assert torch.equal(lean.log_prob, kept.log_prob) and torch.equal(lean.value, kept.value)


def test_training_with_the_search_expert_labels_from_its_memory(tiny_setup, tmp_path):
    """A run with ``train.expert: search`` builds the tables from the training scenes, its warm
    start learns from the search expert's labels (another loss than the shortest path's) and
    the checkpoint records the expert."""
    from train import driver
    from train.checkpoint import load_checkpoint

    cfg, root, scenes = tiny_setup
    common = dict(features=str(root), episodes=8, num_envs=4, eval_every=8, pretrain_updates=2,
                  pretrain_batch=16, imitation_episodes=8)  # fmt: skip
    seen = []
    original = driver.SearchTables.from_scenes

    def spy(scene_list, render_cfg, visibility_cfg):
        seen.append([s.id for s in scene_list])
        return original(scene_list, render_cfg, visibility_cfg)

    weights = {}
    for expert in ("shortest", "search"):
        out = tmp_path / expert
        run_cfg = with_train(cfg, expert=expert, **common)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(driver.SearchTables, "from_scenes", staticmethod(spy))
            driver.train(run_cfg, "baseline", out, scenes=scenes, progress=False)
        ck = load_checkpoint(out / "checkpoints" / "last.pt", "cpu", "retrain")
        assert ck["config"]["train"]["expert"] == expert
        weights[expert] = ck["model"]
    assert seen == [["FloorPlan401"]]  # built once, for the search run's training scenes only
    # The same seeds and episodes: only the labels differ, and so do the weights.
    assert weights["search"].keys() == weights["shortest"].keys()
    assert any(not torch.equal(w, weights["shortest"][k]) for k, w in weights["search"].items())


def test_precision_comparison_is_paired_on_the_same_episodes():
    from train.bench import compare_precisions

    # Two seeds, 200 episodes: float32 succeeds on the first 120 (seed 0) and 100 (seed 1).
    fp32 = [[1.0] * 120 + [0.0] * 80, [1.0] * 100 + [0.0] * 100]
    same = compare_precisions({"bfloat16": fp32, "float32": fp32}, {"bfloat16": fp32,
                              "float32": fp32}, {"bfloat16": 1.0, "float32": 2.0})  # fmt: skip
    # The seeds of the two paths are resampled independently (conservative for seed-matched
    # runs), so the interval of identical rows is the seeds' spread around 0.
    lo, hi = same["bf16_minus_fp32_95"]
    assert same["bf16_minus_fp32"] == 0.0 and -0.11 <= lo < 0 < hi <= 0.11
    assert same["bf16_not_shown_worse"] and same["fp32_val_success"] == 0.55
    assert same["fp32_val_success_per_seed"] == [0.6, 0.5] and same["bf16_seconds"] == 1.0
    # bfloat16 fails 40 of float32's successes in every seed: 0.2 lower, the interval below 0.
    bf16 = [[1.0] * 80 + [0.0] * 120, [1.0] * 60 + [0.0] * 140]
    worse = compare_precisions({"bfloat16": bf16, "float32": fp32}, {"bfloat16": bf16,
                               "float32": fp32}, {"bfloat16": 1.0, "float32": 1.0})  # fmt: skip
    assert worse["bf16_minus_fp32"] == -0.2
    assert worse["bf16_minus_fp32_95"][1] < 0 and not worse["bf16_not_shown_worse"]
    assert worse["bf16_val_success_per_seed"] == [0.4, 0.3]
