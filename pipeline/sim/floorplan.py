"""Floor plans: the room's 0.25 m cells, its wall runs, and its floor, ceiling and walls.

A floor plan is a set of 0.25 m cells (rectangles, L-shapes, or a rectangle with an alcove),
with one cell of outside all round, so walls have somewhere to stand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.constants import GRID_SIZE
from pipeline.sim import assets as A

WALL_HEIGHT = 2.6
G = GRID_SIZE

# Room sizes in metres (min, max) of the bounding rectangle's sides, by room type.
ROOM_SIZE = {
    "kitchen": (3.5, 6.0),
    "living_room": (4.5, 7.0),
    "bedroom": (3.5, 5.5),
    "bathroom": (2.75, 4.0),
}


@dataclass
class WallRun:
    """A straight stretch of wall: from p0 to p1 along the floor, facing into the room."""

    p0: np.ndarray
    p1: np.ndarray
    normal: np.ndarray

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))

    @property
    def direction(self) -> np.ndarray:
        return (self.p1 - self.p0) / self.length

    @property
    def yaw(self) -> float:
        return float(np.degrees(np.arctan2(self.normal[0], self.normal[1])) % 360)


def floor_plan(
    room_type: str, rng: np.random.Generator, size_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """(cells, origin): the room's 0.25 m floor cells (a rectangle, an L-shape, or a rectangle
    with an alcove, one cell of outside all round) and the world x, z of cell (0, 0)."""
    lo, hi = ROOM_SIZE[room_type]

    def cells(m: float) -> int:
        # Never below 3 m a side: smaller rooms cannot hold the furniture a room type needs.
        return max(12, int(round(m * size_scale / G)))

    nx, nz = cells(rng.uniform(lo, hi)), cells(rng.uniform(lo, hi))
    shape = rng.choice(["rect", "l_shape", "alcove"], p=[0.4, 0.3, 0.3])
    pad = 6 if shape == "alcove" else 0
    grid = np.zeros((nx + 2 * pad, nz + 2 * pad), dtype=bool)
    grid[pad : pad + nx, pad : pad + nz] = True
    if shape == "l_shape":
        cx, cz = int(nx * rng.uniform(0.3, 0.45)), int(nz * rng.uniform(0.3, 0.45))
        sx = slice(nx - cx, nx) if rng.uniform() < 0.5 else slice(0, cx)
        sz = slice(nz - cz, nz) if rng.uniform() < 0.5 else slice(0, cz)
        grid[sx, sz] = False
    elif shape == "alcove":
        w, d = int(rng.integers(4, 9)), int(rng.integers(3, 6))
        side = int(rng.integers(4))
        if side < 2:  # on an x-facing side
            j = pad + int(rng.integers(1, max(2, nz - w - 1)))
            i = slice(pad - d, pad) if side == 0 else slice(pad + nx, pad + nx + d)
            grid[i, j : j + w] = True
        else:
            i = pad + int(rng.integers(1, max(2, nx - w - 1)))
            j = slice(pad - d, pad) if side == 2 else slice(pad + nz, pad + nz + d)
            grid[i : i + w, j] = True
        xs, zs = np.where(grid.any(1))[0], np.where(grid.any(0))[0]
        grid = grid[xs[0] : xs[-1] + 1, zs[0] : zs[-1] + 1]
    # One cell of outside all round, so walls have somewhere to stand.
    grid = np.pad(grid, 1)
    origin = -np.array(grid.shape, dtype=float) // 2 * G
    return grid, origin


def inside(
    cells: np.ndarray, origin: np.ndarray, x0: float, z0: float, x1: float, z1: float
) -> bool:
    """Whether the rectangle (x0, z0)-(x1, z1) lies on floor cells only."""
    i0 = int(np.floor((x0 - origin[0]) / G + 1e-6))
    i1 = int(np.ceil((x1 - origin[0]) / G - 1e-6))
    j0 = int(np.floor((z0 - origin[1]) / G + 1e-6))
    j1 = int(np.ceil((z1 - origin[1]) / G - 1e-6))
    if i0 < 0 or j0 < 0 or i1 > cells.shape[0] or j1 > cells.shape[1]:
        return False
    return bool(cells[i0:i1, j0:j1].all())


def wall_runs(cells: np.ndarray, origin: np.ndarray) -> list[WallRun]:
    """The straight stretches of wall around the floor cells, each facing into the room."""
    g, (ox, oz) = cells, origin
    edges: dict[tuple[int, int, int], list[int]] = {}
    nx, nz = g.shape
    for i in range(nx):
        for j in range(nz):
            if not g[i, j]:
                continue
            # (axis of the wall line, line index, inward sign) -> positions along it
            if not g[i - 1, j]:
                edges.setdefault((0, i, +1), []).append(j)
            if not g[i + 1, j]:
                edges.setdefault((0, i + 1, -1), []).append(j)
            if not g[i, j - 1]:
                edges.setdefault((1, j, +1), []).append(i)
            if not g[i, j + 1]:
                edges.setdefault((1, j + 1, -1), []).append(i)
    runs = []
    for (axis, line, sign), pos in sorted(edges.items()):
        pos = sorted(pos)
        start = prev = pos[0]
        for p in pos[1:] + [None]:
            if p is not None and p == prev + 1:
                prev = p
                continue
            if axis == 0:  # wall along z at x = line
                x = ox + line * G
                a, b = np.array([x, oz + start * G]), np.array([x, oz + (prev + 1) * G])
                normal = np.array([float(sign), 0.0])
            else:
                z = oz + line * G
                a, b = np.array([ox + start * G, z]), np.array([ox + (prev + 1) * G, z])
                normal = np.array([0.0, float(sign)])
            runs.append(WallRun(a, b, normal))
            if p is not None:
                start = prev = p
    return runs


def add_structure(b) -> None:
    """Floor, ceiling and walls of builder ``b``'s floor plan (walls fill every outside cell
    next to the room), and the room light's position."""
    rng, g, (ox, oz) = b.rng, b.cells, b.origin
    ext = np.array(g.shape) * G
    floor = b.new_instance("Floor")
    b.add_box(
        floor,
        (ox, -0.05, oz),
        (ox + ext[0], 0.0, oz + ext[1]),
        b.material(A.material(rng, "floor")),
    )
    b._finish_instance(floor)
    ceiling = b.new_instance("Ceiling")
    cm = A.material(rng, "white")
    b.add_box(
        ceiling,
        (ox, WALL_HEIGHT, oz),
        (ox + ext[0], WALL_HEIGHT + 0.05, oz + ext[1]),
        b.material(cm),
    )
    b._finish_instance(ceiling)
    wall = b.new_instance("Wall")
    wm = b.material(A.material(rng, "wall"))
    # Walls fill every outside cell next to the room, merged along x into boxes.
    near = np.zeros_like(g)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            near |= np.roll(np.roll(g, di, 0), dj, 1)
    border = near & ~g
    for j in range(g.shape[1]):
        i = 0
        while i < g.shape[0]:
            if border[i, j]:
                k = i
                while k + 1 < g.shape[0] and border[k + 1, j]:
                    k += 1
                b.add_box(
                    wall,
                    (ox + i * G, 0.0, oz + j * G),
                    (ox + (k + 1) * G, WALL_HEIGHT, oz + (j + 1) * G),
                    wm,
                )
                i = k + 1
            else:
                i += 1
    b._finish_instance(wall)
    b.light = np.array([ox + ext[0] / 2, WALL_HEIGHT - 0.5, oz + ext[1] / 2])
