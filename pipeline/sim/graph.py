"""SAVN's state graph: 0.25 m grid x 8 rotations x 2 horizons, and breadth-first path lengths."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from pipeline.constants import (
    ACTIONS,
    DONE,
    GRID_SIZE,
    HORIZONS,
    LOOK_DOWN,
    LOOK_UP,
    MOVE_AHEAD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    ROTATIONS,
    state_key,
)

NUM_ROT, NUM_HOR = len(ROTATIONS), len(HORIZONS)
# Grid step of MoveAhead per rotation index, AI2-THOR's convention (0 faces +z, 90 faces +x).
STEP = np.array([[0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [-1, 1]])
UNREACHABLE = -1


class UnknownStateError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


@dataclass
class StateGraph:
    """States and transitions of one scene.

    State ``s`` is position ``s // 16``, rotation index ``(s // 2) % 8`` and horizon index
    ``s % 2``. ``next_state[s, a]`` is the state after action ``a``; an action that fails (a
    MoveAhead into furniture or a wall, a look beyond 0 or 30 degrees) and Done leave it at ``s``.
    """

    positions: np.ndarray
    """(P, 2) float x, z of each reachable grid point."""
    next_state: np.ndarray
    """(S, 6) int32."""

    @property
    def num_states(self) -> int:
        return len(self.next_state)

    @property
    def x(self) -> np.ndarray:
        return self.positions[np.arange(self.num_states) // (NUM_ROT * NUM_HOR), 0]

    @property
    def z(self) -> np.ndarray:
        return self.positions[np.arange(self.num_states) // (NUM_ROT * NUM_HOR), 1]

    @property
    def rotation(self) -> np.ndarray:
        return np.asarray(ROTATIONS)[(np.arange(self.num_states) // NUM_HOR) % NUM_ROT]

    @property
    def horizon(self) -> np.ndarray:
        return np.asarray(HORIZONS)[np.arange(self.num_states) % NUM_HOR]

    def pose(self, s: int) -> tuple[float, float, int, int]:
        p, r, h = s // (NUM_ROT * NUM_HOR), (s // NUM_HOR) % NUM_ROT, s % NUM_HOR
        return float(self.positions[p, 0]), float(self.positions[p, 1]), ROTATIONS[r], HORIZONS[h]

    def key(self, s: int) -> str:
        return state_key(*self.pose(s))

    def keys(self) -> list[str]:
        return [self.key(s) for s in range(self.num_states)]

    def index(self, key: str) -> int:
        if not hasattr(self, "_index"):
            self._index = {k: i for i, k in enumerate(self.keys())}
        try:
            return self._index[key]
        except KeyError:
            sample = ", ".join(list(self._index)[:3])
            raise UnknownStateError(
                f"unknown state key {key!r}: keys look like 'x|z|rotation|horizon' with x, z on the "
                f"0.25 m grid of reachable positions, rotation in {list(ROTATIONS)}, horizon in "
                f"{list(HORIZONS)} (for example {sample})"
            ) from None

    def step(self, s: int, action: int | str) -> int:
        if isinstance(action, str):
            if action not in ACTIONS:
                raise ValueError(f"unknown action {action!r}; valid: {list(ACTIONS)}")
            action = ACTIONS.index(action)
        if not 0 <= action < len(ACTIONS):
            raise ValueError(
                f"action index {action} out of range; valid: 0..{len(ACTIONS) - 1} ({list(ACTIONS)})"
            )
        return int(self.next_state[s, action])

    def edges(self) -> list[tuple[int, int, int]]:
        """(source, target, action) for every transition that changes the state."""
        out = []
        for a in range(DONE):
            t = self.next_state[:, a]
            src = np.nonzero(t != np.arange(self.num_states))[0]
            out += [(int(s), int(t[s]), a) for s in src]
        return out


def clearance(points: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 2) to the nearest axis-aligned rectangle (M, 4: x0 z0 x1 z1)."""
    if len(rects) == 0:
        return np.full(len(points), np.inf)
    dx = np.maximum(
        np.maximum(rects[None, :, 0] - points[:, None, 0], points[:, None, 0] - rects[None, :, 2]),
        0,
    )
    dz = np.maximum(
        np.maximum(rects[None, :, 1] - points[:, None, 1], points[:, None, 1] - rects[None, :, 3]),
        0,
    )
    return np.sqrt(dx * dx + dz * dz).min(1)


def build_graph(
    cells: np.ndarray,
    origin: np.ndarray,
    obstacles: list[tuple[float, float, float, float]],
    radius: float,
) -> StateGraph:
    """States at grid points whose footprint (a disc of ``radius``) is clear, in the largest
    connected region; MoveAhead is legal when the footprint stays clear along the whole step."""
    g = GRID_SIZE
    nx, nz = cells.shape
    outside = [
        (origin[0] + i * g, origin[1] + j * g, origin[0] + (i + 1) * g, origin[1] + (j + 1) * g)
        for i, j in zip(*np.nonzero(~cells), strict=True)
    ]
    rects = np.array(outside + list(obstacles), dtype=np.float64).reshape(-1, 4)
    ii, jj = np.meshgrid(np.arange(nx + 1), np.arange(nz + 1), indexing="ij")
    grid_pts = np.stack([origin[0] + ii * g, origin[1] + jj * g], -1).reshape(-1, 2)
    free = (clearance(grid_pts, rects) >= radius - 1e-9).reshape(nx + 1, nz + 1)

    def legal(i: int, j: int, r: int) -> bool:
        di, dj = STEP[r]
        ti, tj = i + di, j + dj
        if not (0 <= ti <= nx and 0 <= tj <= nz and free[ti, tj]):
            return False
        a = np.array([origin[0] + i * g, origin[1] + j * g])
        b = np.array([origin[0] + ti * g, origin[1] + tj * g])
        mid = a[None] + (b - a)[None] * np.array([[0.25], [0.5], [0.75]])
        return bool((clearance(mid, rects) >= radius - 1e-9).all())

    moves: dict[tuple[int, int], list[tuple[int, int] | None]] = {}
    for i, j in zip(*np.nonzero(free), strict=True):
        moves[(int(i), int(j))] = [
            (int(i + STEP[r][0]), int(j + STEP[r][1])) if legal(i, j, r) else None
            for r in range(NUM_ROT)
        ]
    # Largest connected region (moves are symmetric, so components are well defined).
    seen: set[tuple[int, int]] = set()
    best: list[tuple[int, int]] = []
    for start in sorted(moves):
        if start in seen:
            continue
        comp, queue = [], deque([start])
        seen.add(start)
        while queue:
            p = queue.popleft()
            comp.append(p)
            for q in moves[p]:
                if q is not None and q not in seen:
                    seen.add(q)
                    queue.append(q)
        if len(comp) > len(best):
            best = comp
    # Order positions by (x, z) so state indices are stable.
    best.sort()
    pos_index = {p: k for k, p in enumerate(best)}
    positions = np.array([[origin[0] + i * g, origin[1] + j * g] for i, j in best]).reshape(-1, 2)
    n = len(best) * NUM_ROT * NUM_HOR
    nxt = np.repeat(np.arange(n, dtype=np.int32)[:, None], len(ACTIONS), 1)
    for p, k in pos_index.items():
        for r in range(NUM_ROT):
            for h in range(NUM_HOR):
                s = (k * NUM_ROT + r) * NUM_HOR + h
                q = moves[p][r]
                if q is not None:
                    nxt[s, MOVE_AHEAD] = (pos_index[q] * NUM_ROT + r) * NUM_HOR + h
                nxt[s, ROTATE_LEFT] = (k * NUM_ROT + (r - 1) % NUM_ROT) * NUM_HOR + h
                nxt[s, ROTATE_RIGHT] = (k * NUM_ROT + (r + 1) % NUM_ROT) * NUM_HOR + h
                nxt[s, LOOK_UP] = (k * NUM_ROT + r) * NUM_HOR + max(h - 1, 0)
                nxt[s, LOOK_DOWN] = (k * NUM_ROT + r) * NUM_HOR + min(h + 1, NUM_HOR - 1)
    return StateGraph(positions=positions, next_state=nxt)


def optimal_lengths(next_state: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Optimal episode length from every state, counted as SAVN counts it: the number of nodes on
    the shortest path to the nearest goal state, i.e. moves + 1 for the final Done. Multi-source
    breadth-first search on the reversed graph; ``UNREACHABLE`` (-1) where no goal is reachable."""
    n = len(next_state)
    dist = np.full(n, UNREACHABLE, dtype=np.int32)
    preds: list[list[int]] = [[] for _ in range(n)]
    for a in range(DONE):
        for s, t in enumerate(next_state[:, a]):
            if t != s:
                preds[t].append(s)
    queue = deque(int(s) for s in np.nonzero(goal)[0])
    dist[list(queue)] = 1
    while queue:
        t = queue.popleft()
        for s in preds[t]:
            if dist[s] == UNREACHABLE:
                dist[s] = dist[t] + 1
                queue.append(s)
    return dist


def shortest_path_action(next_state: np.ndarray, lengths: np.ndarray, state: int) -> int:
    """The action of one shortest path from ``state`` towards the nearest goal of ``lengths``
    (``optimal_lengths``): Done at a goal, else the first move (in action order) that lowers
    the length by one. The one walker of the project: the oracle agent and the top-down path
    follow it; training's expert (``train.env.NavEnv.expert``) labels every such move."""
    here = lengths[state]
    if here == UNREACHABLE:
        raise ValueError(f"no goal is reachable from state {state}")
    if here == 1:
        return DONE
    for a in range(DONE):
        if lengths[next_state[state, a]] == here - 1:
            return a
    raise RuntimeError(
        f"no shortest-path step from state {state}: the length table is inconsistent"
    )


def shortest_path(next_state: np.ndarray, lengths: np.ndarray, start: int) -> list[int]:
    """States along the shortest path ``shortest_path_action`` walks from ``start`` to a goal."""
    path = [int(start)]
    while lengths[path[-1]] > 1:
        path.append(int(next_state[path[-1], shortest_path_action(next_state, lengths, path[-1])]))
    return path
