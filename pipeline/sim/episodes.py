"""SAVN's evaluation protocol: a seeded list of episodes, with the L >= 5 subset marked."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from pipeline.constants import HORIZONS, ROOM_TYPES
from pipeline.protocol import is_hard


@dataclass(frozen=True)
class Episode:
    episode_id: str
    scene_id: str
    room_type: str
    target: str
    start_key: str
    start_state: int
    optimal_length: int
    """SAVN's count: actions on the shortest path including the final Done."""
    hard: bool
    """Optimal length >= 5 (the paper's "L >= 5" column)."""

    def to_dict(self) -> dict:
        return asdict(self)


def sample_episodes(scenes: list, per_room_type: int, seed: int) -> list[Episode]:
    """Per room type, ``per_room_type`` episodes: a scene of that type at random, a target
    class present in it at random, then a start at horizon 0 (any of the 8 rotations) from which
    that target is reachable. Deterministic in ``seed`` and the scene list."""
    by_type: dict[str, list] = {}
    for s in sorted(scenes, key=lambda s: s.id):
        by_type.setdefault(s.room_type, []).append(s)
    episodes = []
    for t_index, room_type in enumerate(ROOM_TYPES):
        pool = by_type.get(room_type, [])
        if not pool:
            continue
        rng = np.random.default_rng([seed, t_index])
        for k in range(per_room_type):
            scene = pool[int(rng.integers(len(pool)))]
            present = [t for t in scene.targets if scene.instances_of(t)]
            target = present[int(rng.integers(len(present)))]
            lengths = scene.optimal[target]
            starts = np.nonzero((scene.graph.horizon == HORIZONS[0]) & (lengths > 0))[0]
            s = int(starts[int(rng.integers(len(starts)))])
            L = int(lengths[s])
            episodes.append(
                Episode(
                    f"{room_type}-{k:04d}",
                    scene.id,
                    room_type,
                    target,
                    scene.graph.key(s),
                    s,
                    L,
                    is_hard(L),
                )
            )
    return episodes
