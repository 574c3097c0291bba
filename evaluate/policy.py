"""A trained MVV-IN checkpoint as an evaluated agent.

Each episode runs on its own (batch of one, seeded by its index) through
``train.policy.run_episodes``, and every step is timed on its own, so the latency per step and
the cumulative inference time of the paper's Fig. 7 are measured, not estimated. Success is
judged on the episode's true target, so a policy told a misrecognised target is scored
correctly.
"""

from __future__ import annotations

from pathlib import Path

from evaluate.runner import episode_record
from pipeline.constants import ACTIONS
from pipeline.errors import UserError

MODELS_ROOT = Path("datasets/models")


def checkpoint_for(variant: str, cfg=None, root: Path = MODELS_ROOT, seed: int = 0) -> Path:
    """``best.pt`` of a variant trained with ``seed`` (folder ``pipeline.runs.run_name``); a
    name ``cfg`` does not define is refused with the valid ones, a missing checkpoint names
    the stage that trains it."""
    from pipeline.runs import run_name

    if cfg is not None:
        variants = sorted(cfg.section("variants"))
        if variant not in variants:
            import difflib

            near = difflib.get_close_matches(variant, variants, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise UserError(f"unknown variant {variant!r}{hint}; valid: {variants}")
    name = run_name(variant, seed)
    best = Path(root) / name / "checkpoints" / "best.pt"
    if best.exists():
        return best
    raise UserError(
        f"{best} not found: run `dvc repro train@{name}` (or `python -m pipeline train "
        f"--variant {variant} --seed {seed}`)"
    )


class PolicyAgent:
    """A checkpoint's policy with the caches of the split it is evaluated on (opened once, on
    the first episode, and checked against the checkpoint)."""

    def __init__(self, policy, cfg, checkpoint: Path):
        self.policy = policy
        self.cfg = cfg
        self.checkpoint = checkpoint
        self.name = policy.variant_name
        self._data = None

    @classmethod
    def load(
        cls, cfg, variant: str | None = None, checkpoint: Path | None = None, seed: int = 0
    ) -> PolicyAgent:
        from train.policy import load_policy

        path = Path(checkpoint) if checkpoint else checkpoint_for(variant, cfg, seed=seed)
        return cls(load_policy(path), cfg, path)

    def data(self, scenes, split: str):
        """The ``train.policy.Split`` of ``split`` (``scenes``) this agent runs on."""
        from train.policy import policy_split

        if self._data is None:
            self._data = policy_split(self.policy, self.cfg, split, scenes, name=self.checkpoint)
        return self._data

    def play(
        self, scene, episode, split: str, scenes, seed: int, target: str | None = None
    ) -> tuple[dict, list[float]]:
        """One episode, the agent told ``target`` (default: the true one); returns its record
        (judged on the true target) and the wall time of each of its steps."""
        from train.policy import run_episodes

        data = self.data(scenes, split)
        batch = run_episodes(self.policy, data, [episode], seed, told=[target] if target else None)
        r = batch.results()[0]
        record = episode_record(
            scene, episode, target or episode.target, [ACTIONS[a] for a in r.actions],
            r.final_state, r.success,
        )  # fmt: skip
        return record, list(batch.step_seconds[: r.length])
