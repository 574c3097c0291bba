"""Furniture builders: counters, appliances that stand on the floor, tables, seats, shelves,
beds, cabinets, bathroom fixtures, floor lamps and rugs; most offer surfaces for small objects."""

from __future__ import annotations

import numpy as np

from pipeline.sim.assets.materials import material
from pipeline.sim.assets.parts import Asset, Surface, box, cyl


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
