"""Why an episode failed, from its recorded actions replayed on its scene's graph.

- ``success``: Done taken with the target in reach;
- ``passed_target``: the agent stood in reach of the target at some step (Done there would have
  succeeded) and did not take Done there: it saw, or could have seen, the target and moved on;
- ``false_stop``: it never stood in reach and took Done elsewhere;
- ``timeout``: it never stood in reach and ran out of steps.

The first two failures say the policy got there and did not recognise it; the last two that
it never got there (search), whatever it would have done on arrival.
"""

from __future__ import annotations

from collections.abc import Iterable

from evaluate.figures import episode_states
from pipeline.constants import ACTIONS, DONE

KINDS = ("success", "passed_target", "false_stop", "timeout")


def outcome(scene, record: dict) -> str:
    """One of ``KINDS`` for an evaluation episode record (``episodes.jsonl``)."""
    if record["success"]:
        return "success"
    reach = scene.target_visible(record["target"])
    if reach[episode_states(scene, record)].any():
        return "passed_target"
    return "false_stop" if ACTIONS[DONE] in record["actions"] else "timeout"


def outcome_shares(kinds: Iterable[str]) -> dict[str, float]:
    """Share of each of ``KINDS`` among ``kinds`` (all of them present, 0 where none)."""
    kinds = list(kinds)
    if not kinds:
        raise ValueError("no episodes")
    unknown = set(kinds) - set(KINDS)
    if unknown:
        raise ValueError(f"unknown outcomes {sorted(unknown)}; valid: {list(KINDS)}")
    return {k: kinds.count(k) / len(kinds) for k in KINDS}
