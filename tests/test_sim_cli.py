"""The simulator's command line, as scripts use it."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import networkx as nx
import pytest

from pipeline.cli import main

PARAMS = str(Path(__file__).resolve().parents[1] / "params.yaml")


@pytest.fixture(autouse=True)
def _no_scene_store(tmp_path, monkeypatch):
    """Run where no datasets/scenes is (the repository's may hold another profile's scenes,
    which the commands refuse for tiny): scenes are generated."""
    monkeypatch.chdir(tmp_path)


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main([*argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_scenes_json(capsys):
    code, out, _ = run(capsys, "scenes", "--profile", "tiny", "--params", PARAMS, "--json")
    rows = json.loads(out)
    assert code == 0 and len(rows) == 12
    assert set(rows[0]) == {"id", "room_type", "split"}
    assert {r["room_type"] for r in rows} == {"kitchen", "living_room", "bedroom", "bathroom"}
    assert {r["split"] for r in rows} == {"train", "val", "test"}
    args = ("scenes", "--profile", "tiny", "--params", PARAMS, "--json", "--room-type", "bathroom")
    code, out, _ = run(capsys, *args, "--split", "val")
    assert json.loads(out) == [{"id": "FloorPlan421", "room_type": "bathroom", "split": "val"}]


def test_export_savn_reads_back(capsys, tmp_path, tiny_scene):
    code, out, _ = run(
        capsys,
        "export-savn",
        "FloorPlan401",
        str(tmp_path),
        "--profile",
        "tiny",
        "--params",
        PARAMS,
    )
    assert code == 0
    scene = tiny_scene("FloorPlan401")
    g = nx.node_link_graph(
        json.loads((tmp_path / "graph.json").read_text()), directed=True, edges="links"
    )
    assert g.number_of_nodes() == scene.graph.num_states
    assert g.number_of_edges() == len(scene.graph.edges())
    key = scene.graph.key(0)
    assert set(g.successors(key)) == {
        scene.graph.key(t) for t in scene.graph.next_state[0, :5] if t != 0
    }
    grid = json.loads((tmp_path / "grid.json").read_text())
    assert len(grid) == len(scene.graph.positions) and set(grid[0]) == {"x", "y", "z"}
    vis = json.loads((tmp_path / "visible_object_map.json").read_text())
    sink = next(k for k in vis if k.startswith("Sink|"))
    assert vis[sink] and all(k in g for k in vis[sink])


def test_render_and_topdown_write_pngs(capsys, tmp_path, tiny_scene):
    png = tmp_path / "r.png"
    code, out, _ = run(
        capsys,
        "render",
        "FloorPlan1",
        "--target",
        "Fridge",
        "--out",
        str(png),
        "--profile",
        "tiny",
        "--params",
        PARAMS,
    )
    assert code == 0 and "Fridge" in out
    img = cv2.imread(str(png))
    assert img.shape[1] == 3 * img.shape[0]  # RGB | depth | segmentation
    scene = tiny_scene("FloorPlan1")
    start = scene.graph.key(int((scene.optimal["Fridge"] > 4).argmax()))
    top = tmp_path / "t.png"
    code, out, _ = run(
        capsys,
        "topdown",
        "FloorPlan1",
        "--target",
        "Fridge",
        f"--path-from={start}",
        "--out",
        str(top),
        "--profile",
        "tiny",
        "--params",
        PARAMS,
    )
    assert code == 0 and top.stat().st_size > 10_000
    assert f"path of {scene.optimal['Fridge'][scene.graph.index(start)]} states" in out


def test_info_json(capsys):
    code, out, _ = run(
        capsys, "info", "FloorPlan301", "--json", "--profile", "tiny", "--params", PARAMS
    )
    fig = json.loads(out)
    assert code == 0 and fig["room_type"] == "bedroom" and fig["states"] == 16 * fig["positions"]
    assert set(fig["mean_optimal_length"]) == {"HousePlant", "Lamp", "Book", "AlarmClock"}


def test_bad_input_exits_2_with_choices(capsys):
    code, _, err = run(capsys, "info", "FloorPlan77", "--profile", "tiny", "--params", PARAMS)
    assert code == 2 and "valid ids" in err
    code, _, err = run(
        capsys,
        "render",
        "FloorPlan1",
        "--state",
        "9.99|9.99|0|0",
        "--profile",
        "tiny",
        "--params",
        PARAMS,
    )
    assert code == 2 and "rotation in" in err
    code, _, err = run(capsys, "scenes", "--profile", "nope", "--params", PARAMS)
    assert code == 2 and "tiny" in err
    code, _, err = run(capsys, "scenes", "--room-type", "garage", "--params", PARAMS)
    assert code == 2 and "living_room" in err


def test_episodes_follow_the_protocol(capsys, tmp_path, tiny_scene, tiny_cfg):
    from pipeline.sim.store import save_scene

    store = tmp_path / "scenes"
    test_ids = ("FloorPlan26", "FloorPlan226", "FloorPlan326", "FloorPlan426")
    for i in test_ids:
        save_scene(tiny_scene(i), store, tiny_cfg)
    out = tmp_path / "ep.jsonl"
    code, _, _ = run(
        capsys,
        "episodes",
        "--profile",
        "tiny",
        "--params",
        PARAMS,
        "--split",
        "test",
        "--out",
        str(out),
        "--scenes",
        str(store),
    )
    assert code == 0
    eps = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(eps) == 4 * 8
    # Deterministic: the same list again from the same scenes and seed.
    from pipeline.sim.episodes import sample_episodes

    scenes = [tiny_scene(i) for i in test_ids]
    assert [e.to_dict() for e in sample_episodes(scenes, 8, 0)] == eps
    for e in eps:
        scene = tiny_scene(e["scene_id"])
        s = scene.graph.index(e["start_key"])
        assert e["start_key"].endswith("|0")  # horizon 0
        assert scene.optimal[e["target"]][s] == e["optimal_length"] > 0
        assert e["hard"] == (e["optimal_length"] >= 5)
        assert e["target"] in scene.targets
