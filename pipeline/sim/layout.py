"""Procedural room layouts: floor plan, walls, furniture and objects where such objects are.

A floor plan is a set of 0.25 m cells (rectangles, L-shapes, or a rectangle with an alcove).
Furniture stands against walls or free in the room; small objects stand on furniture surfaces
near their front edge; switches, pictures and toilet paper hang on walls. Anything that stands
on the floor blocks the agent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.constants import (
    GRID_SIZE,
    TARGETS,
    category_of,
)
from pipeline.sim import assets as A
from pipeline.sim.geometry import IDENTITY, Material, Part, part_aabb, yaw_matrix

WALL_HEIGHT = 2.6
G = GRID_SIZE

# Room sizes in metres (min, max) of the bounding rectangle's sides, by room type.
ROOM_SIZE = {
    "kitchen": (3.5, 6.0),
    "living_room": (4.5, 7.0),
    "bedroom": (3.5, 5.5),
    "bathroom": (2.75, 4.0),
}


class PlacementError(RuntimeError):
    """The layout could not fit something it needs; the generator retries with another seed."""


@dataclass
class Instance:
    id: int
    cls: str
    category: str
    """structure | furniture | target | distractor"""
    center: tuple[float, float, float]
    aabb_min: tuple[float, float, float]
    aabb_max: tuple[float, float, float]
    parent: int | None = None

    @property
    def object_id(self) -> str:
        """AI2-THOR's object id, ``Type|x|y|z``."""
        x, y, z = self.center
        return f"{self.cls}|{x:+06.2f}|{y:+06.2f}|{z:+06.2f}"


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


@dataclass
class Placed:
    instance: int
    position: np.ndarray
    yaw: float
    asset: A.Asset
    run: WallRun | None = None
    offset: float = 0.0
    occupied: dict[int, list[tuple[float, float, float, float]]] = field(default_factory=dict)


class RoomBuilder:
    """Accumulates parts and instances while a room is furnished."""

    def __init__(self, room_type: str, rng: np.random.Generator, size_scale: float = 1.0):
        self.room_type = room_type
        self.rng = rng
        self.parts: list[Part] = []
        self.materials: list[Material] = []
        self.instances: list[Instance] = []
        self.blocking: list[tuple[float, float, float, float]] = []  # (x0, z0, x1, z1)
        self.reserved: list[tuple[float, float, float, float]] = []
        self.cells, self.origin = self._floor_plan(size_scale)
        self.runs = self._wall_runs()
        self._structure()

    # --- floor plan ---------------------------------------------------------------------------

    def _floor_plan(self, size_scale: float) -> tuple[np.ndarray, np.ndarray]:
        rng = self.rng
        lo, hi = ROOM_SIZE[self.room_type]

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

    def inside(self, x0: float, z0: float, x1: float, z1: float) -> bool:
        i0 = int(np.floor((x0 - self.origin[0]) / G + 1e-6))
        i1 = int(np.ceil((x1 - self.origin[0]) / G - 1e-6))
        j0 = int(np.floor((z0 - self.origin[1]) / G + 1e-6))
        j1 = int(np.ceil((z1 - self.origin[1]) / G - 1e-6))
        if i0 < 0 or j0 < 0 or i1 > self.cells.shape[0] or j1 > self.cells.shape[1]:
            return False
        return bool(self.cells[i0:i1, j0:j1].all())

    def _wall_runs(self) -> list[WallRun]:
        g, (ox, oz) = self.cells, self.origin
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

    # --- structure ----------------------------------------------------------------------------

    def material(self, mat: Material) -> int:
        self.materials.append(mat)
        return len(self.materials) - 1

    def new_instance(self, cls: str, parent: int | None = None) -> int:
        iid = len(self.instances) + 1
        self.instances.append(
            Instance(iid, cls, category_of(cls), (0, 0, 0), (0, 0, 0), (0, 0, 0), parent)
        )
        return iid

    def _finish_instance(self, iid: int) -> None:
        mine = [p for p in self.parts if p.instance == iid]
        boxes = [part_aabb(p) for p in mine]
        lo = np.min([b[0] for b in boxes], 0)
        hi = np.max([b[1] for b in boxes], 0)
        inst = self.instances[iid - 1]
        inst.aabb_min, inst.aabb_max = tuple(map(float, lo)), tuple(map(float, hi))
        inst.center = tuple(map(float, (lo + hi) / 2))

    def add_box(self, iid: int, lo, hi, mat: int) -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        self.parts.append(Part("box", tuple(hi - lo), tuple((lo + hi) / 2), IDENTITY, mat, iid))

    def _structure(self) -> None:
        rng, g, (ox, oz) = self.rng, self.cells, self.origin
        ext = np.array(g.shape) * G
        floor = self.new_instance("Floor")
        self.add_box(
            floor,
            (ox, -0.05, oz),
            (ox + ext[0], 0.0, oz + ext[1]),
            self.material(A.material(rng, "floor")),
        )
        self._finish_instance(floor)
        ceiling = self.new_instance("Ceiling")
        cm = A.material(rng, "white")
        self.add_box(
            ceiling,
            (ox, WALL_HEIGHT, oz),
            (ox + ext[0], WALL_HEIGHT + 0.05, oz + ext[1]),
            self.material(cm),
        )
        self._finish_instance(ceiling)
        wall = self.new_instance("Wall")
        wm = self.material(A.material(rng, "wall"))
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
                    self.add_box(
                        wall,
                        (ox + i * G, 0.0, oz + j * G),
                        (ox + (k + 1) * G, WALL_HEIGHT, oz + (j + 1) * G),
                        wm,
                    )
                    i = k + 1
                else:
                    i += 1
        self._finish_instance(wall)
        self.light = np.array([ox + ext[0] / 2, WALL_HEIGHT - 0.5, oz + ext[1] / 2])

    # --- placing assets -----------------------------------------------------------------------

    def add_asset(
        self, asset: A.Asset, position, yaw: float, parent: int | None = None, block: bool = True
    ) -> int:
        iid = self.new_instance(asset.cls, parent)
        rot = yaw_matrix(yaw)
        pos = np.asarray(position, float)
        for lp in asset.parts:
            center = rot @ np.asarray(lp.center) + pos
            r = rot @ lp.rotation
            self.parts.append(
                Part(
                    lp.kind,
                    lp.size,
                    tuple(map(float, center)),
                    tuple(map(float, r.ravel())),
                    self.material(lp.material),
                    iid,
                    lp.taper,
                )
            )
        self._finish_instance(iid)
        inst = self.instances[iid - 1]
        if block:
            self.blocking.append(
                (inst.aabb_min[0], inst.aabb_min[2], inst.aabb_max[0], inst.aabb_max[2])
            )
        return iid

    @staticmethod
    def footprint(
        center: np.ndarray, yaw: float, w: float, d: float
    ) -> tuple[float, float, float, float]:
        if round(yaw) % 180 == 90:
            w, d = d, w
        return (center[0] - w / 2, center[1] - d / 2, center[0] + w / 2, center[1] + d / 2)

    def free(self, rect, margin: float = 0.0, reserved: bool = True) -> bool:
        x0, z0, x1, z1 = rect
        if not self.inside(x0, z0, x1, z1):
            return False
        others = self.blocking + (self.reserved if reserved else [])
        return all(
            x1 + margin <= a0 or a1 <= x0 - margin or z1 + margin <= b0 or b1 <= z0 - margin
            for a0, b0, a1, b1 in others
        )

    def wall_slot(self, run: WallRun, offset: float, w: float, d: float, gap: float = 0.0):
        """Centre (x, z) and footprint of a w x d item whose back is ``gap`` off the wall."""
        c = run.p0 + run.direction * (offset + w / 2) + run.normal * (gap + d / 2)
        return c, self.footprint(c, run.yaw, w, d)

    def place_against_wall(
        self,
        asset: A.Asset,
        runs: list[WallRun] | None = None,
        gap: float = 0.01,
        margin: float = 0.05,
        tries: int = 60,
    ) -> Placed | None:
        runs = [r for r in (runs or self.runs) if r.length >= asset.width + 0.1]
        for _ in range(tries if runs else 0):
            run = runs[int(self.rng.integers(len(runs)))]
            offset = self.rng.uniform(0.02, run.length - asset.width - 0.02)
            c, rect = self.wall_slot(run, offset, asset.width, asset.depth, gap)
            if self.free(rect, margin):
                pos = np.array([c[0], 0.0, c[1]])
                iid = self.add_asset(asset, pos, run.yaw)
                return Placed(iid, pos, run.yaw, asset, run, offset)
        return None

    def find_row_slot(
        self,
        widths_depths: list[tuple[float, float]],
        runs: list[WallRun] | None = None,
        gap: float = 0.01,
        tries: int = 60,
    ):
        """A free wall stretch for items side by side: (run, [(centre, offset), ...]) or None."""
        total = sum(w for w, _ in widths_depths) + 0.01 * (len(widths_depths) - 1)
        runs = [r for r in (runs or self.runs) if r.length >= total + 0.1]
        for _ in range(tries if runs else 0):
            run = runs[int(self.rng.integers(len(runs)))]
            off = self.rng.uniform(0.02, run.length - total - 0.02)
            slots, ok = [], True
            for w, d in widths_depths:
                c, rect = self.wall_slot(run, off, w, d, gap)
                ok = ok and self.free(rect, 0.0)
                slots.append((c, off))
                off += w + 0.01
            if ok:
                return run, slots
        return None

    def place_row(
        self, items: list[A.Asset], runs: list[WallRun] | None = None, gap: float = 0.01
    ) -> list[Placed] | None:
        """Items side by side against one wall (a counter run, a bed between nightstands)."""
        found = self.find_row_slot([(a.width, a.depth) for a in items], runs, gap)
        if found is None:
            return None
        run, slots = found
        placed = []
        for a, (c, off) in zip(items, slots, strict=True):
            pos = np.array([c[0], 0.0, c[1]])
            placed.append(Placed(self.add_asset(a, pos, run.yaw), pos, run.yaw, a, run, off))
        return placed

    def place_free(
        self, asset: A.Asset, margin: float = 0.6, tries: int = 80, near=None
    ) -> Placed | None:
        g, (ox, oz) = self.cells, self.origin
        for _ in range(tries):
            yaw = float(self.rng.choice([0, 90, 180, 270]))
            if near is not None:
                c = np.asarray(near, float)
            else:
                c = np.array(
                    [
                        ox + self.rng.uniform(0, g.shape[0] * G),
                        oz + self.rng.uniform(0, g.shape[1] * G),
                    ]
                )
            rect = self.footprint(c, yaw, asset.width, asset.depth)
            if self.free(rect, margin):
                pos = np.array([c[0], 0.0, c[1]])
                return Placed(self.add_asset(asset, pos, yaw), pos, yaw, asset)
            if near is not None:
                return None
        return None

    def place_on(
        self,
        host: Placed,
        asset: A.Asset,
        surface: int | None = None,
        tries: int = 30,
        centre: bool = False,
    ) -> int | None:
        """Stand ``asset`` on one of ``host``'s surfaces, near its front edge."""
        surfaces = host.asset.surfaces
        if not surfaces:
            return None
        order = [surface] if surface is not None else list(self.rng.permutation(len(surfaces)))
        for si in order:
            s = surfaces[si]
            if asset.height > s.__dict__.get("clearance", 3.0) - 0.02:
                continue
            if s.x1 - s.x0 < asset.width or s.z1 - s.z0 < asset.depth:
                continue
            taken = host.occupied.setdefault(si, [])
            for _ in range(tries):
                if centre:
                    x = (s.x0 + s.x1) / 2
                else:
                    x = self.rng.uniform(s.x0 + asset.width / 2, s.x1 - asset.width / 2)
                room = s.z1 - s.z0 - asset.depth
                z = s.z1 - asset.depth / 2 - self.rng.uniform(0, min(0.12, room))
                rect = (
                    x - asset.width / 2,
                    z - asset.depth / 2,
                    x + asset.width / 2,
                    z + asset.depth / 2,
                )
                if any(
                    not (
                        rect[2] + 0.02 <= a0
                        or a1 <= rect[0] - 0.02
                        or rect[3] + 0.02 <= b0
                        or b1 <= rect[1] - 0.02
                    )
                    for a0, b0, a1, b1 in taken
                ):
                    continue
                taken.append(rect)
                local = np.array([x, s.y, z])
                pos = yaw_matrix(host.yaw) @ local + host.position
                return self.add_asset(asset, pos, host.yaw, parent=host.instance, block=False)
        return None

    def place_on_any(self, hosts: list[Placed], asset: A.Asset) -> int | None:
        for h in self.rng.permutation(len(hosts)) if hosts else []:
            iid = self.place_on(hosts[int(h)], asset)
            if iid is not None:
                return iid
        return None

    def hang(
        self,
        asset: A.Asset,
        height: float,
        run: WallRun | None = None,
        offset: float | None = None,
        tries: int = 40,
    ) -> int | None:
        """Mount a flat asset on a wall, its centre ``height`` above the floor."""
        runs = [run] if run is not None else [r for r in self.runs if r.length >= asset.width + 0.2]
        for _ in range(tries if runs else 0):
            r = runs[int(self.rng.integers(len(runs)))]
            off = (
                offset
                if offset is not None
                else self.rng.uniform(0.1, r.length - asset.width - 0.1)
            )
            if off < 0.02 or off + asset.width > r.length - 0.02:
                return None
            c, rect = self.wall_slot(r, off, asset.width, asset.depth, 0.0)
            lo_y, hi_y = height - asset.height / 2, height + asset.height / 2
            if self._overlaps_3d(rect, lo_y, hi_y):
                if offset is not None:
                    return None
                continue
            return self.add_asset(asset, (c[0], height, c[1]), r.yaw, block=False)
        return None

    def _overlaps_3d(self, rect, y0: float, y1: float) -> bool:
        for inst in self.instances:
            if inst.category == "structure" and inst.cls != "Door":
                continue
            a, b = inst.aabb_min, inst.aabb_max
            if (
                rect[2] <= a[0]
                or b[0] <= rect[0]
                or rect[3] <= a[2]
                or b[2] <= rect[1]
                or y1 <= a[1]
                or b[1] <= y0
            ):
                continue
            return True
        return False

    # --- common fixtures ----------------------------------------------------------------------

    def door_and_switch(self) -> None:
        rng = self.rng
        door = A.door(rng)
        runs = [r for r in self.runs if r.length >= door.width + 0.6]
        if not runs:
            raise PlacementError("no wall long enough for a door")
        run = runs[int(rng.integers(len(runs)))]
        off = rng.uniform(0.3, run.length - door.width - 0.3)
        c, rect = self.wall_slot(run, off, door.width, door.depth, 0.0)
        self.add_asset(door, (c[0], 0.0, c[1]), run.yaw, block=False)
        # Keep the doorway clear: nothing stands within 1 m in front of the door.
        _, zone = self.wall_slot(run, off - 0.3, door.width + 0.6, 1.0, 0.0)
        self.reserved.append(zone)
        switch = A.light_switch(rng)
        side = 1 if rng.uniform() < 0.5 else -1
        s_off = off + door.width + 0.12 if side > 0 else off - 0.12 - switch.width
        if s_off < 0.02 or s_off + switch.width > run.length - 0.02:
            s_off = off - 0.12 - switch.width if side > 0 else off + door.width + 0.12
        if self.hang(switch, rng.uniform(1.15, 1.3), run, s_off) is None:
            raise PlacementError("no room for the light switch beside the door")

    def decorate(self, kinds: list[str]) -> None:
        builders = {
            "Window": A.window,
            "Painting": A.painting,
            "Mirror": A.mirror,
            "Towel": A.towel,
        }
        heights = {
            "Window": (1.4, 1.6),
            "Painting": (1.5, 1.8),
            "Mirror": (1.5, 1.7),
            "Towel": (1.1, 1.3),
        }
        for k in kinds:
            self.hang(builders[k](self.rng), self.rng.uniform(*heights[k]))


# --- recipes per room type ------------------------------------------------------------------------


def _need(result, what: str):
    if result is None:
        raise PlacementError(f"could not place {what}")
    return result


def _scatter(b: RoomBuilder, hosts: list[Placed], classes: list[str], k: tuple[int, int]) -> None:
    n = int(b.rng.integers(k[0], k[1] + 1))
    for cls in b.rng.choice(classes, size=n):
        b.place_on_any(hosts, A.BUILDERS[str(cls)](b.rng))


def _floor_item(b: RoomBuilder, asset: A.Asset, what: str) -> Placed:
    return _need(b.place_against_wall(asset, gap=0.03, margin=0.05), what)


def furnish_kitchen(b: RoomBuilder) -> None:
    rng = b.rng
    b.door_and_switch()
    row = [
        A.counter(rng, rng.uniform(0.8, 1.5)),
        A.stove(rng),
        A.counter(rng, rng.uniform(0.8, 1.5)),
    ]
    counters = _need(b.place_row(row), "the counter run")
    hosts = [counters[0], counters[2]]
    if rng.uniform() < 0.6:
        extra = b.place_against_wall(A.counter(rng, rng.uniform(1.0, 1.8)))
        if extra:
            hosts.append(extra)
    _floor_item(b, A.fridge(rng), "the fridge")
    for cls in ("Microwave", "Toaster", "CoffeeMaker"):
        _need(b.place_on_any(hosts, A.BUILDERS[cls](rng)), cls)
    tables = []
    if rng.uniform() < 0.75:
        t = b.place_free(A.dining_table(rng), margin=0.7)
        if t:
            tables.append(t)
            for _ in range(int(rng.integers(2, 5))):
                side = rng.choice([-1, 1])
                c = (
                    t.position[[0, 2]]
                    + yaw_matrix(t.yaw)[[0, 2]][:, 2] * side * (t.asset.depth / 2 + 0.2)
                    + rng.uniform(-0.3, 0.3, 2) * yaw_matrix(t.yaw)[[0, 2]][:, 0]
                )
                b.place_free(A.chair(rng), margin=0.02, near=c)
    surfaces = hosts + tables
    for _ in range(int(rng.integers(1, 3))):
        _need(b.place_on_any(surfaces, A.bowl(rng)), "a bowl")
    _need(b.place_on_any(surfaces, A.cardboard_box(rng)), "a box")
    _floor_item(b, A.garbage_can(rng), "the garbage can")
    _scatter(b, surfaces, ["Mug", "Plate", "Bottle", "Apple", "Kettle", "Vase"], (2, 5))
    b.decorate(["Window", "Painting"] if rng.uniform() < 0.5 else ["Window"])


def furnish_living_room(b: RoomBuilder) -> None:
    rng = b.rng
    b.door_and_switch()
    sofa = _need(b.place_against_wall(A.sofa(rng), margin=0.1), "the sofa")
    _need(b.place_on(sofa, A.pillow(rng), surface=0), "a pillow")
    for _ in range(int(rng.integers(0, 3))):
        b.place_on(sofa, A.pillow(rng), surface=0)
    opposite = [r for r in b.runs if np.dot(r.normal, sofa.run.normal) < -0.5]
    stand = b.place_against_wall(A.tv_stand(rng), runs=opposite or None) or b.place_against_wall(
        A.tv_stand(rng)
    )
    stand = _need(stand, "the TV stand")
    _need(b.place_on(stand, A.television(rng), centre=True), "the television")
    hosts = [stand]
    front = sofa.position[[0, 2]] + sofa.run.normal * (sofa.asset.depth / 2 + 0.45 + 0.3)
    ct = b.place_free(A.coffee_table(rng), margin=0.3, near=front)
    if ct:
        _scatter(b, [ct], ["RemoteControl", "Candle", "Plate", "CellPhone"], (1, 2))
    table = b.place_against_wall(
        A.desk(rng) if rng.uniform() < 0.5 else A.dining_table(rng), margin=0.1
    )
    table = _need(table, "a table for the laptop")
    _need(b.place_on(table, A.laptop(rng)), "the laptop")
    shelf = b.place_against_wall(A.shelf(rng))
    if shelf:
        hosts.append(shelf)
        _scatter(b, [shelf], ["Book", "Vase", "Candle"], (2, 5))
    hosts.append(table)
    for _ in range(int(rng.integers(1, 3))):
        _need(b.place_on_any(hosts, A.bowl(rng)), "a bowl")
    _need(b.place_on_any(hosts, A.cardboard_box(rng)), "a box")
    _floor_item(b, A.garbage_can(rng), "the garbage can")
    if rng.uniform() < 0.6:
        chair = b.place_against_wall(A.armchair(rng), margin=0.1)
        if chair and rng.uniform() < 0.5:
            b.place_on(chair, A.pillow(rng), surface=0)
    if rng.uniform() < 0.6:
        b.place_against_wall(A.floor_lamp(rng), gap=0.05)
    if rng.uniform() < 0.5:
        b.place_against_wall(A.house_plant(rng), gap=0.03)
    if ct is not None and rng.uniform() < 0.7:
        b.add_asset(A.rug(rng), (ct.position[0], 0.0, ct.position[2]), ct.yaw, block=False)
    b.decorate(["Painting", "Window"])


def furnish_bedroom(b: RoomBuilder) -> None:
    rng = b.rng
    b.door_and_switch()
    row = [A.nightstand(rng), A.bed(rng)]
    if rng.uniform() < 0.6:
        row.append(A.nightstand(rng))
    elif rng.uniform() < 0.5:
        row.reverse()
    placed = _need(b.place_row(row), "the bed")
    bed = next(p for p in placed if p.asset.cls == "Bed")
    stands = [p for p in placed if p.asset.cls == "Nightstand"]
    _need(b.place_on(bed, A.bed_pillow(rng)), "a pillow")
    if rng.uniform() < 0.6:
        b.place_on(bed, A.bed_pillow(rng))
    _need(b.place_on(stands[0], A.table_lamp(rng)), "the lamp")
    hosts = list(stands)
    dresser = b.place_against_wall(A.dresser(rng))
    if dresser:
        hosts.append(dresser)
    clock = A.alarm_clock(rng)
    _need(b.place_on(stands[-1], clock) or b.place_on_any(hosts, clock), "the alarm clock")
    shelf = b.place_against_wall(A.shelf(rng))
    if shelf:
        for _ in range(int(rng.integers(3, 8))):
            b.place_on(shelf, A.book(rng))
    books = [A.lying_book(rng) for _ in range(int(rng.integers(1, 3)))]
    if not shelf:
        _need(b.place_on_any(hosts, books.pop()), "a book")
    for bk in books:
        b.place_on_any(hosts, bk)
    if rng.uniform() < 0.5:
        d = b.place_against_wall(A.desk(rng), margin=0.1)
        if d:
            _scatter(b, [d], ["Mug", "CellPhone", "Candle"], (1, 2))
            if rng.uniform() < 0.5:
                b.place_on(d, A.laptop(rng))
    _floor_item(b, A.house_plant(rng), "the house plant")
    if rng.uniform() < 0.4 and hosts:
        b.place_on_any(hosts, A.small_plant(rng))
    _scatter(b, hosts, ["Vase", "Candle", "CellPhone", "Mug"], (0, 2))
    b.decorate(["Window", "Painting", "Mirror"][: int(rng.integers(1, 4))])


def furnish_bathroom(b: RoomBuilder) -> None:
    rng = b.rng
    b.door_and_switch()
    # The toilet with room beside it for the paper holder on the wall.
    toilet = A.toilet(rng)
    holder = 0.35
    run, ((_, off),) = _need(b.find_row_slot([(toilet.width + holder, toilet.depth)]), "the toilet")
    paper_first = rng.uniform() < 0.5
    t_off = off + holder if paper_first else off
    c, _ = b.wall_slot(run, t_off, toilet.width, toilet.depth, 0.01)
    b.add_asset(toilet, (c[0], 0.0, c[1]), run.yaw)
    tp = A.toilet_paper(rng)
    tp_off = off + 0.05 if paper_first else off + toilet.width + 0.15
    _need(b.hang(tp, rng.uniform(0.7, 0.8), run, tp_off), "the toilet paper")
    vanity = _need(b.place_against_wall(A.vanity(rng), margin=0.1), "the vanity")
    top = vanity.asset.surfaces[0]
    sink = A.sink(rng, vanity.asset.width - 0.3, top.z1 - top.z0 - 0.02)
    _need(b.place_on(vanity, sink, centre=True), "the sink")
    _need(b.place_on(vanity, A.soap_bottle(rng)), "the soap bottle")
    _scatter(b, [vanity], ["Bottle", "Candle", "Mug"], (0, 2))
    b.hang(
        A.mirror(rng),
        rng.uniform(1.5, 1.7),
        vanity.run,
        max(0.02, vanity.offset + vanity.asset.width / 2 - 0.3),
    )
    if rng.uniform() < 0.7:
        b.place_against_wall(A.bathtub(rng), margin=0.05)
    if rng.uniform() < 0.6:
        b.place_against_wall(A.garbage_can(rng), gap=0.03)
    b.decorate(["Towel"] + (["Window"] if rng.uniform() < 0.5 else []))


FURNISH = {
    "kitchen": furnish_kitchen,
    "living_room": furnish_living_room,
    "bedroom": furnish_bedroom,
    "bathroom": furnish_bathroom,
}


def build_room(room_type: str, rng: np.random.Generator, size_scale: float = 1.0) -> RoomBuilder:
    b = RoomBuilder(room_type, rng, size_scale)
    FURNISH[room_type](b)
    present = {i.cls for i in b.instances}
    missing = [t for t in TARGETS[room_type] if t not in present]
    if missing:
        raise PlacementError(f"targets missing: {missing}")
    return b
