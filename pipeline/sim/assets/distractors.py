"""Builders of the distractor classes, small objects and what hangs on walls (paintings,
mirrors, towels), which no episode asks for, and of the windows and doors set in walls."""

from __future__ import annotations

from pipeline.sim.assets.materials import hsv, material
from pipeline.sim.assets.parts import Asset, ball, box, cyl
from pipeline.sim.geometry import SPECKLE, Material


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
