"""Builders of the target classes (the fridge stands with the furniture): the objects and wall
fixtures an episode can ask for, and the variants recipes place (bed pillows, small plants,
lying books)."""

from __future__ import annotations

import numpy as np

from pipeline.sim.assets.materials import material
from pipeline.sim.assets.parts import Asset, LocalPart, ball, box, cyl
from pipeline.sim.geometry import pitch_matrix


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
