"""A trained MVV-IN checkpoint as an evaluated agent.

Each episode runs on its own (batch of one) and every step is timed on its own, so the
latency per step and the cumulative inference time of the paper's Fig. 7 are measured, not
estimated. Success is judged on the episode's true target by replaying the actions in the
scene graph, so a policy told a misrecognised target is scored correctly.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from evaluate.runner import episode_record
from pipeline.constants import ACTIONS, DONE
from pipeline.errors import UserError

MODELS_ROOT = Path("datasets/models")


def checkpoint_for(variant: str, cfg=None, root: Path = MODELS_ROOT) -> Path:
    """``best.pt`` of a trained variant; a name ``cfg`` does not define is refused with the
    valid ones, an untrained one names its stage."""
    if cfg is not None:
        variants = sorted(cfg.section("variants"))
        if variant not in variants:
            import difflib

            near = difflib.get_close_matches(variant, variants, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise UserError(f"unknown variant {variant!r}{hint}; valid: {variants}")
    folder = Path(root) / variant / "checkpoints"
    best = folder / "best.pt"
    if best.exists():
        return best
    if (folder / "NOT_TRAINED").exists():
        raise NotTrainedError(
            f"variant {variant!r} is not trained in this profile: {(folder / 'NOT_TRAINED').read_text().strip()}"
        )
    raise UserError(
        f"{best} not found: run `dvc repro train@{variant}` (or `python -m pipeline train --variant {variant}`)"
    )


class NotTrainedError(UserError):
    pass


class PolicyAgent:
    """Runs a checkpoint's policy; ``run`` plays a list of episodes."""

    def __init__(self, policy, cfg, checkpoint: Path):
        self.policy = policy
        self.cfg = cfg
        self.checkpoint = checkpoint
        self.name = policy.variant_name
        self._split = None

    @classmethod
    def load(cls, cfg, variant: str | None = None, checkpoint: Path | None = None) -> PolicyAgent:
        from train.policy import load_policy

        path = Path(checkpoint) if checkpoint else checkpoint_for(variant, cfg)
        return cls(load_policy(path), cfg, path)

    def _data(self, scenes, split: str):
        from train.driver import load_split
        from train.features import array_shapes, check_same_encoders

        if self._split is None:
            tc = self.policy.train
            data = load_split(self.cfg, tc, self.policy.variant, split, tc.device, scenes)
            check_same_encoders(self.policy.inputs["train"], data.caches, self.checkpoint)
            shapes = array_shapes(data.caches)
            if shapes != self.policy.shapes:
                raise UserError(
                    f"the {split} feature caches have shapes {shapes} but {self.checkpoint} was trained on "
                    f"{self.policy.shapes}: re-run featurize with the checkpoint's encoders, or retrain"
                )
            data.targets = self.policy.target_table(tc.device)
            self._split = data
        return self._split

    def play(
        self, scene, episode, split: str, scenes, seed: int, target: str | None = None
    ) -> tuple[dict, list[float]]:
        """One episode; returns its record (judged on the true target) and the wall time of
        each of its steps."""
        from train.driver import run_episodes

        data = self._data(scenes, split)
        told = dataclasses.replace(episode, target=target) if target else episode
        _, ro = run_episodes(
            self.policy.model,
            self.policy.interaction_loss,
            data,
            [told],
            self.policy.train,
            self.policy.train.learner,
            seed,
        )
        mask = ro.mask.bool()[:, 0].cpu()
        actions = [int(a) for a in ro.actions[:, 0].cpu()[mask]]
        state = episode.start_state
        success = False
        for a in actions:
            if a == DONE:
                success = bool(scene.target_visible(episode.target)[state])
                break
            state = scene.graph.step(state, a)
        told_name = target or episode.target
        record = episode_record(
            scene, episode, told_name, [ACTIONS[a] for a in actions], state, success
        )
        return record, list(ro.step_seconds[: len(actions)])
