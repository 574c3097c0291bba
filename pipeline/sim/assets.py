"""Procedural object models and materials.

Each builder returns an :class:`Asset` in its own frame: origin at the centre of its base, width
along +x, height along +y, and its front facing +z. Sizes are sampled around real-world
dimensions; materials are sampled per scene from broad families, so that a class's colour varies
between scenes and colour alone does not give an object's class away.
"""

from __future__ import annotations

import colorsys
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pipeline.sim.geometry import (
    CHECKER,
    PLAIN,
    SPECKLE,
    STRIPES,
    TILES,
    WOOD,
    Material,
    pitch_matrix,
)


@dataclass
class LocalPart:
    kind: str
    size: tuple[float, float, float]
    center: tuple[float, float, float]
    material: Material
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    taper: float = 1.0


@dataclass
class Surface:
    """A horizontal rectangle that small objects can stand on (asset frame)."""

    x0: float
    x1: float
    z0: float
    z1: float
    y: float


@dataclass
class Asset:
    cls: str
    parts: list[LocalPart]
    width: float
    height: float
    depth: float
    surfaces: list[Surface] = field(default_factory=list)


# --- materials --------------------------------------------------------------------------------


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


# --- building blocks --------------------------------------------------------------------------


def box(size, center, mat, rotation=None) -> LocalPart:
    return LocalPart(
        "box", tuple(size), tuple(center), mat, np.eye(3) if rotation is None else rotation
    )


def cyl(radius, height, center, mat, taper=1.0, rz=None) -> LocalPart:
    rz = radius if rz is None else rz
    kind = "cylinder" if taper == 1.0 else "frustum"
    return LocalPart(kind, (2 * radius, height, 2 * rz), tuple(center), mat, np.eye(3), taper)


def ball(size, center, mat) -> LocalPart:
    return LocalPart("sphere", tuple(size), tuple(center), mat)


Builder = Callable[[np.random.Generator], Asset]
U = np.random.Generator.uniform


# --- furniture ----------------------------------------------------------------------------------


def counter(rng, width=None) -> Asset:
    w = width or rng.uniform(0.8, 2.0)
    d, h = rng.uniform(0.55, 0.65), rng.uniform(0.88, 0.95)
    body, top, handle = material(rng, "wood"), material(rng, "ceramic"), material(rng, "metal")
    parts = [
        box((w, h - 0.04, d - 0.03), (0, (h - 0.04) / 2, -0.015), body),
        box((w, 0.04, d), (0, h - 0.02, 0), top),
    ]
    n_doors = max(1, int(round(w / 0.5)))
    for i in range(n_doors):
        x = -w / 2 + (i + 0.5) * w / n_doors
        parts.append(box((0.1, 0.02, 0.02), (x, h - 0.16, d / 2 - 0.02), handle))
        parts.append(
            box(
                (0.01, h - 0.2, 0.005),
                (x + w / n_doors / 2, (h - 0.04) / 2, d / 2 - 0.03),
                material(rng, "dark"),
            )
        )
    return Asset(
        "CounterTop",
        parts,
        w,
        h,
        d,
        [Surface(-w / 2 + 0.03, w / 2 - 0.03, -d / 2 + 0.05, d / 2 - 0.03, h)],
    )


def stove(rng) -> Asset:
    w, d, h = rng.uniform(0.6, 0.8), rng.uniform(0.58, 0.65), rng.uniform(0.88, 0.95)
    body, dark = material(rng, "metal"), material(rng, "dark")
    parts = [
        box((w, h - 0.02, d), (0, (h - 0.02) / 2, 0), body),
        box((w, 0.02, d), (0, h - 0.01, 0), dark),
    ]
    parts.append(
        box((w * 0.8, h * 0.45, 0.01), (0, h * 0.35, d / 2 + 0.005), material(rng, "glass"))
    )
    for dx in (-w / 4, w / 4):
        for dz in (-d / 4, d / 4):
            parts.append(cyl(0.08, 0.012, (dx, h + 0.005, dz), material(rng, "metal")))
    return Asset("Stove", parts, w, h, d)


def fridge(rng) -> Asset:
    w, d, h = rng.uniform(0.65, 0.9), rng.uniform(0.65, 0.75), rng.uniform(1.65, 1.95)
    body, handle = material(rng, "metal"), material(rng, "metal")
    split = h * rng.uniform(0.55, 0.7)
    parts = [
        box((w, h, d), (0, h / 2, 0), body),
        box((w, 0.012, 0.01), (0, split, d / 2 + 0.005), material(rng, "dark")),
    ]
    hx = w / 2 - 0.07 if rng.uniform() < 0.5 else -w / 2 + 0.07
    parts.append(box((0.03, split * 0.5, 0.04), (hx, split * 0.55, d / 2 + 0.02), handle))
    parts.append(
        box((0.03, (h - split) * 0.6, 0.04), (hx, split + (h - split) * 0.4, d / 2 + 0.02), handle)
    )
    return Asset("Fridge", parts, w, h, d)


def _table(rng, cls, h_range, w_range, d_range) -> Asset:
    w, d, h = rng.uniform(*w_range), rng.uniform(*d_range), rng.uniform(*h_range)
    wood, leg = material(rng, "wood"), material(rng, "wood" if rng.uniform() < 0.6 else "metal")
    t = 0.04
    parts = [box((w, t, d), (0, h - t / 2, 0), wood)]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(
                box(
                    (0.05, h - t, 0.05),
                    (sx * (w / 2 - 0.06), (h - t) / 2, sz * (d / 2 - 0.06)),
                    leg,
                )
            )
    return Asset(
        cls, parts, w, h, d, [Surface(-w / 2 + 0.04, w / 2 - 0.04, -d / 2 + 0.04, d / 2 - 0.04, h)]
    )


def dining_table(rng) -> Asset:
    return _table(rng, "DiningTable", (0.72, 0.78), (1.0, 1.6), (0.75, 0.95))


def coffee_table(rng) -> Asset:
    return _table(rng, "CoffeeTable", (0.45, 0.55), (0.8, 1.2), (0.45, 0.65))


def desk(rng) -> Asset:
    return _table(rng, "Desk", (0.72, 0.78), (1.0, 1.4), (0.55, 0.7))


def chair(rng) -> Asset:
    w, d, seat = rng.uniform(0.4, 0.5), rng.uniform(0.4, 0.5), rng.uniform(0.43, 0.48)
    m, leg = material(rng, "wood" if rng.uniform() < 0.6 else "plastic"), material(rng, "metal")
    parts = [
        box((w, 0.04, d), (0, seat, 0), m),
        box((w, 0.45, 0.04), (0, seat + 0.24, -d / 2 + 0.02), m),
    ]
    for sx in (-1, 1):
        for sz in (-1, 1):
            parts.append(
                box((0.035, seat, 0.035), (sx * (w / 2 - 0.03), seat / 2, sz * (d / 2 - 0.03)), leg)
            )
    return Asset("Chair", parts, w, seat + 0.47, d)


def _seat(rng, cls, w_range) -> Asset:
    w, d = rng.uniform(*w_range), rng.uniform(0.75, 0.85)
    fabric, leg = material(rng, "fabric"), material(rng, "wood")
    seat_h, back_h, arm = rng.uniform(0.42, 0.48), rng.uniform(0.8, 0.95), 0.15
    parts = [
        box((w, seat_h - 0.08, d), (0, 0.08 + (seat_h - 0.08) / 2, 0), fabric),
        box((w, back_h - seat_h, 0.2), (0, seat_h + (back_h - seat_h) / 2, -d / 2 + 0.1), fabric),
    ]
    for sx in (-1, 1):
        parts.append(box((arm, 0.22, d), (sx * (w / 2 - arm / 2), seat_h + 0.11, 0), fabric))
        for sz in (-1, 1):
            parts.append(
                box((0.05, 0.08, 0.05), (sx * (w / 2 - 0.05), 0.04, sz * (d / 2 - 0.05)), leg)
            )
    surface = Surface(-w / 2 + arm + 0.02, w / 2 - arm - 0.02, -d / 2 + 0.21, -d / 2 + 0.45, seat_h)
    return Asset(cls, parts, w, back_h, d, [surface])


def sofa(rng) -> Asset:
    return _seat(rng, "Sofa", (1.6, 2.2))


def armchair(rng) -> Asset:
    return _seat(rng, "ArmChair", (0.8, 1.0))


def tv_stand(rng) -> Asset:
    w, d, h = rng.uniform(1.1, 1.8), rng.uniform(0.38, 0.48), rng.uniform(0.45, 0.6)
    m = material(rng, "wood")
    parts = [
        box((w, h, d), (0, h / 2, 0), m),
        box((w * 0.96, 0.01, 0.005), (0, h * 0.5, d / 2 + 0.003), material(rng, "dark")),
    ]
    return Asset(
        "TVStand",
        parts,
        w,
        h,
        d,
        [Surface(-w / 2 + 0.03, w / 2 - 0.03, -d / 2 + 0.03, d / 2 - 0.03, h)],
    )


def shelf(rng) -> Asset:
    w, d, h = rng.uniform(0.7, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.3, 1.9)
    m, t = material(rng, "wood"), 0.025
    parts = [box((w, h, t), (0, h / 2, -d / 2 + t / 2), m)]
    for sx in (-1, 1):
        parts.append(box((t, h, d), (sx * (w / 2 - t / 2), h / 2, 0), m))
    levels = np.linspace(0.05, h, int(rng.integers(4, 6)))
    surfaces = []
    for y in levels:
        parts.append(box((w, t, d), (0, y - t / 2, 0), m))
        surfaces.append(
            Surface(-w / 2 + t + 0.01, w / 2 - t - 0.01, -d / 2 + 0.04, d / 2 - 0.01, float(y))
        )
    # Keep objects below the shelf above: leave the clearance to the placement code.
    for s, y_next in zip(surfaces, list(levels[1:]) + [3.0], strict=True):
        s.__dict__["clearance"] = float(y_next - s.y - t)
    return Asset("Shelf", parts, w, h, d, surfaces)


def bed(rng) -> Asset:
    w, d = rng.uniform(1.0, 1.7), rng.uniform(1.95, 2.1)
    frame, sheet, head = material(rng, "wood"), material(rng, "fabric"), material(rng, "wood")
    top = rng.uniform(0.5, 0.6)
    parts = [
        box((w, 0.25, d), (0, 0.18, 0), frame),
        box((w - 0.04, top - 0.3, d - 0.04), (0, 0.3 + (top - 0.3) / 2, 0.0), sheet),
        box((w + 0.04, rng.uniform(0.9, 1.2), 0.06), (0, 0.5, -d / 2 + 0.03), head),
    ]
    # Objects stand on the bed only at its head (pillows).
    return Asset(
        "Bed",
        parts,
        w,
        top,
        d,
        [Surface(-w / 2 + 0.08, w / 2 - 0.08, -d / 2 + 0.1, -d / 2 + 0.55, top)],
    )


def _cabinet(rng, cls, w_range, d_range, h_range, drawers) -> Asset:
    w, d, h = rng.uniform(*w_range), rng.uniform(*d_range), rng.uniform(*h_range)
    m, dark, handle = material(rng, "wood"), material(rng, "dark"), material(rng, "metal")
    parts = [box((w, h, d), (0, h / 2, 0), m)]
    for i in range(1, drawers):
        parts.append(box((w * 0.96, 0.008, 0.005), (0, h * i / drawers, d / 2 + 0.003), dark))
    for i in range(drawers):
        parts.append(box((0.12, 0.02, 0.02), (0, h * (i + 0.6) / drawers, d / 2 + 0.01), handle))
    return Asset(
        cls, parts, w, h, d, [Surface(-w / 2 + 0.03, w / 2 - 0.03, -d / 2 + 0.03, d / 2 - 0.03, h)]
    )


def nightstand(rng) -> Asset:
    return _cabinet(rng, "Nightstand", (0.4, 0.55), (0.35, 0.45), (0.5, 0.62), 2)


def dresser(rng) -> Asset:
    return _cabinet(rng, "Dresser", (0.9, 1.4), (0.42, 0.5), (0.75, 0.95), 3)


def vanity(rng) -> Asset:
    a = _cabinet(rng, "Vanity", (0.8, 1.3), (0.45, 0.55), (0.8, 0.88), 2)
    return a


def toilet(rng) -> Asset:
    white = material(rng, "white" if rng.uniform() < 0.8 else "ceramic")
    parts = [
        cyl(0.17, 0.38, (0, 0.19, 0.08), white, taper=1.2, rz=0.22),
        cyl(0.19, 0.04, (0, 0.4, 0.1), white, rz=0.24),
        box((0.42, 0.36, 0.18), (0, 0.6, -0.2), white),
    ]
    return Asset("Toilet", parts, 0.42, 0.78, 0.68)


def bathtub(rng) -> Asset:
    w, d, h = rng.uniform(1.5, 1.7), rng.uniform(0.7, 0.8), rng.uniform(0.5, 0.6)
    outer, inner = material(rng, "white"), material(rng, "ceramic")
    parts = [
        box((w, h, d), (0, h / 2, 0), outer),
        box((w - 0.12, 0.02, d - 0.12), (0, h + 0.002, 0), inner),
    ]
    return Asset("Bathtub", parts, w, h, d)


def floor_lamp(rng) -> Asset:
    h = rng.uniform(1.4, 1.7)
    metal, shade = material(rng, "metal"), material(rng, "light")
    parts = [
        cyl(0.15, 0.03, (0, 0.015, 0), metal),
        cyl(0.015, h - 0.3, (0, (h - 0.3) / 2, 0), metal),
    ]
    parts.append(cyl(0.2, 0.3, (0, h - 0.15, 0), shade, taper=0.6))
    return Asset("FloorLamp", parts, 0.4, h, 0.4)


def rug(rng) -> Asset:
    w, d = rng.uniform(1.2, 2.2), rng.uniform(0.8, 1.6)
    return Asset("Rug", [box((w, 0.01, d), (0, 0.005, 0), material(rng, "fabric"))], w, 0.01, d)


# --- targets ------------------------------------------------------------------------------------


def television(rng) -> Asset:
    w = rng.uniform(0.8, 1.3)
    h = w * rng.uniform(0.55, 0.6)
    frame, screen = (
        material(rng, "dark" if rng.uniform() < 0.7 else "metal"),
        material(rng, "screen"),
    )
    lift = 0.08
    parts = [
        box((0.3, 0.02, 0.2), (0, 0.01, 0), frame),
        box((0.05, lift, 0.04), (0, lift / 2, -0.02), frame),
        box((w, h, 0.05), (0, lift + h / 2, 0), frame),
        box((w - 0.04, h - 0.04, 0.005), (0, lift + h / 2, 0.027), screen),
    ]
    return Asset("Television", parts, w, lift + h, 0.2)


def microwave(rng) -> Asset:
    w, h, d = rng.uniform(0.45, 0.55), rng.uniform(0.27, 0.32), rng.uniform(0.33, 0.4)
    body, glass = (
        material(rng, "metal" if rng.uniform() < 0.5 else "plastic"),
        material(rng, "glass"),
    )
    parts = [
        box((w, h, d), (0, h / 2, 0), body),
        box((w * 0.62, h * 0.7, 0.01), (-w * 0.12, h / 2, d / 2 + 0.005), glass),
        box((w * 0.18, h * 0.6, 0.01), (w * 0.36, h / 2, d / 2 + 0.005), material(rng, "dark")),
    ]
    return Asset("Microwave", parts, w, h, d)


def toaster(rng) -> Asset:
    w, h, d = rng.uniform(0.26, 0.32), rng.uniform(0.18, 0.22), rng.uniform(0.15, 0.2)
    body, dark = material(rng, "metal" if rng.uniform() < 0.5 else "plastic"), material(rng, "dark")
    parts = [box((w, h, d), (0, h / 2, 0), body)]
    for dz in (-d / 5, d / 5):
        parts.append(box((w * 0.7, 0.006, 0.03), (0, h + 0.002, dz), dark))
    parts.append(box((0.02, 0.03, 0.03), (w / 2 + 0.01, h * 0.6, 0), dark))
    return Asset("Toaster", parts, w + 0.02, h, d)


def coffee_maker(rng) -> Asset:
    w, h, d = rng.uniform(0.2, 0.28), rng.uniform(0.32, 0.4), rng.uniform(0.22, 0.3)
    body, glass = (
        material(rng, "plastic" if rng.uniform() < 0.6 else "metal"),
        material(rng, "glass"),
    )
    parts = [
        box((w, 0.05, d), (0, 0.025, 0), body),
        box((w, h, d * 0.4), (0, h / 2, -d * 0.3), body),
        box((w, 0.07, d), (0, h - 0.035, 0), body),
        cyl(w * 0.3, h * 0.4, (0, 0.05 + h * 0.2, d * 0.15), glass),
    ]
    return Asset("CoffeeMaker", parts, w, h, d)


def garbage_can(rng) -> Asset:
    h = rng.uniform(0.6, 0.75)
    m = material(rng, "metal" if rng.uniform() < 0.5 else "plastic")
    if rng.uniform() < 0.6:
        r = rng.uniform(0.14, 0.2)
        parts = [
            cyl(r, h, (0, h / 2, 0), m, taper=rng.uniform(1.0, 1.15)),
            cyl(r * 1.05, 0.03, (0, h, 0), material(rng, "dark")),
        ]
        return Asset("GarbageCan", parts, 2 * r, h, 2 * r)
    w, d = rng.uniform(0.28, 0.4), rng.uniform(0.25, 0.35)
    parts = [
        box((w, h, d), (0, h / 2, 0), m),
        box((w + 0.02, 0.03, d + 0.02), (0, h, 0), material(rng, "dark")),
    ]
    return Asset("GarbageCan", parts, w, h, d)


def cardboard_box(rng) -> Asset:
    w, h, d = rng.uniform(0.25, 0.5), rng.uniform(0.18, 0.4), rng.uniform(0.2, 0.4)
    m = material(rng, "paper")
    tape = material(rng, "plastic")
    parts = [
        box((w, h, d), (0, h / 2, 0), m),
        box((0.06, 0.004, d + 0.002), (0, h + 0.001, 0), tape),
    ]
    parts.append(box((0.06, h * 0.3, 0.004), (0, h * 0.85, d / 2 + 0.001), tape))
    return Asset("Box", parts, w, h, d)


def bowl(rng) -> Asset:
    r, h = rng.uniform(0.08, 0.14), rng.uniform(0.06, 0.1)
    m, inner = material(rng, "ceramic"), material(rng, "ceramic")
    parts = [
        cyl(r * 0.6, h, (0, h / 2, 0), m, taper=1.0 / 0.6),
        cyl(r * 0.88, 0.004, (0, h - 0.008, 0), inner),
    ]
    return Asset("Bowl", parts, 2 * r, h, 2 * r)


def pillow(rng) -> Asset:
    w, h, d = rng.uniform(0.4, 0.6), rng.uniform(0.3, 0.42), rng.uniform(0.12, 0.18)
    m = material(rng, "fabric")
    # Pillows lean back a little against whatever is behind them.
    return Asset(
        "Pillow", [LocalPart("sphere", (w, h, d), (0, h / 2, 0), m, pitch_matrix(-12))], w, h, d
    )


def bed_pillow(rng) -> Asset:
    w, h, d = rng.uniform(0.5, 0.7), rng.uniform(0.12, 0.18), rng.uniform(0.32, 0.42)
    return Asset("Pillow", [ball((w, h, d), (0, h / 2, 0), material(rng, "fabric"))], w, h, d)


def laptop(rng) -> Asset:
    w, d = rng.uniform(0.3, 0.38), rng.uniform(0.21, 0.26)
    body, screen = (
        material(rng, "metal" if rng.uniform() < 0.6 else "dark"),
        material(rng, "screen"),
    )
    lid = pitch_matrix(-rng.uniform(95, 115) + 90)  # lid tilted back from vertical
    hinge_z = -d / 2
    parts = [
        box((w, 0.02, d), (0, 0.01, 0), body),
        box((w * 0.8, 0.002, d * 0.4), (0, 0.021, -d * 0.05), material(rng, "dark")),
    ]
    up = lid @ np.array([0.0, 1.0, 0.0])
    c = np.array([0.0, 0.02, hinge_z]) + up * (d / 2)
    fwd = lid @ np.array([0.0, 0.0, 1.0])
    parts.append(box((w, d, 0.012), tuple(c), body, rotation=lid))
    parts.append(box((w * 0.9, d * 0.85, 0.002), tuple(c + fwd * 0.007), screen, rotation=lid))
    return Asset("Laptop", parts, w, d + 0.02, d)


def house_plant(rng) -> Asset:
    pot_r, pot_h = rng.uniform(0.12, 0.2), rng.uniform(0.22, 0.38)
    pot, soil, leaves = material(rng, "ceramic"), material(rng, "soil"), material(rng, "plant")
    parts = [
        cyl(pot_r * 0.8, pot_h, (0, pot_h / 2, 0), pot, taper=1.25),
        cyl(pot_r * 0.95, 0.01, (0, pot_h, 0), soil),
    ]
    top = pot_h + rng.uniform(0.35, 0.75)
    for _ in range(int(rng.integers(3, 6))):
        s = rng.uniform(0.18, 0.32)
        cy = rng.uniform(pot_h + 0.1, top - s / 2)
        parts.append(
            ball(
                (s, s * rng.uniform(1.0, 1.8), s),
                (rng.uniform(-0.08, 0.08), cy, rng.uniform(-0.08, 0.08)),
                leaves,
            )
        )
    parts.append(
        cyl(0.015, top - pot_h - 0.1, (0, (top + pot_h) / 2 - 0.05, 0), material(rng, "wood"))
    )
    return Asset("HousePlant", parts, 2 * pot_r + 0.15, top, 2 * pot_r + 0.15)


def small_plant(rng) -> Asset:
    a = house_plant(rng)
    k = rng.uniform(0.5, 0.65)
    parts = [
        LocalPart(
            p.kind,
            tuple(np.array(p.size) * k),
            tuple(np.array(p.center) * k),
            p.material,
            p.rotation,
            p.taper,
        )
        for p in a.parts
    ]
    return Asset("HousePlant", parts, a.width * k, a.height * k, a.depth * k)


def table_lamp(rng) -> Asset:
    h = rng.uniform(0.35, 0.55)
    base, shade = material(rng, rng.choice(["ceramic", "metal", "wood"])), material(rng, "light")
    r = rng.uniform(0.1, 0.16)
    parts = [
        cyl(r * 0.6, h * 0.45, (0, h * 0.225, 0), base, taper=rng.uniform(0.5, 1.0)),
        cyl(0.01, h * 0.3, (0, h * 0.55, 0), base),
    ]
    parts.append(cyl(r, h * 0.35, (0, h * 0.825, 0), shade, taper=rng.uniform(0.55, 0.8)))
    return Asset("Lamp", parts, 2 * r, h, 2 * r)


def book(rng) -> Asset:
    w, h, d = rng.uniform(0.025, 0.05), rng.uniform(0.18, 0.28), rng.uniform(0.13, 0.2)
    cover, pages = (
        material(rng, "fabric" if rng.uniform() < 0.5 else "plastic"),
        material(rng, "white"),
    )
    parts = [
        box((w, h, d), (0, h / 2, 0), cover),
        box((w * 0.8, h * 0.94, 0.004), (0, h / 2, -d / 2 - 0.001), pages),
    ]
    return Asset("Book", parts, w, h, d)


def lying_book(rng) -> Asset:
    a = book(rng)
    w, h, d = a.depth, a.width, a.height
    cover, pages = a.parts[0].material, a.parts[1].material
    parts = [
        box((w, h, d), (0, h / 2, 0), cover),
        box((0.004, h * 0.8, d * 0.94), (w / 2 + 0.001, h / 2, 0), pages),
    ]
    return Asset("Book", parts, w + 0.002, h, d)


def alarm_clock(rng) -> Asset:
    w, h, d = rng.uniform(0.1, 0.16), rng.uniform(0.08, 0.12), rng.uniform(0.05, 0.08)
    body, face = material(rng, "plastic"), material(rng, "white")
    parts = [
        box((w, h, d), (0, h / 2, 0), body),
        cyl(h * 0.35, 0.004, (0, h / 2, d / 2 + 0.002), face),
    ]
    parts[-1].rotation = pitch_matrix(90)
    if rng.uniform() < 0.5:
        for sx in (-1, 1):
            parts.append(
                ball((0.035, 0.03, 0.035), (sx * w * 0.3, h + 0.012, 0), material(rng, "metal"))
            )
    else:
        parts.append(
            box((w * 0.7, 0.004, h * 0.25), (0, h * 0.5, d / 2 + 0.003), material(rng, "screen"))
        )
    return Asset("AlarmClock", parts, w, h + 0.03, d)


def sink(rng, width=0.5, depth=0.42) -> Asset:
    w, d = min(width, rng.uniform(0.42, 0.55)), min(depth, rng.uniform(0.36, 0.42))
    white, metal = (
        material(rng, "white" if rng.uniform() < 0.7 else "ceramic"),
        material(rng, "metal"),
    )
    parts = [
        box((w, 0.03, d), (0, 0.015, 0), white),
        box((w - 0.08, 0.004, d - 0.1), (0, 0.031, 0.02), material(rng, "glass")),
        cyl(0.018, 0.18, (0, 0.09, -d / 2 + 0.03), metal),
        box((0.025, 0.02, 0.13), (0, 0.17, -d / 2 + 0.09), metal),
    ]
    return Asset("Sink", parts, w, 0.19, d)


def toilet_paper(rng) -> Asset:
    r, h = rng.uniform(0.05, 0.06), rng.uniform(0.095, 0.11)
    paper, arm = material(rng, "white"), material(rng, "metal")
    # A wall-mounted roll: the holder's arm runs along the roll's axis (x).
    roll = cyl(r, h, (0, 0, 0.08), paper)
    roll.rotation = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    parts = [
        roll,
        box((h + 0.06, 0.012, 0.012), (0, 0, 0.08), arm),
        box((0.012, 0.012, 0.08), (-(h + 0.06) / 2, 0, 0.04), arm),
    ]
    return Asset("ToiletPaper", parts, h + 0.06, 2 * r, 0.08 + r)


def soap_bottle(rng) -> Asset:
    r, h = rng.uniform(0.03, 0.045), rng.uniform(0.12, 0.18)
    body, pump = material(rng, "plastic"), material(rng, rng.choice(["plastic", "metal", "white"]))
    parts = [
        cyl(r, h, (0, h / 2, 0), body, taper=rng.uniform(0.7, 1.0)),
        cyl(0.01, 0.04, (0, h + 0.02, 0), pump),
        box((0.012, 0.012, 0.04), (0, h + 0.035, 0.015), pump),
    ]
    return Asset("SoapBottle", parts, 2 * r, h + 0.05, 2 * r + 0.02)


def light_switch(rng) -> Asset:
    plate, toggle = (
        material(rng, "white" if rng.uniform() < 0.7 else "plastic"),
        material(rng, "plastic"),
    )
    w, h = rng.uniform(0.08, 0.1), rng.uniform(0.11, 0.13)
    parts = [
        box((w, h, 0.012), (0, 0, 0.006), plate),
        box((0.02, 0.035, 0.015), (0, 0, 0.015), toggle),
    ]
    return Asset("LightSwitch", parts, w, h, 0.025)


# --- distractors --------------------------------------------------------------------------------


def mug(rng) -> Asset:
    r, h = rng.uniform(0.04, 0.05), rng.uniform(0.08, 0.11)
    m = material(rng, "ceramic")
    return Asset(
        "Mug",
        [cyl(r, h, (0, h / 2, 0), m), box((0.015, h * 0.6, 0.04), (r + 0.01, h / 2, 0), m)],
        2 * r + 0.03,
        h,
        2 * r,
    )


def plate(rng) -> Asset:
    r = rng.uniform(0.1, 0.14)
    return Asset(
        "Plate",
        [cyl(r, 0.02, (0, 0.01, 0), material(rng, "ceramic"), taper=1.2)],
        2.4 * r,
        0.02,
        2.4 * r,
    )


def bottle(rng) -> Asset:
    r, h = rng.uniform(0.03, 0.045), rng.uniform(0.2, 0.3)
    m = material(rng, "glass" if rng.uniform() < 0.5 else "plastic")
    parts = [
        cyl(r, h * 0.65, (0, h * 0.325, 0), m),
        cyl(r, h * 0.15, (0, h * 0.725, 0), m, taper=0.35),
    ]
    parts.append(cyl(r * 0.35, h * 0.2, (0, h * 0.9, 0), m))
    return Asset("Bottle", parts, 2 * r, h, 2 * r)


def apple(rng) -> Asset:
    s = rng.uniform(0.07, 0.09)
    c = material(rng, "plastic")
    return Asset("Apple", [ball((s, s * 0.9, s), (0, s * 0.45, 0), c)], s, s * 0.9, s)


def kettle(rng) -> Asset:
    r, h = rng.uniform(0.08, 0.1), rng.uniform(0.2, 0.25)
    m = material(rng, rng.choice(["metal", "plastic"]))
    parts = [
        cyl(r, h, (0, h / 2, 0), m, taper=0.75),
        box((0.02, 0.12, 0.1), (0, h * 0.6, -r - 0.03), m),
    ]
    parts.append(box((0.03, 0.03, 0.08), (0, h * 0.65, r + 0.02), m))
    return Asset("Kettle", parts, 2 * r, h, 2 * r + 0.1)


def vase(rng) -> Asset:
    r, h = rng.uniform(0.05, 0.09), rng.uniform(0.18, 0.35)
    return Asset(
        "Vase",
        [cyl(r, h, (0, h / 2, 0), material(rng, "ceramic"), taper=rng.uniform(0.4, 1.4))],
        2 * r * 1.4,
        h,
        2 * r * 1.4,
    )


def candle(rng) -> Asset:
    r, h = rng.uniform(0.025, 0.04), rng.uniform(0.08, 0.2)
    return Asset("Candle", [cyl(r, h, (0, h / 2, 0), material(rng, "ceramic"))], 2 * r, h, 2 * r)


def remote(rng) -> Asset:
    return Asset(
        "RemoteControl",
        [box((0.05, 0.02, 0.17), (0, 0.01, 0), material(rng, "dark"))],
        0.05,
        0.02,
        0.17,
    )


def cell_phone(rng) -> Asset:
    parts = [
        box((0.07, 0.01, 0.14), (0, 0.005, 0), material(rng, "plastic")),
        box((0.06, 0.002, 0.12), (0, 0.011, 0), material(rng, "screen")),
    ]
    return Asset("CellPhone", parts, 0.07, 0.012, 0.14)


def painting(rng) -> Asset:
    w, h = rng.uniform(0.4, 1.0), rng.uniform(0.3, 0.8)
    parts = [
        box((w, h, 0.03), (0, 0, 0.015), material(rng, "wood")),
        box((w - 0.06, h - 0.06, 0.004), (0, 0, 0.032), material(rng, "fabric")),
    ]
    return Asset("Painting", parts, w, h, 0.035)


def mirror(rng) -> Asset:
    w, h = rng.uniform(0.5, 0.8), rng.uniform(0.6, 0.9)
    parts = [
        box((w, h, 0.02), (0, 0, 0.01), material(rng, "metal")),
        box((w - 0.04, h - 0.04, 0.004), (0, 0, 0.022), material(rng, "glass")),
    ]
    return Asset("Mirror", parts, w, h, 0.025)


def towel(rng) -> Asset:
    w, h = rng.uniform(0.3, 0.5), rng.uniform(0.4, 0.6)
    return Asset("Towel", [box((w, h, 0.03), (0, 0, 0.04), material(rng, "fabric"))], w, h, 0.06)


def window(rng) -> Asset:
    w, h = rng.uniform(0.8, 1.4), rng.uniform(0.9, 1.3)
    frame = material(rng, "white" if rng.uniform() < 0.6 else "wood")
    sky = Material(
        hsv(rng.uniform(0.52, 0.62), rng.uniform(0.2, 0.5), rng.uniform(0.8, 1.0)),
        (1, 1, 1),
        SPECKLE,
        3,
        0.8,
    )
    parts = [
        box((w, h, 0.03), (0, 0, 0.015), frame),
        box((w - 0.1, h - 0.1, 0.004), (0, 0, 0.032), sky),
    ]
    parts.append(box((0.04, h - 0.1, 0.01), (0, 0, 0.036), frame))
    return Asset("Window", parts, w, h, 0.04)


def door(rng) -> Asset:
    w, h = rng.uniform(0.8, 0.95), rng.uniform(2.0, 2.1)
    m, knob = material(rng, "wood"), material(rng, "metal")
    parts = [
        box((w, h, 0.04), (0, h / 2, 0.02), m),
        box((w + 0.08, 0.06, 0.02), (0, h + 0.03, 0.01), m),
    ]
    parts.append(ball((0.06, 0.06, 0.06), (w / 2 - 0.08, 1.0, 0.06), knob))
    return Asset("Door", parts, w, h, 0.06)


BUILDERS: dict[str, Builder] = {
    "Television": television,
    "Microwave": microwave,
    "Toaster": toaster,
    "CoffeeMaker": coffee_maker,
    "GarbageCan": garbage_can,
    "Box": cardboard_box,
    "Bowl": bowl,
    "Laptop": laptop,
    "HousePlant": house_plant,
    "Lamp": table_lamp,
    "Book": book,
    "AlarmClock": alarm_clock,
    "SoapBottle": soap_bottle,
    "Mug": mug,
    "Plate": plate,
    "Bottle": bottle,
    "Apple": apple,
    "Kettle": kettle,
    "Vase": vase,
    "Candle": candle,
    "RemoteControl": remote,
    "CellPhone": cell_phone,
}
