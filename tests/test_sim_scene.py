"""Scene generation: determinism, contents, splits, retries, and bad input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import ConfigError, load_config
from pipeline.constants import ROOM_TYPES, TARGETS
from pipeline.sim import layout
from pipeline.sim.scene import UnknownSceneError, generate_scene, parse_scene_id, scene_ids

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def test_generation_is_deterministic(tiny_scene, tiny_cfg):
    a = tiny_scene("FloorPlan21")
    b = generate_scene("FloorPlan21", tiny_cfg)
    assert a.parts == b.parts and a.materials == b.materials
    assert (a.visible == b.visible).all() and (a.graph.next_state == b.graph.next_state).all()


@pytest.mark.parametrize("scene_id", ["FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401"])
def test_every_target_present_and_visible(tiny_scene, scene_id):
    scene = tiny_scene(scene_id)
    for t in TARGETS[scene.room_type]:
        assert scene.instances_of(t), t
        assert scene.target_visible(t).any(), t
        assert (scene.optimal[t] > 0).any()
    assert any(i.category == "distractor" for i in scene.instances)
    assert any(i.category == "furniture" for i in scene.instances)


def test_objects_stand_where_they_belong(tiny_scene):
    kitchen = tiny_scene("FloorPlan1")
    parents = {i.id: i for i in kitchen.instances}
    for cls in ("Microwave", "Toaster", "CoffeeMaker"):
        for inst in kitchen.instances_of(cls):
            assert parents[inst.parent].cls == "CounterTop", cls
            assert inst.aabb_min[1] > 0.8  # on the counter, not the floor
    living = tiny_scene("FloorPlan201")
    parents = {i.id: i for i in living.instances}
    for inst in living.instances_of("Television"):
        assert parents[inst.parent].cls == "TVStand"
    assert all(parents[p.parent].cls in ("Sofa", "ArmChair") for p in living.instances_of("Pillow"))
    bath = tiny_scene("FloorPlan401")
    switch = bath.instances_of("LightSwitch")[0]
    door = bath.instances_of("Door")[0]
    assert np.hypot(switch.center[0] - door.center[0], switch.center[2] - door.center[2]) < 1.0
    assert 1.0 < switch.center[1] < 1.4
    toilet = bath.instances_of("Toilet")[0]
    paper = bath.instances_of("ToiletPaper")[0]
    assert np.hypot(paper.center[0] - toilet.center[0], paper.center[2] - toilet.center[2]) < 0.8


def test_room_sizes_and_shapes_vary():
    cfg = load_config("paper", PARAMS)
    shapes, sizes = set(), []
    for seed in range(12):
        b = layout.RoomBuilder("living_room", np.random.default_rng(seed), cfg.scenes.size_scale)
        inner = b.cells[1:-1, 1:-1]
        sizes.append(np.array(b.cells.shape) * 0.25 - 0.5)
        shapes.add("rect" if inner.all() else "other")
    sizes = np.array(sizes)
    assert sizes.min() >= 3.0 - 1e-9 and sizes.max() <= 8.5
    assert shapes == {"rect", "other"}


def test_colours_vary_between_scenes(tiny_scene):
    """The same class gets different materials in different scenes."""
    a, b = tiny_scene("FloorPlan1"), tiny_scene("FloorPlan21")

    def colours(scene, cls):
        iid = scene.instances_of(cls)[0].id
        return {scene.materials[p.material].color for p in scene.parts if p.instance == iid}

    assert colours(a, "Fridge") != colours(b, "Fridge")


def test_splits_follow_savn():
    cfg = load_config("paper", PARAMS)
    infos = scene_ids(cfg.scenes)
    assert len(infos) == 120
    for rt in ROOM_TYPES:
        mine = [i for i in infos if i.room_type == rt]
        assert [sum(i.split == s for i in mine) for s in ("train", "val", "test")] == [20, 5, 5]
    assert parse_scene_id("FloorPlan226").split == "test"
    assert parse_scene_id("FloorPlan221").split == "val"


def test_retries_are_recorded(monkeypatch, tiny_cfg):
    real = layout.build_room
    calls = {"n": 0}

    def flaky(room_type, rng, size_scale=1.0):
        calls["n"] += 1
        if calls["n"] == 1:
            raise layout.PlacementError("could not place the test fixture")
        return real(room_type, rng, size_scale)

    monkeypatch.setattr("pipeline.sim.scene.build_room", flaky)
    scene = generate_scene("FloorPlan402", tiny_cfg)
    assert scene.generation["attempts"] >= 2
    assert scene.generation["rejected"][0]["reason"] == "could not place the test fixture"


def test_no_layout_says_which_settings_help(monkeypatch, tiny_cfg):
    def never(room_type, rng, size_scale=1.0):
        raise layout.PlacementError("could not place the bed")

    monkeypatch.setattr("pipeline.sim.scene.build_room", never)
    cfg = dataclasses.replace(tiny_cfg, scenes=dataclasses.replace(tiny_cfg.scenes, max_attempts=3))
    with pytest.raises(
        RuntimeError, match=r"3 attempts.*place the bed.*scenes\.max_attempts \(now 3\)"
    ):
        generate_scene("FloorPlan302", cfg)


def test_bad_input_names_valid_choices(tiny_cfg, tiny_scene):
    with pytest.raises(UnknownSceneError, match="FloorPlan201..230"):
        parse_scene_id("FloorPlan999")
    with pytest.raises(UnknownSceneError):
        parse_scene_id("Kitchen1")
    with pytest.raises(ValueError, match="valid"):
        tiny_scene("FloorPlan401").target_visible("Television")
    with pytest.raises(ConfigError, match="valid"):
        load_config("huge", PARAMS)
    from pipeline.config import ScenesConfig

    with pytest.raises(ConfigError, match="kitchen"):
        ScenesConfig(room_types=("garage",))
