"""A policy and the episodes it runs: the one evaluation path of training and evaluation.

    policy = load_policy("datasets/models/baseline/checkpoints/best.pt")
    data = policy_split(policy, cfg, "test")          # caches checked against the checkpoint
    batch = run_episodes(policy, data, episodes)      # EpisodeBatch; batch.results() per episode

Training validates its model through the same ``run_episodes`` (``Policy`` of the model being
trained), the evaluation CLI plays each episode through it, and the attention figure and the
MCAP export read the caches ``policy_split`` opened.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.config import build
from pipeline.constants import DONE, TARGET_CLASSES
from pipeline.errors import UserError
from pipeline.protocol import max_steps, spl_terms
from pipeline.sim.scene import scene_ids
from pipeline.sim.store import get_scene
from train.config import INPUT_CACHE, TrainConfig, VariantConfig
from train.env import TARGET_INDEX, GraphTables, NavEnv
from train.features import FeatureStore, array_shapes, check_same_encoders, open_split_caches
from train.learners import LEARNERS, InnerLoop, argmax_action, rollout, sample_from
from train.model import MVVIN, TARGET_DIM, InteractionLoss


def target_table(device="cpu", source: str = "glove50") -> torch.Tensor:
    """(C, D) word vectors of every target class, in TARGET_CLASSES order (see
    ``TrainConfig.target_embedding``: GloVe 50-d, or a JSON table such as SAVN's 300-d)."""
    from pipeline.speech.embedding import target_embedding

    if source == "auto":
        from pipeline.savn_import.layout import GLOVE_TABLE
        from pipeline.sim.store import DEFAULT_STORE

        table = Path(DEFAULT_STORE) / GLOVE_TABLE
        source = str(table) if table.exists() else "glove50"
    if source == "glove50":
        rows = [target_embedding(t) for t in TARGET_CLASSES]
    else:
        path = Path(source)
        try:
            table = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(
                f"train.target_embedding: cannot read {path} ({e}); run `python -m pipeline "
                f"import-savn` with a release that has thor_glove, or set it to glove50"
            ) from None
        missing = [t for t in TARGET_CLASSES if t not in table]
        if missing:
            raise UserError(f"{path} has no vector for {missing}; it needs every target class")
        rows = [np.asarray(table[t], np.float32) for t in TARGET_CLASSES]
        if len({len(r) for r in rows}) != 1:
            raise UserError(f"{path}: the vectors differ in length")
    return torch.tensor(np.stack(rows), dtype=torch.float32, device=device)


@dataclass
class Split:
    """Scenes, graph tables and feature rows of one dataset split, on one device."""

    scenes: list
    env: NavEnv
    store: FeatureStore
    caches: dict
    targets: torch.Tensor | None = None
    """(C, D) target-class embeddings."""


def load_split(
    cfg, tc: TrainConfig, vc: VariantConfig, split: str, device, scenes=None, appearance=None
) -> Split:
    """``split``'s scenes, graph tables and feature rows. ``appearance``: the sample every
    state is read under (None: one drawn per state and step, as training reads them)."""
    if scenes is None:
        scenes = [get_scene(i.id, cfg) for i in scene_ids(cfg.scenes) if i.split == split]
    if not scenes:
        raise UserError(f"no {split} scenes in profile {cfg.profile!r}")
    caches = open_split_caches(cfg, split, vc.caches, scenes, tc.features, tc.rollouts)
    tables = GraphTables.from_scenes(scenes).to(device)
    store = FeatureStore(caches, [s.id for s in scenes], device, appearance=appearance)
    store.coverage = store.check_states(tables.num_states, tc.missing_features)
    return Split(scenes, NavEnv(tables), store, caches)


def build_model(
    vc: VariantConfig, tc: TrainConfig, shapes: dict, target_dim: int = TARGET_DIM
) -> tuple[MVVIN, InteractionLoss]:
    model = MVVIN(vc.inputs, shapes, INPUT_CACHE, tc.hidden_size, tc.dropout,
                  tc.normalize_features, target_dim, vc.input_dropout)  # fmt: skip
    return model, InteractionLoss(tc.inner_every)


@dataclass
class Policy:
    """A model with what it was trained with: the network, the learned loss (``savn`` adapts
    with it at test time), the configs, and the shapes and fingerprints of its caches."""

    model: torch.nn.Module
    interaction_loss: torch.nn.Module
    train: TrainConfig
    variant: VariantConfig
    variant_name: str
    shapes: dict
    inputs: dict
    """Fingerprints of the caches it was trained on."""
    targets: torch.Tensor | None = None
    """(C, D) target-class vectors it was trained with (None: GloVe 50-d)."""

    def target_table(self, device) -> torch.Tensor:
        return target_table(device) if self.targets is None else self.targets.to(device)


def load_policy(checkpoint: Path | str, device: str = "cpu") -> Policy:
    """Rebuild the model from a checkpoint alone (it carries its resolved config)."""
    from train.checkpoint import load_checkpoint

    ck = load_checkpoint(
        Path(checkpoint), device, "retrain it (`dvc repro train@VARIANT`) or name another file"
    )
    cfg = ck["config"]
    tc = build(TrainConfig, {**cfg["train"], "device": device}, "train")
    name = cfg["variant"]
    vc = build(VariantConfig, cfg["variants"][name], f"variants.{name}")
    targets = ck.get("targets")
    dim = TARGET_DIM if targets is None else int(targets.shape[1])
    model, loss_net = build_model(vc, tc, ck["shapes"], dim)
    model.load_state_dict(ck["model"])
    loss_net.load_state_dict(ck["interaction_loss"])
    return Policy(model.to(device), loss_net.to(device), tc, vc, name, ck["shapes"], ck["inputs"],
                  targets)  # fmt: skip


def policy_split(
    policy: Policy,
    cfg,
    split: str,
    scenes: list | None = None,
    features: str | Path | None = None,
    name: str | None = None,
) -> Split:
    """``split``'s scenes and caches for ``policy`` (``features``: another cache folder). A
    cache made by other encoders or of other shapes than the checkpoint's is refused; ``name``
    is how the errors call the checkpoint."""
    tc = policy.train
    if features is not None:
        tc = build(TrainConfig, {**dataclasses.asdict(tc), "features": str(features)}, "train")
    name = name or f"the {policy.variant_name} checkpoint"
    # An evaluation sees every scene as generated (sample 0), whatever the caches hold.
    data = load_split(cfg, tc, policy.variant, split, tc.device, scenes, appearance=0)
    check_same_encoders(policy.inputs["train"], data.caches, name)
    shapes = array_shapes(data.caches)
    if shapes != policy.shapes:
        raise UserError(
            f"the {split} feature caches have shapes {shapes}, but {name} was trained on "
            f"{policy.shapes}: re-run featurize with the checkpoint's encoders, or retrain"
        )
    data.targets = policy.target_table(tc.device)
    return data


@dataclass(frozen=True)
class EpisodeResult:
    episode_id: str
    actions: list[int]
    """Actions taken, Done included when taken (constants.ACTIONS order)."""
    success: bool
    length: int
    """Episode length in actions, Done included (SAVN's count)."""
    spl: float
    reward: float
    final_state: int
    """The scene's state index where the episode ended."""


@dataclass
class EpisodeBatch:
    """What ``run_episodes`` measured: (N,) tensors per episode, in the episodes' order."""

    episodes: list
    success: torch.Tensor
    """Done taken with the episode's true target in view."""
    length: torch.Tensor
    spl: torch.Tensor
    reward: torch.Tensor
    """Total reward (+5 / -0.01 per step) under the target the policy was told."""
    final_state: torch.Tensor
    actions: list[list[int]]
    step_seconds: list[float]
    """Wall time of each step of the batch (with one episode: its per-decision latency)."""

    def summary(self) -> dict[str, float]:
        """Means over the batch: training's validation figures."""
        return {
            "success": float(self.success.float().mean()),
            "spl": float(self.spl.mean()),
            "reward": float(self.reward.mean()),
            "length": float(self.length.float().mean()),
        }

    def results(self) -> list[EpisodeResult]:
        success, length, spl = self.success.cpu(), self.length.cpu(), self.spl.cpu()
        reward, final = self.reward.cpu(), self.final_state.cpu()
        return [
            EpisodeResult(
                e.episode_id,
                self.actions[i],
                bool(success[i]),
                int(length[i]),
                float(spl[i]),
                float(reward[i]),
                int(final[i]),
            )  # fmt: skip
            for i, e in enumerate(self.episodes)
        ]


def reset_to(env: NavEnv, episodes, told: list[str] | None = None) -> NavEnv:
    """Reset ``env`` to ``episodes`` (pipeline.sim.episodes.Episode) with the evaluation step
    caps (pipeline.protocol); ``told`` replaces each episode's target by what the agent is told."""
    ids = env.tables.scene_ids
    scene = [ids.index(e.scene_id) for e in episodes]
    start = [
        int(env.tables.offset[k]) + e.start_state for k, e in zip(scene, episodes, strict=True)
    ]
    targets = told or [e.target for e in episodes]
    env.reset(scene, [TARGET_INDEX[t] for t in targets], start,
              [max_steps(e.room_type) for e in episodes])  # fmt: skip
    return env


def run_episodes(
    policy: Policy,
    data: Split,
    episodes: list,
    seed: int = 0,
    greedy: bool = False,
    told: list[str] | None = None,
) -> EpisodeBatch:
    """Run ``episodes`` (pipeline.sim.episodes.Episode, all from ``data``'s scenes) in one batch
    with SAVN's evaluation caps; a ``savn`` policy adapts with its learned loss as it goes.
    Actions are sampled (SAVN) from one generator seeded with ``seed``, or the argmax with
    ``greedy``. ``told``: the target each episode's agent is told (a misrecognised command);
    success is judged on the episode's true target."""
    env = reset_to(data.env, episodes, told)
    gen = torch.Generator(device=env.device).manual_seed(seed)
    model, adaptive = policy.model, LEARNERS[policy.train.learner][1]
    was_training = model.training
    model.eval()
    # savn adapts at test time, so its forward passes keep a (short) graph; a3c needs none.
    with torch.set_grad_enabled(adaptive):
        act = argmax_action if greedy else sample_from(gen)
        inner = InnerLoop(policy.interaction_loss, create_graph=False) if adaptive else None
        ro = rollout(model, env, data.store, data.targets, policy.train, act, inner)
    model.train(was_training)
    success, spl = env.success, env.spl()
    if told is not None:
        t = env.tables
        true = torch.tensor([TARGET_INDEX[e.target] for e in episodes], device=env.device)
        last = ro.actions.gather(0, (env.length - 1).clamp(min=0)[None]).squeeze(0)
        success = (last == DONE) & t.visible[env.state, true] & (env.length > 0)
        optimal = t.optimal[env.start, true].clamp(min=1)
        spl = spl_terms(success, env.length, optimal)
    mask = ro.mask.bool().cpu()
    actions = ro.actions.cpu()
    local = env.state - env.tables.offset[env.scene]
    return EpisodeBatch(
        episodes, success, env.length, spl, ro.reward.sum(0), local,
        [actions[mask[:, i], i].tolist() for i in range(len(episodes))], ro.step_seconds,
    )  # fmt: skip
