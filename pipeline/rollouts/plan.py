"""Episode plans: every episode of a run, planned from the stored scene graphs (cheap, in the
writing process) in the order it is written."""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import ConfigError, PipelineConfig
from pipeline.rollouts.config import RolloutsConfig
from pipeline.rollouts.policies import POLICIES, start_state, states_of
from pipeline.sim.scene import scene_ids
from pipeline.sim.store import load_scene


@dataclass(frozen=True)
class EpisodePlan:
    split: str
    scene_id: str
    room_type: str
    scene_dir: str
    number: int
    """Episode number within the scene."""
    actions: tuple[int, ...]
    states: tuple[int, ...]
    start_key: str
    appearance: int = 0
    """Appearance sample it is rendered under (``pipeline.sim.appearance``; 0: as generated)."""


def scene_rng(seed: int, scene_id: str) -> np.random.Generator:
    # crc32, not hash(): Python salts str hashes per process.
    return np.random.default_rng([seed, zlib.crc32(scene_id.encode())])


def selected_scenes(cfg: PipelineConfig, rcfg: RolloutsConfig):
    infos = [s for s in scene_ids(cfg.scenes) if s.split in rcfg.splits]
    if rcfg.scenes:
        known = {s.id for s in infos}
        bad = [s for s in rcfg.scenes if s not in known]
        if bad:
            raise ConfigError(
                f"rollouts.scenes: {bad} are not scenes of profile {cfg.profile!r} in splits "
                f"{list(rcfg.splits)}; valid: {sorted(known)}"
            )
        infos = [s for s in infos if s.id in rcfg.scenes]
    return infos


def plan_episodes(cfg: PipelineConfig, rcfg: RolloutsConfig, store: Path) -> list[EpisodePlan]:
    """Every episode of the run, in the order it is written (split, scene, episode)."""
    fn = POLICIES[rcfg.policy]
    plans = []
    infos = selected_scenes(cfg, rcfg)
    for split in rcfg.splits:
        for info in (i for i in infos if i.split == split):
            scene_dir = Path(store) / info.id
            scene = load_scene(scene_dir, cfg)
            if len(scene.instances) > rcfg.max_objects:
                raise ConfigError(
                    f"{info.id} has {len(scene.instances)} instances, more than "
                    f"rollouts.max_objects={rcfg.max_objects}: raise it"
                )
            rng = scene_rng(rcfg.seed, info.id)
            walks = []
            for _ in range(rcfg.episodes_per_scene):
                start = start_state(scene.graph, rng)
                actions = fn(scene.graph, start, rng, rcfg)
                walks.append((start, actions, states_of(scene.graph, start, actions)))
            # A training scene's appearance samples replay the same walks: the same states
            # under other materials and lighting.
            samples = rcfg.appearances if split == "train" else 1
            for appearance in range(samples):
                for number, (start, actions, states) in enumerate(walks):
                    plans.append(
                        EpisodePlan(
                            split, info.id, info.room_type, str(scene_dir), number,
                            tuple(actions), tuple(states), scene.graph.key(start), appearance,
                        )
                    )  # fmt: skip
    return plans
