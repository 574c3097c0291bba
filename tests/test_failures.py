"""Failure kinds of evaluation episodes (evaluate.failures), on a generated scene's graph."""

from __future__ import annotations

import numpy as np
import pytest

from evaluate.failures import KINDS, outcome, outcome_shares
from pipeline.constants import ACTIONS, DONE


def moves(scene, reach):
    """(s0, a, s1, b, s2): s0 out of reach, a -> s1 in reach, b -> s2 out of reach again."""
    g = scene.graph
    for s1 in np.flatnonzero(reach):
        for a in range(DONE):
            for s0 in np.flatnonzero(g.next_state[:, a] == s1):
                if reach[s0]:
                    continue
                for b in range(DONE):
                    s2 = g.step(int(s1), b)
                    if not reach[s2]:
                        return int(s0), a, int(s1), b, s2
    raise AssertionError("no way into and out of reach")


def record(scene, target, start, actions, success=False):
    return {"scene": scene.id, "target": target, "start_key": scene.graph.key(start),
            "actions": [ACTIONS[a] for a in actions], "success": success}  # fmt: skip


def test_each_kind_from_a_replayed_path(tiny_scene):
    scene = tiny_scene("FloorPlan201")
    target = next(t for t in scene.targets if scene.target_visible(t).any())
    reach = scene.target_visible(target)
    s0, a, s1, b, s2 = moves(scene, reach)
    assert outcome(scene, record(scene, target, s0, [a, DONE], success=True)) == "success"
    # In reach after `a`, stepped out by `b`, Done there: it passed the target.
    assert outcome(scene, record(scene, target, s0, [a, b, DONE])) == "passed_target"
    # Passing through counts without a Done too (ran out of steps after passing).
    assert outcome(scene, record(scene, target, s0, [a, b])) == "passed_target"
    # Never in reach: Done taken is a false stop, no Done a timeout.
    assert outcome(scene, record(scene, target, s0, [DONE])) == "false_stop"
    assert outcome(scene, record(scene, target, s0, [])) == "timeout"
    # Actions after Done are not replayed (the episode ended there).
    assert outcome(scene, record(scene, target, s0, [DONE, a])) == "false_stop"


def test_outcome_shares():
    shares = outcome_shares(["success", "timeout", "timeout", "false_stop"])
    assert shares == {"success": 0.25, "passed_target": 0.0, "false_stop": 0.25, "timeout": 0.5}
    assert list(shares) == list(KINDS)
    with pytest.raises(ValueError, match="unknown outcomes"):
        outcome_shares(["success", "lost"])
    with pytest.raises(ValueError, match="no episodes"):
        outcome_shares([])
