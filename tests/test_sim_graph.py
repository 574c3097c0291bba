"""State graph invariants and breadth-first path lengths (golden values on a hand-built room)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from pipeline.constants import (
    ACTIONS,
    DONE,
    LOOK_DOWN,
    LOOK_UP,
    MOVE_AHEAD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
)
from pipeline.sim.graph import STEP, UnknownStateError, build_graph, clearance, optimal_lengths


@pytest.fixture()
def small_room():
    """Inside cells span x in [0.25, 1.25], z in [0.25, 1.0] (4 x 3 cells of 0.25 m). With a
    0.2 m footprint the reachable grid points are x in {0.5, 0.75, 1.0}, z in {0.5, 0.75}."""
    cells = np.pad(np.ones((4, 3), bool), 1)
    return build_graph(cells, np.zeros(2), [], radius=0.2)


def test_small_room_positions(small_room):
    pos = {(round(x, 2), round(z, 2)) for x, z in small_room.positions}
    assert pos == {(x, z) for x in (0.5, 0.75, 1.0) for z in (0.5, 0.75)}
    assert small_room.num_states == 6 * 8 * 2


def test_golden_lengths(small_room):
    g = small_room
    goal = np.zeros(g.num_states, bool)
    goal[g.index("1.00|0.75|90|0")] = True
    d = optimal_lengths(g.next_state, goal)
    # Worked out by hand; SAVN counts the final Done, so a start in the goal has length 1.
    # Worked out by hand; SAVN counts the final Done, so a start in the goal has length 1.
    # A half turn is 4 rotations of 45 degrees.
    golden = {
        "1.00|0.75|90|0": 1,  # Done
        "1.00|0.75|90|30": 2,  # LookUp, Done
        "0.75|0.75|90|0": 2,  # MoveAhead, Done
        "0.50|0.75|90|0": 3,  # 2 x MoveAhead, Done
        "0.50|0.75|270|0": 7,  # 4 x Rotate, 2 x MoveAhead, Done
        "1.00|0.50|0|0": 4,  # MoveAhead (+z), 2 x RotateRight (0 -> 90), Done
        "0.75|0.50|45|0": 3,  # MoveAhead (diagonal), RotateRight, Done
        # LookUp; z must grow, so a heading with +z is needed: 4 x RotateLeft (225 -> 45),
        # MoveAhead (diagonal), RotateRight, MoveAhead, Done.
        "0.50|0.50|225|30": 9,
    }
    for key, want in golden.items():
        assert d[g.index(key)] == want, key


def test_unreachable_is_minus_one():
    cells = np.pad(np.ones((4, 3), bool), 1)
    g = build_graph(cells, np.zeros(2), [], radius=0.2)
    d = optimal_lengths(g.next_state, np.zeros(g.num_states, bool))
    assert (d == -1).all()


def test_furniture_blocks_moves():
    cells = np.pad(np.ones((6, 3), bool), 1)
    # A 0.2 m-wide obstacle across the room at x in [0.9, 1.1] cuts it in two; the larger
    # side is kept, and no MoveAhead crosses the obstacle.
    g = build_graph(cells, np.zeros(2), [(0.9, 0.0, 1.1, 2.0)], radius=0.2)
    xs = g.positions[:, 0]
    assert (xs > 1.1).all() or (xs < 0.9).all()


def test_invariants_on_generated_scene(tiny_scene):
    scene = tiny_scene("FloorPlan201")
    g = scene.graph
    nxt = g.next_state
    s = np.arange(g.num_states)
    # Rotations cycle through 8 headings, and left undoes right.
    cur = s.copy()
    for k in range(1, 9):
        cur = nxt[cur, ROTATE_RIGHT]
        assert (cur == s).all() == (k == 8)
    assert (nxt[nxt[s, ROTATE_RIGHT], ROTATE_LEFT] == s).all()
    assert ((g.rotation[nxt[s, ROTATE_RIGHT]] - g.rotation) % 360 == 45).all()
    # Looks stay within 0 and 30 degrees.
    assert set(np.unique(g.horizon)) == {0, 30}
    assert (g.horizon[nxt[s, LOOK_DOWN]] == 30).all()
    assert (g.horizon[nxt[s, LOOK_UP]] == 0).all()
    # Done never changes the state.
    assert (nxt[s, DONE] == s).all()
    # MoveAhead: 0.25 m along the heading (both x and z on diagonals), or no change.
    moved = nxt[s, MOVE_AHEAD] != s
    assert moved.any() and (~moved).any()
    r_idx = (g.rotation // 45).astype(int)
    dx, dz = g.x[nxt[s, MOVE_AHEAD]] - g.x, g.z[nxt[s, MOVE_AHEAD]] - g.z
    np.testing.assert_allclose(dx[moved], 0.25 * STEP[r_idx[moved], 0], atol=1e-9)
    np.testing.assert_allclose(dz[moved], 0.25 * STEP[r_idx[moved], 1], atol=1e-9)
    assert (g.rotation[nxt[s, MOVE_AHEAD]] == g.rotation).all()
    # Never into furniture or a wall: every reachable position keeps the footprint clear.
    outside = [
        (
            scene.origin[0] + i * 0.25,
            scene.origin[1] + j * 0.25,
            scene.origin[0] + (i + 1) * 0.25,
            scene.origin[1] + (j + 1) * 0.25,
        )
        for i, j in zip(*np.nonzero(~scene.cells), strict=True)
    ]
    rects = np.array(outside + list(scene.obstacles))
    assert (clearance(g.positions, rects) >= 0.2 - 1e-9).all()


def test_state_keys(tiny_scene):
    g = tiny_scene("FloorPlan401").graph
    keys = g.keys()
    assert len(set(keys)) == len(keys)
    pattern = re.compile(r"^-?\d+\.\d{2}\|-?\d+\.\d{2}\|(0|45|90|135|180|225|270|315)\|(0|30)$")
    assert all(pattern.match(k) for k in keys)
    assert all(g.index(k) == i for i, k in enumerate(keys[:50]))


def test_bad_state_and_action_errors(tiny_scene):
    g = tiny_scene("FloorPlan401").graph
    with pytest.raises(UnknownStateError, match="rotation in"):
        g.index("0.10|0.00|0|0")
    with pytest.raises(ValueError, match="MoveAhead"):
        g.step(0, "Jump")
    with pytest.raises(ValueError, match="out of range"):
        g.step(0, len(ACTIONS))


def test_one_shortest_path_walker_follows_the_optimal_lengths(tiny_scene):
    from pipeline.sim.graph import shortest_path, shortest_path_action
    from train.env import TARGET_INDEX, GraphTables, NavEnv

    scene = tiny_scene("FloorPlan1")
    target = scene.targets[0]
    lengths, nxt = scene.optimal[target], scene.graph.next_state
    starts = np.nonzero(lengths > 0)[0][::7][:40]
    for s in starts:
        path = shortest_path(nxt, lengths, s)
        assert len(path) == lengths[s] and scene.target_visible(target)[path[-1]]
    # Training's expert labels every shortest-path move; the walker takes one of them.
    env = NavEnv(GraphTables.from_scenes([scene]))
    env.reset([0] * len(starts), [TARGET_INDEX[target]] * len(starts), starts, 100)
    labels = env.expert().numpy()
    for k, s in enumerate(starts):
        assert labels[k, shortest_path_action(nxt, lengths, s)]
