"""The searching expert (train.search): its distance tables and labels against plain BFS."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
import torch

from pipeline.constants import (
    DONE,
    LOOK_DOWN,
    LOOK_UP,
    MOVE_AHEAD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    TARGET_CLASSES,
)
from pipeline.sim.graph import optimal_lengths
from train.env import GraphTables, NavEnv
from train.search import FAR, SearchExpert, SearchTables, state_distances

C = len(TARGET_CLASSES)
SINK = TARGET_CLASSES.index("Sink")


def bfs(next_state: np.ndarray, source: int) -> dict[int, int]:
    dist, queue = {source: 0}, deque([source])
    while queue:
        s = queue.popleft()
        for t in next_state[s]:
            if int(t) not in dist:
                dist[int(t)] = dist[s] + 1
                queue.append(int(t))
    return dist


def random_scene(rng, views: int) -> np.ndarray:
    """A random (2 * views, 6) next-state table with SAVN's layout: state s is view s // 2 at
    horizon s % 2; LookDown / LookUp switch the horizon, rotations and MoveAhead go to random
    views at the same horizon (or fail), Done stays."""
    s = 2 * views
    nxt = np.tile(np.arange(s)[:, None], (1, 6))
    h = np.arange(s) % 2
    nxt[h == 0, LOOK_DOWN] = np.arange(s)[h == 0] + 1
    nxt[h == 1, LOOK_UP] = np.arange(s)[h == 1] - 1
    for a in (MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT):
        to = 2 * rng.integers(0, views, s) + h
        fails = rng.random(s) < 0.3
        nxt[:, a] = np.where(fails, np.arange(s), to)
    return nxt


def test_state_distances_are_breadth_first_lengths():
    rng = np.random.default_rng(0)
    nxt = random_scene(rng, 15)
    d = state_distances(nxt)
    assert d.dtype == np.int16 and d.shape == (30, 30)
    for s in range(30):
        ref = bfs(nxt, s)
        for t in range(30):
            assert d[s, t] == ref.get(t, FAR), (s, t)
    # A state nothing leads back to is unreachable from the others.
    dead = np.array([[1, 0, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1]])
    assert state_distances(dead).tolist() == [[0, 1], [FAR, 0]]


def reference_labels(nxt, visible, frame, history, target_opt):
    """Plain-Python labels of the searching expert after the states ``history`` (the last is
    the current one)."""
    s = history[-1]
    if visible[s]:
        return [a == DONE for a in range(6)]
    seen = any(frame[h] for h in history)
    visited = {h // 2 for h in history}

    def nearest_unvisited(x):
        d = bfs(nxt, x)
        return min((n for t, n in d.items() if t // 2 not in visited), default=None)

    here = nearest_unvisited(s)
    pursue = [False] * 6
    if target_opt[s] >= 0:
        after = [target_opt[nxt[s, a]] if a != DONE else -1 for a in range(6)]
        ok = [x for x in after if x >= 0]
        if ok:
            best = min(ok)
            pursue = [x >= 0 and x == best and x < target_opt[s] for x in after]
    if seen or here is None:
        return pursue
    after = [nearest_unvisited(nxt[s, a]) if a != DONE else None for a in range(6)]
    ok = [x for x in after if x is not None]
    best = min(ok) if ok else None
    explore = [x is not None and x == best and x < here for x in after]
    return explore if any(explore) else pursue


def test_search_labels_match_a_plain_implementation_over_random_walks():
    rng = np.random.default_rng(1)
    scenes = [random_scene(rng, v) for v in (12, 7)]  # two sizes: the view table is padded
    vis, frames, opts = [], [], []
    for nxt in scenes:
        v = np.zeros((len(nxt), C), bool)
        v[rng.choice(len(nxt), 2, replace=False), SINK] = True
        f = v.copy()
        f[rng.choice(len(nxt), 4, replace=False), SINK] = True  # in frame: a superset
        vis.append(v)
        frames.append(f)
        opts.append(np.stack([optimal_lengths(nxt, v[:, j]) for j in range(C)], 1))
    present = np.zeros(C, bool)
    present[SINK] = True
    tables = GraphTables.from_arrays(
        scenes, vis, opts, [np.arange(len(n)) % 2 * 30 for n in scenes], [present] * 2,
        ["a", "b"], ["bathroom"] * 2,
    )  # fmt: skip
    search = SearchTables.from_arrays(scenes, frames)
    assert search.view_distance.shape == (24 + 14, 12)
    env = NavEnv(tables)
    env.use_search(SearchExpert(search))
    starts = [0, 2, 5, 24, 27, 33]
    scene = [0, 0, 0, 1, 1, 1]
    env.reset(scene, [SINK] * 6, starts, 12)
    histories = [[s] for s in starts]
    gen = torch.Generator().manual_seed(0)
    checked = explored = 0
    while not bool(env.done.all()):
        labels = env.expert()
        for n in range(6):
            if env.done[n]:
                continue
            k, off = scene[n], int(tables.offset[scene[n]])
            local = [h - off for h in histories[n]]
            ref = reference_labels(scenes[k], vis[k][:, SINK], frames[k][:, SINK], local,
                                   opts[k][:, SINK])  # fmt: skip
            assert labels[n].tolist() == ref, (n, local)
            checked += 1
            seen = any(frames[k][h, SINK] for h in local)
            explored += not seen and not vis[k][local[-1], SINK]
        active = (~env.done).tolist()
        env.step(torch.randint(0, 5, (6,), generator=gen))  # never Done: walks to the cap
        for n in range(6):
            if active[n]:
                histories[n].append(int(env.state[n]))
    assert checked > 40 and explored > 20


def corridor() -> tuple[GraphTables, SearchTables]:
    """Hand-made, 3 views x 2 horizons. At view 0 (states 0, 1) RotateLeft turns to view 1
    (states 2, 3), which faces a wall; MoveAhead from view 0 goes to view 2 (states 4, 5),
    where the Sink is in reach. From view 0 the Sink is in frame, far off, at horizon 1
    (state 1) only."""
    nxt = np.array(
        [[4, 2, 0, 0, 1, 0], [5, 3, 1, 0, 1, 1],
         [2, 2, 0, 2, 3, 2], [3, 3, 1, 2, 3, 3],
         [4, 4, 4, 4, 5, 4], [5, 5, 5, 4, 5, 5]]
    )  # fmt: skip
    vis = np.zeros((6, C), bool)
    vis[[4, 5], SINK] = True
    frame = vis.copy()
    frame[1, SINK] = True
    opt = np.full((6, C), -1)
    opt[:, SINK] = optimal_lengths(nxt, vis[:, SINK])
    present = np.zeros(C, bool)
    present[SINK] = True
    tables = GraphTables.from_arrays([nxt], [vis], [opt], [np.arange(6) % 2 * 30], [present],
                                     ["c"], ["bathroom"])  # fmt: skip
    return tables, SearchTables.from_arrays([nxt], [frame])


def test_search_looks_around_until_the_target_is_in_frame_then_goes_to_it():
    tables, search = corridor()
    env = NavEnv(tables)
    env.reset([0], [SINK], [0], 30)
    # The shortest-path expert walks straight to the Sink.
    assert env.expert()[0].tolist() == [True] + [False] * 5
    env.use_search(SearchExpert(search))
    env.reset([0], [SINK], [0], 30)
    # Not yet seen: either move reaches a view not stood at (MoveAhead to view 2, RotateLeft
    # to view 1); a look stays at view 0.
    assert env.expert()[0].tolist() == [True, True, False, False, False, False]
    env.step(torch.tensor([ROTATE_LEFT]))  # to view 1, nothing in frame
    # View 1's only way on is back to view 0, which was stood at: the way to view 2 is
    # RotateRight (state 0), then MoveAhead.
    assert env.expert()[0].tolist() == [False, False, True, False, False, False]
    env.step(torch.tensor([ROTATE_RIGHT]))
    env.step(torch.tensor([LOOK_DOWN]))  # state 1: the Sink in frame
    assert bool(env.searcher.seen[0])
    # Seen: the shortest path (MoveAhead), even where another view is still unvisited.
    assert env.expert()[0].tolist() == [True] + [False] * 5
    env.step(torch.tensor([MOVE_AHEAD]))
    assert env.expert()[0].tolist() == [False] * 5 + [True]
    # A new episode forgets what the last one saw and where it stood.
    env.reset([0], [SINK], [1], 30)
    assert bool(env.searcher.seen[0]) and env.searcher.visited[0].tolist() == [True, False, False]
    env.reset([0], [SINK], [0], 30)
    assert not bool(env.searcher.seen[0])
    env.use_search(None)
    env.reset([0], [SINK], [0], 30)
    assert env.expert()[0].tolist() == [True] + [False] * 5


def test_search_expert_is_a_train_setting():
    from pipeline.config import ConfigError
    from train.config import TrainConfig

    assert TrainConfig().expert == "shortest"
    with pytest.raises(ConfigError, match="train.expert must be one of"):
        TrainConfig(expert="oracle")
