"""Scenes on disk: one folder per scene (geometry, graph, visibility, path tables, SAVN files).

Writes go to a temporary folder renamed into place, so a reader never sees half a scene. A
stored scene records the fingerprint of the settings that made it; loading it under other
settings is refused rather than silently mixed.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.provenance import provenance
from pipeline.sim.geometry import Material, Part
from pipeline.sim.graph import StateGraph
from pipeline.sim.layout import Instance
from pipeline.sim.scene import Scene, generate_scene, parse_scene_id, scene_config_fingerprint

DEFAULT_STORE = Path("datasets/scenes")


class StaleSceneError(RuntimeError):
    pass


def save_scene(scene: Scene, root: Path, cfg: PipelineConfig) -> Path:
    final = Path(root) / scene.id
    tmp = final.with_name(final.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    np.savez_compressed(
        tmp / "tables.npz",
        cells=scene.cells,
        origin=scene.origin,
        light=scene.light,
        positions=scene.graph.positions,
        next_state=scene.graph.next_state,
        visible=scene.visible,
        **{f"optimal_{t}": d for t, d in scene.optimal.items()},
    )
    meta = {
        "info": asdict(scene.info),
        "seed": scene.seed,
        "generation": scene.generation,
        "parts": [asdict(p) for p in scene.parts],
        "materials": [asdict(m) for m in scene.materials],
        "instances": [asdict(i) | {"object_id": i.object_id} for i in scene.instances],
        "obstacles": scene.obstacles,
        "figures": scene.figures(),
        "provenance": provenance(cfg, stage="scenes"),
    }
    (tmp / "scene.json").write_text(json.dumps(meta))
    scene.export_savn(tmp / "savn")
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    return final


def load_scene(path: Path, cfg: PipelineConfig | None = None) -> Scene:
    path = Path(path)
    meta_path, tables_path = path / "scene.json", path / "tables.npz"
    for p in (meta_path, tables_path):
        if not p.exists():
            raise FileNotFoundError(
                f"{p} is missing: the scene folder is incomplete; re-run `dvc repro scenes`"
            )
    meta = json.loads(meta_path.read_text())
    if cfg is not None:
        want, have = scene_config_fingerprint(cfg), meta["generation"]["config_fingerprint"]
        if want != have:
            raise StaleSceneError(
                f"{path} was generated with other scene settings (fingerprint {have}, profile {cfg.profile!r} "
                f"wants {want}); re-run `dvc repro scenes` or `python -m pipeline generate --profile {cfg.profile}`"
            )
    t = np.load(tables_path)
    info = parse_scene_id(meta["info"]["id"])
    parts = [
        Part(
            **{
                **p,
                "size": tuple(p["size"]),
                "center": tuple(p["center"]),
                "rotation": tuple(p["rotation"]),
            }
        )
        for p in meta["parts"]
    ]
    materials = [
        Material(**{**m, "color": tuple(m["color"]), "color2": tuple(m["color2"])})
        for m in meta["materials"]
    ]
    instances = []
    for i in meta["instances"]:
        i = {k: v for k, v in i.items() if k != "object_id"}
        instances.append(
            Instance(
                **{
                    **i,
                    "center": tuple(i["center"]),
                    "aabb_min": tuple(i["aabb_min"]),
                    "aabb_max": tuple(i["aabb_max"]),
                }
            )
        )
    graph = StateGraph(positions=t["positions"], next_state=t["next_state"])
    scene = Scene(
        info,
        meta["seed"],
        t["cells"],
        t["origin"],
        parts,
        materials,
        instances,
        [tuple(o) for o in meta["obstacles"]],
        t["light"],
        graph,
        t["visible"],
        meta["generation"],
    )
    scene.__dict__["optimal"] = {
        k[len("optimal_") :]: t[k] for k in t.files if k.startswith("optimal_")
    }
    return scene


def get_scene(scene_id: str, cfg: PipelineConfig, store: Path | None = DEFAULT_STORE) -> Scene:
    """The stored scene when it is there and matches ``cfg``, else a freshly generated one."""
    parse_scene_id(scene_id)
    if store is not None and (Path(store) / scene_id / "scene.json").exists():
        try:
            return load_scene(Path(store) / scene_id, cfg)
        except StaleSceneError:
            pass
    return generate_scene(scene_id, cfg)
