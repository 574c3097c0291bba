"""An expert that searches: the warm start's labels from what the agent could know.

The shortest-path expert (``NavEnv.expert``) walks to the target from the first step, because
it knows where the target is. A policy that imitates it learns where the targets of its
training rooms are, which is of no use in a room it has never seen. This expert acts on what
the episode has shown so far:

- the target in reach (SAVN's visibility): Done;
- the target seen in frame at some state of this episode, at any distance: the shortest path
  to a view of it;
- otherwise: the shortest path to the nearest *view* (position and heading; the camera's
  horizon aside) the episode has not stood at yet, so it turns on the spot to look around
  before it walks, and walks to where it has not been.

Not in the paper (a warm start, ``train.expert: search``). The tables are built once per split:
``in_frame`` (G, C) from a render of every state without the visibility's distance limit, and
``view_distance`` (G, V) int16, the number of actions from each state to each view of its scene
(V the largest scene's view count), about 2 x G x V bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from pipeline.constants import DONE, TARGET_CLASSES
from pipeline.sim.graph import NUM_HOR
from pipeline.sim.scene import compute_visibility

FAR = torch.iinfo(torch.int16).max
"""Distance of a view that cannot be reached (and of the padding past a scene's last view)."""


def state_distances(next_state: np.ndarray) -> np.ndarray:
    """(S, S) int16 actions from each state to each state (``FAR`` where unreachable), by a
    breadth-first search from every state at once: each level is one sparse product."""
    s = len(next_state)
    src = np.repeat(np.arange(s), next_state.shape[1])
    dst = next_state.reshape(-1).astype(np.int64)
    keep = src != dst
    # adj[t, u] = 1 when some action takes u to t: frontier (t, sources) = adj @ frontier (u, .)
    with torch.sparse.check_sparse_tensor_invariants():  # the indices are checked once, here
        adj = torch.sparse_coo_tensor(
            torch.from_numpy(np.stack([dst[keep], src[keep]])), torch.ones(int(keep.sum())), (s, s)
        ).coalesce()
    dist = torch.full((s, s), FAR, dtype=torch.int16)  # dist[t, source]
    frontier = torch.eye(s)
    reached = frontier.bool()
    dist[reached] = 0
    level = 0
    while bool(frontier.any()):
        level += 1
        nxt = (torch.sparse.mm(adj, frontier) > 0) & ~reached
        dist[nxt] = level
        reached |= nxt
        frontier = nxt.float()
    return dist.T.contiguous().numpy()  # [source, t]


def in_frame(scene, render_cfg, visibility_cfg) -> np.ndarray:
    """(S, C) bool: an instance of target class c is in frame from state s (the visibility's
    pixel count, at any distance)."""
    far = replace(visibility_cfg, max_distance=float(np.finfo(np.float32).max))
    vis = compute_visibility(scene.renderer(render_cfg), scene.graph, len(scene.instances), far)
    out = np.zeros((scene.graph.num_states, len(TARGET_CLASSES)), bool)
    for j, cls in enumerate(TARGET_CLASSES):
        cols = [i.id for i in scene.instances if i.cls == cls]
        if cols:
            out[:, j] = vis[:, cols].any(1)
    return out


@dataclass
class SearchTables:
    """The search expert's tables over a split's global state space (``GraphTables``)."""

    in_frame: torch.Tensor  # (G, C) bool
    view_distance: torch.Tensor  # (G, V) int16: actions from a state to each view of its scene

    @staticmethod
    def from_arrays(next_states: list[np.ndarray], frames: list[np.ndarray]) -> SearchTables:
        """Per scene its local next-state table (S, 6) and ``in_frame`` (S, C)."""
        views = max(len(n) // NUM_HOR for n in next_states)
        dist = []
        for n in next_states:
            d = state_distances(n)  # (S, S)
            # A view is its states at every horizon: state s is view s // NUM_HOR.
            v = d.reshape(len(n), -1, NUM_HOR).min(-1)
            pad = np.full((len(n), views), FAR, np.int16)
            pad[:, : v.shape[1]] = v
            dist.append(pad)
        return SearchTables(
            torch.from_numpy(np.concatenate(frames).astype(bool)),
            torch.from_numpy(np.concatenate(dist)),
        )

    @staticmethod
    def from_scenes(scenes: list, render_cfg, visibility_cfg) -> SearchTables:
        return SearchTables.from_arrays(
            [sc.graph.next_state for sc in scenes],
            [in_frame(sc, render_cfg, visibility_cfg) for sc in scenes],
        )

    @property
    def views(self) -> int:
        return int(self.view_distance.shape[1])

    def to(self, device) -> SearchTables:
        return SearchTables(self.in_frame.to(device), self.view_distance.to(device))


class SearchExpert:
    """The episodes' memory (views stood at, target seen) and the labels it gives.

    ``NavEnv`` calls :meth:`reset` and :meth:`visit` as its episodes start and step, and
    :meth:`labels` in place of the shortest-path expert's."""

    def __init__(self, tables: SearchTables):
        self.tables = tables

    def reset(self, state: torch.Tensor, target: torch.Tensor, scene_start: torch.Tensor) -> None:
        """Start N episodes' memory: global start states, target class indices and the first
        global state of each episode's scene."""
        n = len(state)
        self.target = target
        self.start_of = scene_start  # (N,) first global state of each episode's scene
        self.visited = torch.zeros(n, self.tables.views, dtype=torch.bool, device=state.device)
        self.seen = torch.zeros(n, dtype=torch.bool, device=state.device)
        self.visit(state, torch.ones(n, dtype=torch.bool, device=state.device))

    def visit(self, state: torch.Tensor, active: torch.Tensor) -> None:
        """Mark each active episode's view as stood at, and its target as seen if in frame."""
        rows = active.nonzero().squeeze(1)
        view = (state[rows] - self.start_of[rows]) // NUM_HOR
        self.visited[rows, view] = True
        self.seen[rows] |= self.tables.in_frame[state[rows], self.target[rows]]

    def explore(self, state: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """(N, actions) bool: the moves on a shortest path to the nearest view not yet stood
        at (all False where every reachable view has been)."""
        d = self.tables.view_distance
        here = torch.where(self.visited, FAR, d[state]).min(-1).values  # (N,)
        after = torch.where(self.visited[:, None], FAR, d[next_state]).min(-1).values  # (N, moves)
        after[:, DONE] = FAR
        best = after.min(1, keepdim=True).values
        return (after == best) & (after < here[:, None]) & (here < FAR)[:, None]

    def labels(self, state: torch.Tensor, next_state: torch.Tensor, pursue: torch.Tensor):
        """(N, actions) bool: ``pursue`` (the shortest-path expert's labels) once the target
        has been in frame or where nothing is left to explore, else the exploring moves."""
        explore = self.explore(state, next_state)
        go = self.seen | ~explore.any(1)
        return torch.where(go[:, None], pursue, explore)
