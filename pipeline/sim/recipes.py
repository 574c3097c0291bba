"""Recipes: how each room type is furnished, and ``build_room``, which checks every target
class of the room type was placed."""

from __future__ import annotations

import numpy as np

from pipeline.constants import TARGETS
from pipeline.sim import assets as A
from pipeline.sim.geometry import yaw_matrix
from pipeline.sim.placement import Placed, PlacementError, RoomBuilder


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
