"""What evaluation reuses: a checkpoint rebuilt from the file alone, run on given episodes.

policy = load_policy("datasets/models/baseline/best.pt")
results = run_policy(policy, episodes, split="test")   # list[EpisodeResult]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from pipeline.config import build
from pipeline.errors import UserError
from train.config import TrainConfig, VariantConfig
from train.driver import Split, build_model, load_split, run_episodes, target_table
from train.features import array_shapes, check_same_encoders
from train.model import TARGET_DIM


@dataclass
class Policy:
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


def load_policy(checkpoint: Path | str, device: str = "cpu") -> Policy:
    """Rebuild the model from a checkpoint alone (it carries its resolved config)."""
    from train.driver import load_checkpoint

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


def run_policy(
    policy: Policy,
    episodes: list,
    cfg,
    split: str = "test",
    scenes: list | None = None,
    features: str | Path | None = None,
    seed: int = 0,
    greedy: bool = False,
) -> list[EpisodeResult]:
    """Run ``episodes`` (pipeline.sim.episodes.Episode, all from ``split``'s scenes) in one
    batch with SAVN's evaluation caps (100 steps, 200 in living rooms); a ``savn`` policy
    adapts with its learned loss as it goes. Actions are sampled (SAVN) unless ``greedy``.
    A cache whose shapes differ from the checkpoint's is refused."""
    tc = policy.train
    if features is not None:
        tc = build(TrainConfig, {**_asdict(tc), "features": str(features)}, "train")
    ids = {e.scene_id for e in episodes}
    if scenes is not None:
        scenes = [s for s in scenes if s.id in ids]
    data: Split = load_split(cfg, tc, policy.variant, split, tc.device, scenes)
    check_same_encoders(
        policy.inputs["train"], data.caches, f"the {policy.variant_name} checkpoint"
    )
    shapes = array_shapes(data.caches)
    if shapes != policy.shapes:
        raise UserError(
            f"the {split} caches have shapes {shapes}, the checkpoint was trained on "
            f"{policy.shapes}: re-run featurize with the checkpoint's encoders or retrain"
        )
    data.targets = policy.target_table(tc.device)
    env, ro = run_episodes(
        policy.model, policy.interaction_loss, data, episodes, tc, tc.learner, seed, greedy
    )
    mask = ro.mask.bool().cpu()
    acts = ro.actions.cpu()
    rewards = (ro.reward.cpu() * mask).sum(0)
    spl = env.spl().cpu()
    return [
        EpisodeResult(
            e.episode_id,
            acts[mask[:, i], i].tolist(),
            bool(env.success[i]),
            int(env.length[i]),
            float(spl[i]),
            float(rewards[i]),
        )
        for i, e in enumerate(episodes)
    ]


def _asdict(tc: TrainConfig) -> dict:
    import dataclasses

    return dataclasses.asdict(tc)
