"""Materials sampled per scene from broad families; every family spans many hues or tones, so
that a class's colour varies between scenes and colour alone does not give an object's class
away."""

from __future__ import annotations

import colorsys

import numpy as np

from pipeline.sim.geometry import (
    CHECKER,
    PLAIN,
    SPECKLE,
    STRIPES,
    TILES,
    WOOD,
    Material,
)


def hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    return colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1)))


def _shade(c: tuple[float, float, float], k: float) -> tuple[float, float, float]:
    return tuple(float(np.clip(x * k, 0, 1)) for x in c)  # type: ignore[return-value]


def material(rng: np.random.Generator, family: str) -> Material:
    """Sample a material of a family; every family spans many hues or tones."""
    u = rng.uniform
    if family == "wood":
        if u() < 0.7:
            c = hsv(u(0.05, 0.11), u(0.35, 0.75), u(0.3, 0.85))
        else:
            c = hsv(u(), u(0.1, 0.6), u(0.35, 0.95))
        pattern = WOOD if u() < 0.75 else PLAIN
        return Material(c, _shade(c, u(0.6, 0.85)), pattern, u(5, 14))
    if family == "metal":
        if u() < 0.6:
            g = u(0.45, 0.9)
            c = (g, g, g * u(0.95, 1.05))
        else:
            c = hsv(u(), u(0.3, 0.8), u(0.4, 0.9))
        return Material(c, _shade(c, 0.9), STRIPES if u() < 0.4 else PLAIN, u(30, 60))
    if family == "plastic":
        c = hsv(u(), u(0.0, 0.9), u(0.2, 0.95))
        return Material(c, _shade(c, 0.8), SPECKLE if u() < 0.3 else PLAIN, u(20, 50))
    if family == "fabric":
        c = hsv(u(), u(0.1, 0.75), u(0.25, 0.9))
        pattern = [PLAIN, STRIPES, CHECKER, SPECKLE][int(rng.integers(4))]
        c2 = hsv(u(), u(0.1, 0.7), u(0.3, 0.95)) if u() < 0.5 else _shade(c, 0.7)
        return Material(c, c2, pattern, u(4, 16))
    if family == "ceramic":
        c = (
            hsv(u(), u(0.0, 0.35), u(0.75, 1.0))
            if u() < 0.7
            else hsv(u(), u(0.3, 0.8), u(0.4, 0.9))
        )
        return Material(c, _shade(c, 0.85), PLAIN if u() < 0.8 else STRIPES, u(10, 30))
    if family == "glass":
        c = hsv(u(0.5, 0.7), u(0.1, 0.4), u(0.1, 0.3))
        return Material(c, _shade(c, 1.3), PLAIN)
    if family == "paper":
        c = (
            hsv(u(0.07, 0.11), u(0.3, 0.6), u(0.55, 0.85))
            if u() < 0.6
            else hsv(u(), u(0, 0.6), u(0.4, 1))
        )
        return Material(c, _shade(c, 0.8), STRIPES if u() < 0.3 else PLAIN, u(6, 12))
    if family == "plant":
        c = hsv(u(0.22, 0.4), u(0.45, 0.9), u(0.25, 0.7))
        return Material(c, hsv(u(0.15, 0.45), u(0.3, 0.9), u(0.4, 0.9)), SPECKLE, u(20, 40))
    if family == "soil":
        c = hsv(u(0.05, 0.1), u(0.4, 0.7), u(0.12, 0.25))
        return Material(c, _shade(c, 0.7), SPECKLE, 60)
    if family == "screen":
        c = hsv(u(0.55, 0.7), u(0.2, 0.6), u(0.05, 0.2))
        return Material(
            c,
            hsv(u(), u(0.2, 0.7), u(0.3, 0.8)),
            SPECKLE if u() < 0.5 else PLAIN,
            u(8, 20),
            u(0.1, 0.4),
        )
    if family == "light":
        c = hsv(u(0.08, 0.16), u(0.05, 0.4), u(0.85, 1.0))
        return Material(c, c, PLAIN, 1, u(0.4, 0.7))
    if family == "dark":
        g = u(0.03, 0.15)
        return Material((g, g, g), (g, g, g), PLAIN)
    if family == "white":
        g = u(0.85, 0.98)
        return Material((g, g, g * u(0.95, 1.0)), (g, g, g), PLAIN)
    if family == "wall":
        c = hsv(u(), u(0.0, 0.35), u(0.6, 0.95))
        pattern = [PLAIN, PLAIN, STRIPES, SPECKLE, TILES][int(rng.integers(5))]
        return Material(c, _shade(c, u(0.8, 0.92)), pattern, u(2, 8))
    if family == "floor":
        kind = int(rng.integers(3))
        if kind == 0:  # planks
            c = hsv(u(0.05, 0.12), u(0.3, 0.7), u(0.25, 0.75))
            return Material(c, _shade(c, 0.7), WOOD, u(3, 8))
        if kind == 1:  # tiles
            c = hsv(u(), u(0.0, 0.3), u(0.4, 0.95))
            return Material(c, _shade(c, 0.6), [TILES, CHECKER][int(rng.integers(2))], u(2, 4))
        c = hsv(u(), u(0.1, 0.6), u(0.2, 0.7))  # carpet
        return Material(c, _shade(c, 0.8), SPECKLE, u(30, 60))
    raise ValueError(f"unknown material family {family!r}")
