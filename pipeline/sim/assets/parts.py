"""The parts an asset is made of, the asset itself and the surfaces small objects stand on, and
the box, cylinder and sphere builders the asset builders use.

An asset is built in its own frame: origin at the centre of its base, width along +x, height
along +y, and its front facing +z.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pipeline.sim.geometry import Material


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
