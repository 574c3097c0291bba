"""Agents evaluated under SAVN's protocol: reference agents, and a trained policy's adapter.

An agent sees the state index (to look up features or tables), the target class and the step,
and returns an action index. Reference agents check the protocol and the metric code: the
shortest-path oracle must score SPL 1.0 and success 1.0.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from pipeline.constants import NUM_ACTIONS
from pipeline.sim.graph import shortest_path_action


class Agent(Protocol):
    name: str

    def reset(self, scene, target: str, episode_seed: int) -> None: ...

    def act(self, state: int) -> int: ...


class RandomAgent:
    """Uniform over the six actions (Done included), seeded per episode."""

    name = "random"

    def reset(self, scene, target: str, episode_seed: int) -> None:
        self.rng = np.random.default_rng(episode_seed)

    def act(self, state: int) -> int:
        return int(self.rng.integers(NUM_ACTIONS))


class OracleAgent:
    """Walks a shortest path to the nearest state where the target is visible, then Done."""

    name = "oracle"

    def reset(self, scene, target: str, episode_seed: int) -> None:
        self.lengths = scene.optimal[target]
        self.next_state = scene.graph.next_state

    def act(self, state: int) -> int:
        return shortest_path_action(self.next_state, self.lengths, state)


AGENTS = {"random": RandomAgent, "oracle": OracleAgent}
