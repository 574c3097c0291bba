"""Appearance samples of a scene: the same geometry under other materials and lighting.

Appearance 0 is the scene as generated. Appearance ``a >= 1`` resamples, from a generator seeded
by (seed, scene id, a) through SHA-256 (never Python's salted ``hash``):

- every material's colours: its hue turned by a random angle (anywhere on the circle for half
  the materials, up to a twelfth of it either way for the rest), saturation and value scaled
  by 0.6-1.4; with probability 0.3 its pattern drawn anew (any of the six, plain included, so
  sometimes the same one) at a new frequency;
- the room light: moved by up to 1 m across the ceiling, its diffuse strength scaled by
  0.6-1.3 and the ambient level by 0.7-1.3.

Geometry, instances, segmentation, depth and visibility are those of appearance 0: only the
RGB frame changes, so the states, optimal paths and targets of a scene are shared by its
appearances. A training cache holds one row per (appearance, state); the rows of appearance
``a`` are indexed under ``appearance_key(scene_id, a)`` (the scene id itself for a = 0).
"""

from __future__ import annotations

import colorsys
import hashlib
from dataclasses import replace

import numpy as np

from pipeline.sim.geometry import CHECKER, PLAIN, SPECKLE, STRIPES, TILES, WOOD, Material

SEPARATOR = "@"
"""Between a scene id and its appearance number in a cache index key (``FloorPlan1@2``)."""

PATTERNS = (PLAIN, STRIPES, CHECKER, WOOD, SPECKLE, TILES)
SWAP_PATTERN = 0.3
LIGHT_SHIFT_M = 1.0


def appearance_key(scene_id: str, appearance: int) -> str:
    """The cache index key of a scene's appearance: the scene id for 0, ``ID@a`` otherwise."""
    if appearance < 0:
        raise ValueError(f"appearance must be >= 0, got {appearance}")
    return scene_id if appearance == 0 else f"{scene_id}{SEPARATOR}{appearance}"


def split_appearance_key(key: str) -> tuple[str, int]:
    """``appearance_key``'s inverse: (scene id, appearance)."""
    sid, sep, a = key.partition(SEPARATOR)
    if not sep:
        return key, 0
    if not a.isdigit() or int(a) < 1:
        raise ValueError(f"{key!r}: the appearance after {SEPARATOR!r} must be an integer >= 1")
    return sid, int(a)


def appearance_rng(seed: int, scene_id: str, appearance: int) -> np.random.Generator:
    h = hashlib.sha256(f"appearance:{seed}:{scene_id}:{appearance}".encode()).digest()
    return np.random.default_rng(int.from_bytes(h[:8], "little"))


def _recolour(c, hue: float, sat: float, val: float) -> tuple[float, float, float]:
    h, s, v = colorsys.rgb_to_hsv(*(float(x) for x in c))
    r, g, b = colorsys.hsv_to_rgb((h + hue) % 1.0, min(1.0, s * sat), min(1.0, v * val))
    return (float(r), float(g), float(b))


def resample_material(m: Material, rng: np.random.Generator) -> Material:
    """``m`` under another colour and, sometimes, another pattern; emission is kept."""
    hue = rng.uniform() if rng.uniform() < 0.5 else rng.uniform(-1 / 12, 1 / 12)
    sat, val = rng.uniform(0.6, 1.4), rng.uniform(0.6, 1.4)
    out = replace(
        m, color=_recolour(m.color, hue, sat, val), color2=_recolour(m.color2, hue, sat, val)
    )
    if rng.uniform() < SWAP_PATTERN:
        out = replace(out, pattern=int(rng.choice(PATTERNS)), scale=float(rng.uniform(3, 40)))
    return out


def lighting(light: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    """(light position, diffuse gain, ambient gain) of a resampled lighting."""
    shift = rng.uniform(-LIGHT_SHIFT_M, LIGHT_SHIFT_M, 2)
    moved = np.asarray(light, np.float64).copy()
    moved[0] += shift[0]
    moved[2] += shift[1]
    return moved, float(rng.uniform(0.6, 1.3)), float(rng.uniform(0.7, 1.3))


def sample_appearance(scene, appearance: int, seed: int = 0) -> dict:
    """``{"materials", "light", "diffuse_gain", "ambient_gain"}`` of ``scene``'s appearance
    (``Renderer``'s inputs); appearance 0 gives the scene's own, with gains of 1."""
    if appearance == 0:
        return {"materials": scene.materials, "light": scene.light, "diffuse_gain": 1.0,
                "ambient_gain": 1.0}  # fmt: skip
    rng = appearance_rng(seed, scene.id, appearance)
    materials = [resample_material(m, rng) for m in scene.materials]
    light, diffuse, ambient = lighting(scene.light, rng)
    return {
        "materials": materials,
        "light": light,
        "diffuse_gain": diffuse,
        "ambient_gain": ambient,
    }
