"""Exploration policies: which states an episode visits, as a list of (state, action) steps.

A policy is a function ``(graph, start, rng, cfg) -> actions`` registered by name in
``POLICIES``. The states follow from the graph: frame ``t`` is recorded at state ``s_t`` and
``actions[t]`` is the action taken from it; the last frame's action is Done, which ends the
episode (SAVN: Done always ends it).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from pipeline.constants import DONE, HORIZONS
from pipeline.sim.graph import StateGraph

Policy = Callable[[StateGraph, int, np.random.Generator, object], list[int]]
POLICIES: dict[str, Policy] = {}


def policy(name: str):
    def wrap(fn: Policy) -> Policy:
        POLICIES[name] = fn
        return fn

    return wrap


def moving_actions(graph: StateGraph, s: int) -> list[int]:
    """Actions that change the state (legal moves: the next state is a neighbour)."""
    return [a for a in range(DONE) if graph.next_state[s, a] != s]


def _path_to_nearest(graph: StateGraph, start: int, unvisited: np.ndarray) -> list[int] | None:
    """Actions of one shortest path from ``start`` to the nearest unvisited state (BFS)."""
    parent = {start: (-1, -1)}
    queue = deque([start])
    while queue:
        s = queue.popleft()
        for a in range(DONE):
            t = int(graph.next_state[s, a])
            if t in parent:
                continue
            parent[t] = (s, a)
            if unvisited[t]:
                actions = []
                while t != start:
                    t, a = parent[t]
                    actions.append(a)
                return actions[::-1]
            queue.append(t)
    return None


@policy("coverage")
def coverage(graph: StateGraph, start: int, rng: np.random.Generator, cfg) -> list[int]:
    """Walk the shortest path to the nearest unvisited state until every reachable state is seen.

    BFS expands actions in SAVN order, so ties break the same way every run.
    """
    unvisited = np.ones(graph.num_states, bool)
    unvisited[start] = False
    s, actions = start, []
    while unvisited.any():
        path = _path_to_nearest(graph, s, unvisited)
        if path is None:  # the rest cannot be reached from here
            break
        for a in path:
            actions.append(a)
            s = int(graph.next_state[s, a])
            unvisited[s] = False
    return actions + [DONE]


@policy("random")
def random_walk(graph: StateGraph, start: int, rng: np.random.Generator, cfg) -> list[int]:
    """``cfg.random_steps`` frames of uniformly random legal actions."""
    s, actions = start, []
    for _ in range(cfg.random_steps - 1):
        legal = moving_actions(graph, s)
        if not legal:
            break
        a = legal[int(rng.integers(len(legal)))]
        actions.append(a)
        s = int(graph.next_state[s, a])
    return actions + [DONE]


def start_state(graph: StateGraph, rng: np.random.Generator) -> int:
    """A random state at horizon 0 (SAVN's episodes start level)."""
    level = np.nonzero(graph.horizon == HORIZONS[0])[0]
    return int(level[rng.integers(len(level))])


def states_of(graph: StateGraph, start: int, actions: list[int]) -> list[int]:
    """The state of each frame: ``start`` then the state after each action but the last."""
    states = [start]
    for a in actions[:-1]:
        states.append(int(graph.next_state[states[-1], a]))
    return states
