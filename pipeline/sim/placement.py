"""Placement: a room's instances and parts, furniture against walls or free in the room,
small objects on furniture surfaces near their front edge, and what hangs on walls (switches,
pictures, toilet paper). Anything that stands on the floor blocks the agent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.constants import category_of
from pipeline.sim import assets as A
from pipeline.sim.floorplan import (
    G,
    WallRun,
    add_structure,
    floor_plan,
    inside,
    wall_runs,
)
from pipeline.sim.geometry import IDENTITY, Material, Part, part_aabb, yaw_matrix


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
        self.cells, self.origin = floor_plan(room_type, rng, size_scale)
        self.runs = wall_runs(self.cells, self.origin)
        add_structure(self)

    # --- floor plan ---------------------------------------------------------------------------

    def inside(self, x0: float, z0: float, x1: float, z1: float) -> bool:
        return inside(self.cells, self.origin, x0, z0, x1, z1)

    # --- instances and parts ------------------------------------------------------------------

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
