"""Runs agents on the seeded episode list, in the state graph, and logs every episode."""

from __future__ import annotations

import time
from dataclasses import dataclass

from pipeline.constants import ACTIONS, DONE
from pipeline.protocol import max_steps

__all__ = ["EpisodeResult", "episode_record", "max_steps", "run_episode"]


@dataclass
class EpisodeResult:
    record: dict
    seconds: list[float]
    """Wall time of each of the agent's decisions."""


def run_episode(
    agent, scene, episode, episode_seed: int, target: str | None = None
) -> EpisodeResult:
    """One episode. ``target`` is what the agent is told (the recognised target when speech is
    used); success is judged on the episode's true target, at Done."""
    told = target or episode.target
    agent.reset(scene, told, episode_seed)
    state = episode.start_state
    visible = scene.target_visible(episode.target)
    actions, seconds = [], []
    success = False
    for _ in range(max_steps(scene.room_type)):
        t0 = time.perf_counter()
        a = int(agent.act(state))
        seconds.append(time.perf_counter() - t0)
        actions.append(ACTIONS[a])
        if a == DONE:
            success = bool(visible[state])
            break
        state = scene.graph.step(state, a)
    record = episode_record(scene, episode, told, actions, state, success)
    return EpisodeResult(record, seconds)


def episode_record(
    scene, episode, told: str, actions: list[str], final_state: int, success: bool
) -> dict:
    """The per-episode log line (``episodes.jsonl``); lengths count Done, as SAVN does."""
    return {
        "episode_id": episode.episode_id,
        "scene": scene.id,
        "room_type": scene.room_type,
        "target": episode.target,
        "told_target": told,
        "start_key": episode.start_key,
        "actions": actions,
        "final_key": scene.graph.key(final_state),
        "success": success,
        "episode_length": len(actions),
        "optimal_length": episode.optimal_length,
        "hard": episode.hard,
    }
