"""Scenes on disk: a faithful round trip, and refusal of scenes made under other settings."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pipeline.sim.store import StaleSceneError, get_scene, load_scene, save_scene


def test_round_trip(tmp_path, tiny_scene, tiny_cfg):
    scene = tiny_scene("FloorPlan301")
    path = save_scene(scene, tmp_path, tiny_cfg)
    assert [p.name for p in tmp_path.iterdir()] == ["FloorPlan301"]  # no temporary left
    back = load_scene(path, tiny_cfg)
    assert back.parts == scene.parts and back.materials == scene.materials
    assert [i.object_id for i in back.instances] == [i.object_id for i in scene.instances]
    assert (back.graph.next_state == scene.graph.next_state).all()
    assert (back.visible == scene.visible).all()
    for t in scene.targets:
        assert (back.optimal[t] == scene.optimal[t]).all()
    pose = scene.graph.pose(17)
    a = scene.renderer(tiny_cfg.render).render(*pose)
    b = back.renderer(tiny_cfg.render).render(*pose)
    assert a.rgb.tobytes() == b.rgb.tobytes()
    meta = json.loads((path / "scene.json").read_text())
    assert meta["provenance"]["stage"] == "scenes" and "numpy" in meta["provenance"]["packages"]
    assert (path / "savn" / "graph.json").exists()


def test_stale_scene_is_refused(tmp_path, tiny_scene, tiny_cfg):
    save_scene(tiny_scene("FloorPlan401"), tmp_path, tiny_cfg)
    other = dataclasses.replace(
        tiny_cfg, scenes=dataclasses.replace(tiny_cfg.scenes, agent_radius=0.15)
    )
    with pytest.raises(StaleSceneError, match="dvc repro scenes"):
        load_scene(tmp_path / "FloorPlan401", other)


def test_incomplete_scene_folder_names_the_file(tmp_path, tiny_scene, tiny_cfg):
    path = save_scene(tiny_scene("FloorPlan401"), tmp_path, tiny_cfg)
    (path / "tables.npz").unlink()
    with pytest.raises(FileNotFoundError, match="tables.npz"):
        load_scene(path, tiny_cfg)


def test_get_scene_prefers_the_store(tmp_path, tiny_scene, tiny_cfg):
    scene = tiny_scene("FloorPlan1")
    save_scene(scene, tmp_path, tiny_cfg)
    got = get_scene("FloorPlan1", tiny_cfg, tmp_path)
    assert (
        got.generation
        == json.loads((tmp_path / "FloorPlan1" / "scene.json").read_text())["generation"]
    )
    assert np.array_equal(got.cells, scene.cells)


def test_get_scene_refuses_a_stale_scene(tmp_path, tiny_scene, tiny_cfg):
    """A scene stored under other scene settings is an error naming the stage, never silently
    regenerated (that would be an output DVC does not know of)."""
    from pipeline.sim.store import StaleSceneError

    save_scene(tiny_scene("FloorPlan1"), tmp_path, tiny_cfg)
    other = dataclasses.replace(
        tiny_cfg, scenes=dataclasses.replace(tiny_cfg.scenes, agent_radius=0.25)
    )
    with pytest.raises(StaleSceneError, match=r"dvc repro scenes"):
        get_scene("FloorPlan1", other, tmp_path)
    with pytest.raises(StaleSceneError, match=r"not in the scene store.*dvc repro scenes"):
        get_scene("FloorPlan2", tiny_cfg, tmp_path)
