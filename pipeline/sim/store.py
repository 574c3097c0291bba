"""Scenes on disk: one folder per scene (geometry, graph, visibility, path tables, SAVN files).

Writes go to a temporary folder renamed into place, so a reader never sees half a scene, and
the same scene gives the same bytes (no times in the files, fixed zip entry dates). A stored
scene records the fingerprint of the settings that made it; loading it under other settings is
refused rather than silently mixed, and a damaged file is refused by name.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from dataclasses import asdict
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.errors import UserError
from pipeline.outputs import clean_stale_temporaries, replace, temporary_path
from pipeline.provenance import provenance
from pipeline.sim.geometry import Material, Part
from pipeline.sim.graph import StateGraph
from pipeline.sim.layout import Instance
from pipeline.sim.scene import Scene, generate_scene, parse_scene_id, scene_config_fingerprint

DEFAULT_STORE = Path("datasets/scenes")


SCENE_FILES = ("scene.json", "tables.npz")
"""What :func:`load_scene` reads from a scene folder (``savn/`` is for SAVN's code only)."""


class StaleSceneError(UserError):
    """A stored scene was generated under other scene settings than the ones asked for."""


class DamagedSceneError(UserError):
    """A stored scene's file cannot be read (truncated, torn or edited)."""


def _mend(cfg: PipelineConfig | None) -> str:
    profile = f" --profile {cfg.profile}" if cfg is not None else ""
    return f"re-run `dvc repro scenes` (or `python -m pipeline generate{profile}`)"


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with a fixed entry date, so the same arrays give the same bytes
    (numpy stamps each entry with the current time)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, array in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue())


def save_scene(scene: Scene, root: Path, cfg: PipelineConfig) -> Path:
    final = Path(root) / scene.id
    clean_stale_temporaries(final)
    tmp = temporary_path(final)
    tmp.mkdir(parents=True)
    save_npz(
        tmp / "tables.npz",
        {
            "cells": scene.cells,
            "origin": scene.origin,
            "light": scene.light,
            "positions": scene.graph.positions,
            "next_state": scene.graph.next_state,
            "visible": scene.visible,
            **{f"optimal_{t}": d for t, d in scene.optimal.items()},
        },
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
    return replace(tmp, final)


def _read_tables(path: Path, scene_id: str, cfg: PipelineConfig | None) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as t:
            tables = {k: t[k] for k in t.files}
        missing = [k for k in TABLES if k not in tables]
        if missing:
            raise KeyError(f"no arrays {missing}")
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as e:
        raise DamagedSceneError(
            f"{path}: scene {scene_id}'s path tables cannot be read ({type(e).__name__}: {e}); "
            f"the file is truncated or damaged: {_mend(cfg)}"
        ) from None
    return tables


TABLES = ("cells", "origin", "light", "positions", "next_state", "visible")
"""Arrays every ``tables.npz`` holds, besides one ``optimal_TARGET`` per target."""


def load_scene(path: Path, cfg: PipelineConfig | None = None) -> Scene:
    path = Path(path)
    meta_path, tables_path = path / "scene.json", path / "tables.npz"
    for p in (meta_path, tables_path):
        if not p.exists():
            raise FileNotFoundError(
                f"{p} is missing: scene {path.name}'s folder is incomplete; {_mend(cfg)}"
            )
    try:
        meta = json.loads(meta_path.read_text())
        fingerprint = meta["generation"]["config_fingerprint"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as e:
        raise DamagedSceneError(
            f"{meta_path}: scene {path.name}'s description cannot be read "
            f"({type(e).__name__}: {e}); the file is torn or edited: {_mend(cfg)}"
        ) from None
    if cfg is not None:
        want, have = scene_config_fingerprint(cfg), fingerprint
        if want != have:
            raise StaleSceneError(
                f"{path} was generated with other scene settings (fingerprint {have}, profile {cfg.profile!r} "
                f"wants {want}); re-run `dvc repro scenes` or `python -m pipeline generate --profile {cfg.profile}`"
            )
    t = _read_tables(tables_path, path.name, cfg)
    try:
        return _scene_from(meta, t)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise DamagedSceneError(
            f"{meta_path}: scene {path.name}'s description does not match its format "
            f"({type(e).__name__}: {e}): {_mend(cfg)}"
        ) from None


def _scene_from(meta: dict, t: dict[str, np.ndarray]) -> Scene:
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
        k[len("optimal_") :]: v for k, v in t.items() if k.startswith("optimal_")
    }
    return scene


def get_scene(scene_id: str, cfg: PipelineConfig, store: Path | None = DEFAULT_STORE) -> Scene:
    """The stored scene, checked against ``cfg``; where there is no store at all (``None``, or
    no such folder: a test or a bench) a freshly generated one.

    A stored scene that is stale (made under other scene settings), damaged or incomplete, or
    missing from a store that exists, is refused, not regenerated: the store is a stage's
    output, and a stand-in generated behind DVC's back would be an output no stage declares."""
    parse_scene_id(scene_id)
    if cfg.scenes.source == "savn" and (store is None or not (Path(store) / scene_id).is_dir()):
        raise StaleSceneError(
            f"{scene_id} is not in the scene store {store} under these settings: scenes.source is "
            f"savn, so scenes are imported, not generated; re-run `dvc repro scenes`"
        )
    if store is None or not Path(store).is_dir():
        return generate_scene(scene_id, cfg)
    path = Path(store) / scene_id
    if not path.is_dir():
        raise StaleSceneError(
            f"{scene_id} is not in the scene store {store} (profile {cfg.profile!r}): {_mend(cfg)}"
        )
    return load_scene(path, cfg)
