"""SAVN's evaluation protocol, defined once: step caps, the L >= 5 subset and SPL.

Training's validation, the evaluation of trained policies and the reference agents (random,
oracle) all read these, so every number in a report is measured the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

REFERENCE_AGENTS = ("random", "oracle")
"""The reference agents every report sets beside the trained ones (``evaluate.agents``)."""

MAX_STEPS = 100
"""Step cap of an evaluation episode (SAVN: 100 actions)."""
MAX_STEPS_LIVING_ROOM = 200
"""Step cap in living rooms, which are larger (SAVN: 200)."""
HARD_MIN_LENGTH = 5
"""Episodes whose optimal length (Done counted) is at least this form the "L >= 5" column."""


def max_steps(room_type: str) -> int:
    """The evaluation step cap of an episode in a room of ``room_type``."""
    return MAX_STEPS_LIVING_ROOM if room_type == "living_room" else MAX_STEPS


def is_hard(optimal_length: int) -> bool:
    """Whether an episode belongs to the L >= 5 subset."""
    return optimal_length >= HARD_MIN_LENGTH


def spl_terms(success: Any, episode_length: Any, optimal_length: Any) -> Any:
    """Per episode S * P / max(L, P) (Anderson et al. 2018), P and L counting the final Done.

    Takes numpy arrays (or lists) and returns a float array, or torch tensors and returns a
    float tensor; an optimal length below 1 is an error (Done alone has length 1)."""
    if type(success).__module__.startswith("torch"):
        import torch

        p = optimal_length.float()
        if bool((p < 1).any()):
            raise ValueError("optimal lengths count the final Done, so they are at least 1")
        return success.float() * p / torch.maximum(episode_length.float(), p)
    s = np.asarray(success, dtype=float)
    L = np.asarray(episode_length, dtype=float)
    P = np.asarray(optimal_length, dtype=float)
    if (P < 1).any():
        raise ValueError("optimal lengths count the final Done, so they are at least 1")
    return s * P / np.maximum(L, P)
