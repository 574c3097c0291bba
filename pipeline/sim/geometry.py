"""Primitive shapes, materials and their triangles.

A scene is a list of :class:`Part` (a box, cylinder, frustum or sphere with a pose, a material
and the instance it belongs to). The renderer turns parts into one triangle soup for Embree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Texture patterns, evaluated in world coordinates on the plane of a face's dominant axis.
PLAIN, STRIPES, CHECKER, WOOD, SPECKLE, TILES = range(6)
PATTERN_NAMES = ("plain", "stripes", "checker", "wood", "speckle", "tiles")


@dataclass(frozen=True)
class Material:
    color: tuple[float, float, float]
    """Base colour, RGB in [0, 1]."""
    color2: tuple[float, float, float]
    """Second colour the pattern mixes in."""
    pattern: int = PLAIN
    scale: float = 4.0
    """Pattern frequency in cycles per metre."""
    emissive: float = 0.0
    """Self-lighting in [0, 1] (screens, lamp shades)."""


@dataclass(frozen=True)
class Part:
    kind: str
    """box | cylinder | frustum | sphere (all unit-sized, centred, then scaled)."""
    size: tuple[float, float, float]
    """Extent along the part's own x, y, z in metres."""
    center: tuple[float, float, float]
    rotation: tuple[float, ...]
    """Row-major 3x3 rotation, part frame to parent frame."""
    material: int
    instance: int
    taper: float = 1.0
    """Frustum only: top radius over bottom radius."""


IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def yaw_matrix(yaw_deg: float) -> np.ndarray:
    """Rotation about +y by AI2-THOR's convention: yaw 0 faces +z, yaw 90 faces +x."""
    t = np.deg2rad(yaw_deg)
    c, s = np.cos(t), np.sin(t)
    # Columns are the images of local x, y, z: x -> (c, 0, -s), z -> (s, 0, c).
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pitch_matrix(deg: float) -> np.ndarray:
    """Rotation about +x (tilts local +z towards -y for positive angles)."""
    t = np.deg2rad(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _box() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return v, np.array(f)


def _frustum(taper: float, segments: int = 14) -> tuple[np.ndarray, np.ndarray]:
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1) * 0.5
    bottom = np.column_stack([ring[:, 0], np.full(segments, -0.5), ring[:, 1]])
    top = np.column_stack([ring[:, 0] * taper, np.full(segments, 0.5), ring[:, 1] * taper])
    v = np.vstack([bottom, top, [[0, -0.5, 0], [0, 0.5, 0]]])
    cb, ct = 2 * segments, 2 * segments + 1
    f = []
    for i in range(segments):
        j = (i + 1) % segments
        f += [(i, j, segments + j), (i, segments + j, segments + i), (cb, j, i)]
        f += [(ct, segments + i, segments + j)]
    return v, np.array(f)


def _sphere(rings: int = 7, segments: int = 12) -> tuple[np.ndarray, np.ndarray]:
    v = [[0.0, 0.5, 0.0]]
    for r in range(1, rings):
        phi = np.pi * r / rings
        for s in range(segments):
            th = 2 * np.pi * s / segments
            v.append(
                [0.5 * np.sin(phi) * np.cos(th), 0.5 * np.cos(phi), 0.5 * np.sin(phi) * np.sin(th)]
            )
    v.append([0.0, -0.5, 0.0])
    last = len(v) - 1
    f = []
    for s in range(segments):
        f.append((0, 1 + (s + 1) % segments, 1 + s))
    for r in range(rings - 2):
        a0, b0 = 1 + r * segments, 1 + (r + 1) * segments
        for s in range(segments):
            s1 = (s + 1) % segments
            f += [(a0 + s, a0 + s1, b0 + s1), (a0 + s, b0 + s1, b0 + s)]
    base = 1 + (rings - 2) * segments
    for s in range(segments):
        f.append((last, base + s, base + (s + 1) % segments))
    return np.array(v), np.array(f)


_UNIT = {"box": _box(), "sphere": _sphere(), "cylinder": _frustum(1.0)}


def unit_mesh(kind: str, taper: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    if kind == "frustum":
        return _frustum(taper)
    if kind not in _UNIT:
        raise ValueError(f"unknown part kind {kind!r}; valid: box, cylinder, frustum, sphere")
    return _UNIT[kind]


def part_triangles(part: Part) -> np.ndarray:
    """World-space triangles of one part, shape (T, 3, 3)."""
    v, f = unit_mesh(part.kind, part.taper)
    rot = np.asarray(part.rotation, dtype=np.float64).reshape(3, 3)
    world = (v * np.asarray(part.size)) @ rot.T + np.asarray(part.center)
    return world[f]


def scene_triangles(parts: list[Part]) -> tuple[np.ndarray, np.ndarray]:
    """All triangles (T, 3, 3) float32 and the index of the part each came from (T,)."""
    tris = [part_triangles(p) for p in parts]
    owner = np.concatenate([np.full(len(t), i, dtype=np.int32) for i, t in enumerate(tris)])
    return np.concatenate(tris).astype(np.float32), owner


def part_aabb(part: Part) -> tuple[np.ndarray, np.ndarray]:
    t = part_triangles(part).reshape(-1, 3)
    return t.min(0), t.max(0)
