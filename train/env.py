"""Navigation on the state graph as tensors: many episodes stepped at once (CPU or GPU).

SAVN's rules (``shared/notes/savn-reference.md``): reward +5 when Done is taken with an
instance of the target class visible, -0.01 for every other step (a failed Done included);
Done always ends the episode; an episode also ends at its step cap (30 in training, 100 in
evaluation, 200 in living rooms). A failed move leaves the state unchanged (the graph's
next-state table already maps it to itself). ``failed_done_reward`` may make a Done out of
view cost more than a step in training (not in the paper; ``TrainConfig.failed_done_reward``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.constants import DONE, HORIZONS, NUM_ACTIONS, TARGET_CLASSES
from pipeline.protocol import spl_terms

SUCCESS_REWARD = 5.0
STEP_PENALTY = -0.01
TARGET_INDEX = {name: i for i, name in enumerate(TARGET_CLASSES)}


@dataclass
class GraphTables:
    """The scenes' state graphs stacked into one global state space.

    Global state ``offset[k] + s`` is state ``s`` of scene ``k``. Rows are tensors on one device.
    """

    scene_ids: list[str]
    room_types: list[str]
    offset: torch.Tensor  # (K,) first global state of each scene
    next_state: torch.Tensor  # (G, 6) global next state per action
    visible: torch.Tensor  # (G, C) bool: an instance of target class c is visible
    optimal: torch.Tensor  # (G, C) SAVN optimal length counting Done (-1 unreachable/absent)
    present: torch.Tensor  # (K, C) bool: class c is a target of scene k and has an instance
    starts: torch.Tensor  # (K, M) global states at horizon 0, padded with -1
    num_starts: torch.Tensor  # (K,)

    @property
    def num_states(self) -> int:
        return int(self.next_state.shape[0])

    def to(self, device) -> GraphTables:
        return GraphTables(
            self.scene_ids,
            self.room_types,
            *(
                getattr(self, n).to(device)
                for n in (
                    "offset",
                    "next_state",
                    "visible",
                    "optimal",
                    "present",
                    "starts",
                    "num_starts",
                )
            ),
        )

    @staticmethod
    def from_arrays(
        next_states: list[np.ndarray],
        visible: list[np.ndarray],
        optimal: list[np.ndarray],
        horizon: list[np.ndarray],
        present: list[np.ndarray],
        scene_ids: list[str],
        room_types: list[str],
    ) -> GraphTables:
        """Per scene: next_state (S, 6) local, visible (S, C), optimal (S, C), horizon (S,),
        present (C,). Hand-made graphs in the tests come in through here."""
        sizes = [len(n) for n in next_states]
        offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        nxt = np.concatenate(
            [n.astype(np.int64) + o for n, o in zip(next_states, offset, strict=True)]
        )
        starts = [np.nonzero(h == HORIZONS[0])[0] + o for h, o in zip(horizon, offset, strict=True)]
        m = max(len(s) for s in starts)
        padded = np.full((len(starts), m), -1, np.int64)
        for k, s in enumerate(starts):
            padded[k, : len(s)] = s
        return GraphTables(
            list(scene_ids),
            list(room_types),
            torch.from_numpy(offset),
            torch.from_numpy(nxt),
            torch.from_numpy(np.concatenate(visible).astype(bool)),
            torch.from_numpy(np.concatenate(optimal).astype(np.int64)),
            torch.from_numpy(np.stack(present).astype(bool)),
            torch.from_numpy(padded),
            torch.tensor([len(s) for s in starts]),
        )

    @staticmethod
    def from_scenes(scenes: list) -> GraphTables:
        c = len(TARGET_CLASSES)
        vis, opt, pres = [], [], []
        for sc in scenes:
            s = sc.graph.num_states
            v, o, p = np.zeros((s, c), bool), np.full((s, c), -1, np.int64), np.zeros(c, bool)
            for t in sc.targets:
                j = TARGET_INDEX[t]
                v[:, j] = sc.target_visible(t)
                o[:, j] = sc.optimal[t]
                p[j] = bool(sc.instances_of(t))
            vis.append(v)
            opt.append(o)
            pres.append(p)
        return GraphTables.from_arrays(
            [sc.graph.next_state for sc in scenes],
            vis,
            opt,
            [np.asarray(sc.graph.horizon) for sc in scenes],
            pres,
            [sc.id for sc in scenes],
            [sc.room_type for sc in scenes],
        )


class NavEnv:
    """A batch of N episodes on ``GraphTables``; all state is (N,) tensors on one device."""

    def __init__(self, tables: GraphTables, failed_done_reward: float = STEP_PENALTY):
        self.tables = tables
        self.device = tables.next_state.device
        self.failed_done_reward = failed_done_reward  # a Done out of view (SAVN: a step's)
        self.searcher = None
        """A ``train.search.SearchExpert`` whose labels :meth:`expert` gives instead of the
        shortest path's (``use_search``)."""

    def use_search(self, searcher) -> None:
        """Label states with ``searcher`` (a ``train.search.SearchExpert``) from the next
        :meth:`reset` on; None goes back to the shortest-path expert."""
        self.searcher = searcher

    def reset(self, scene, target, start, max_steps) -> None:
        """Start N episodes: scene index (K), target class index (C), global start state, cap."""
        t = self.tables
        n = len(start)
        as_long = lambda x: torch.as_tensor(x, dtype=torch.long, device=self.device)  # noqa: E731
        self.scene, self.target, self.state = as_long(scene), as_long(target), as_long(start)
        self.max_steps = as_long(max_steps).expand(n).clone()
        self.steps = torch.zeros(n, dtype=torch.long, device=self.device)
        self.done = torch.zeros(n, dtype=torch.bool, device=self.device)
        self.success = torch.zeros(n, dtype=torch.bool, device=self.device)
        self.start = self.state.clone()
        self.optimal = t.optimal[self.state, self.target]
        if self.searcher is not None:
            self.searcher.reset(self.state, self.target, t.offset[self.scene])

    def sample(self, n: int, max_steps: int, generator: torch.Generator) -> None:
        """SAVN's training episodes: a scene at random, a target class present in it at random,
        a start state at horizon 0 at random (reachability is not checked, as in SAVN)."""
        t = self.tables
        g = dict(generator=generator, device=self.device)
        scene = torch.randint(len(t.scene_ids), (n,), **g)
        target = torch.multinomial(t.present[scene].float(), 1, generator=generator).squeeze(1)
        pick = (torch.rand(n, **g) * t.num_starts[scene]).long()
        self.reset(scene, target, t.starts[scene, pick], max_steps)

    def step(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Apply one action per episode; finished episodes stay put and get reward 0.
        Returns (reward (N,) float, done (N,) bool after this step)."""
        t = self.tables
        active = ~self.done
        is_done = action == DONE
        hit = is_done & t.visible[self.state, self.target] & active
        cost = torch.where(is_done, self.failed_done_reward, STEP_PENALTY)
        reward = torch.where(hit, SUCCESS_REWARD, cost) * active
        self.state = torch.where(active, t.next_state[self.state, action], self.state)
        self.steps += active
        self.success |= hit
        self.done = self.done | (active & (is_done | (self.steps >= self.max_steps)))
        if self.searcher is not None:
            self.searcher.visit(self.state, active)
        return reward, self.done

    def expert(self) -> torch.Tensor:
        """(N, 6) bool: the actions on a shortest path from each episode's state to a view of
        its target (Done alone where the target is in view; a move that fails never is). All
        False where no view of the target is reachable (SAVN does not check reachability).
        With a searcher (``use_search``), its labels: these once the episode has had the target
        in frame, and until then the way to the nearest view it has not stood at."""
        t = self.tables
        target = self.target[:, None]
        nxt = t.next_state[self.state]
        after = t.optimal[nxt, target]  # (N, 6) optimal length after a
        after = torch.where(after < 0, torch.iinfo(after.dtype).max, after)
        after[:, DONE] = torch.iinfo(after.dtype).max
        here = t.optimal[self.state, self.target]
        moves = (after == after.min(1, keepdim=True).values) & (after < here[:, None])
        seen = t.visible[self.state, self.target][:, None]
        done = torch.zeros_like(moves)
        done[:, DONE] = True
        pursue = torch.where(seen, done, moves & (here >= 0)[:, None])
        if self.searcher is None:
            return pursue
        return torch.where(seen, done, self.searcher.labels(self.state, nxt, pursue))

    @property
    def length(self) -> torch.Tensor:
        """Episode lengths in actions, Done included (SAVN's count)."""
        return self.steps

    def spl(self) -> torch.Tensor:
        """Per episode S * P / max(L, P) (Anderson et al. 2018)."""
        return spl_terms(self.success, self.steps, self.optimal.clamp(min=1))


assert NUM_ACTIONS == 6 and DONE == 5
