"""Scenes: ids and splits, generation with retries, visibility, path tables, SAVN export."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import networkx as nx
import numpy as np

from pipeline.config import PipelineConfig, ScenesConfig, VisibilityConfig, dumps
from pipeline.constants import (
    ROOM_TYPES,
    SCENE_NUMBER_BASE,
    SCENES_PER_ROOM_TYPE,
    SPLIT_CAPACITY,
    SPLIT_FIRST_INDEX,
    TARGETS,
)
from pipeline.outputs import write_text
from pipeline.sim.geometry import Material, Part
from pipeline.sim.graph import StateGraph, build_graph, optimal_lengths
from pipeline.sim.layout import Instance, PlacementError, build_room
from pipeline.sim.render import Renderer

GENERATOR_VERSION = 2  # bump when the same seed would give a different scene

SAVN_FILES = ("graph.json", "grid.json", "visible_object_map.json")
"""What :meth:`Scene.export_savn` writes: the files SAVN's offline environment reads."""


class UnknownSceneError(ValueError):
    pass


@dataclass(frozen=True)
class SceneInfo:
    id: str
    room_type: str
    split: str
    index: int
    """1..30 within the room type, as in AI2-THOR's FloorPlan numbering."""


def parse_scene_id(scene_id: str) -> SceneInfo:
    """``FloorPlan{base + index}``: kitchens 1-30, living rooms 201-230, bedrooms 301-330,
    bathrooms 401-430; indices 1-20 are train, 21-25 val, 26-30 test (SAVN's split)."""
    valid = "FloorPlan1..30 (kitchen), FloorPlan201..230 (living_room), FloorPlan301..330 (bedroom), FloorPlan401..430 (bathroom)"
    if not scene_id.startswith("FloorPlan") or not scene_id[9:].isdigit():
        raise UnknownSceneError(f"unknown scene {scene_id!r}; valid ids: {valid}")
    number = int(scene_id[9:])
    for room_type, base in SCENE_NUMBER_BASE.items():
        index = number - base
        if 1 <= index <= SCENES_PER_ROOM_TYPE:
            split = next(
                s
                for s, first in SPLIT_FIRST_INDEX.items()
                if first <= index < first + SPLIT_CAPACITY[s]
            )
            return SceneInfo(scene_id, room_type, split, index)
    raise UnknownSceneError(f"unknown scene {scene_id!r}; valid ids: {valid}")


def scene_ids(cfg: ScenesConfig) -> list[SceneInfo]:
    """The scenes of a profile, by room type then split (the first n of each split)."""
    out = []
    for room_type in cfg.room_types:
        for split in ("train", "val", "test"):
            n = getattr(cfg, f"{split}_per_room_type")
            for k in range(n):
                index = SPLIT_FIRST_INDEX[split] + k
                out.append(parse_scene_id(f"FloorPlan{SCENE_NUMBER_BASE[room_type] + index}"))
    return out


def check_room_type(room_type: str) -> str:
    if room_type not in ROOM_TYPES:
        raise ValueError(f"unknown room type {room_type!r}; valid: {list(ROOM_TYPES)}")
    return room_type


@dataclass
class Scene:
    info: SceneInfo
    seed: int
    cells: np.ndarray
    origin: np.ndarray
    parts: list[Part]
    materials: list[Material]
    instances: list[Instance]
    obstacles: list[tuple[float, float, float, float]]
    light: np.ndarray
    graph: StateGraph
    visible: np.ndarray
    """(S, I + 1) bool: instance i is visible from state s (column 0 unused)."""
    generation: dict = field(default_factory=dict)

    @property
    def id(self) -> str:
        return self.info.id

    @property
    def room_type(self) -> str:
        return self.info.room_type

    @property
    def targets(self) -> tuple[str, ...]:
        return TARGETS[self.room_type]

    def renderer(self, render_cfg, appearance: int = 0, seed: int = 0) -> Renderer:
        """Its renderer; ``appearance`` > 0 renders one of its appearance samples."""
        return Renderer.for_scene(self, render_cfg, appearance, seed)

    def instances_of(self, cls: str) -> list[Instance]:
        return [i for i in self.instances if i.cls == cls]

    def target_visible(self, target: str) -> np.ndarray:
        """(S,) bool: some instance of ``target`` is visible."""
        if target not in self.targets:
            raise ValueError(
                f"{target!r} is not a target of a {self.room_type}; valid: {list(self.targets)}"
            )
        cols = [i.id for i in self.instances_of(target)]
        return self.visible[:, cols].any(1) if cols else np.zeros(self.graph.num_states, bool)

    @cached_property
    def optimal(self) -> dict[str, np.ndarray]:
        """Per target class, SAVN's optimal episode length from every state (-1: unreachable)."""
        return {
            t: optimal_lengths(self.graph.next_state, self.target_visible(t)) for t in self.targets
        }

    def visible_object_map(self) -> dict[str, list[str]]:
        keys = self.graph.keys()
        out = {}
        for inst in self.instances:
            if inst.category == "structure" and inst.cls not in ("Door", "Window"):
                continue
            states = np.nonzero(self.visible[:, inst.id])[0]
            out[inst.object_id] = [keys[s] for s in states]
        return out

    def figures(self) -> dict:
        area = float(self.cells.sum()) * 0.0625
        ext = np.array(self.cells.shape) * 0.25 - 0.5
        lengths = {}
        for t, d in self.optimal.items():
            ok = d[d > 0]
            lengths[t] = round(float(ok.mean()), 2) if len(ok) else None
        return {
            "id": self.id,
            "room_type": self.room_type,
            "split": self.info.split,
            "seed": self.seed,
            "attempts": self.generation.get("attempts"),
            "floor_area_m2": round(area, 2),
            "bounding_box_m": [round(float(e), 2) for e in ext],
            "positions": len(self.graph.positions),
            "states": self.graph.num_states,
            "edges": len(self.graph.edges()),
            "parts": len(self.parts),
            "objects": len([i for i in self.instances if i.category != "structure"]),
            "targets": {t: len(self.instances_of(t)) for t in self.targets},
            "mean_optimal_length": lengths,
        }

    # --- SAVN's files -----------------------------------------------------------------------

    def networkx_graph(self) -> nx.DiGraph:
        g = nx.DiGraph()
        keys = self.graph.keys()
        g.add_nodes_from(keys)
        g.add_edges_from((keys[s], keys[t], {"action": a}) for s, t, a in self.graph.edges())
        return g

    def export_savn(self, out_dir: Path) -> list[Path]:
        """``graph.json`` (networkx node-link data), ``grid.json`` and ``visible_object_map.json``."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        graph, grid, visible = SAVN_FILES
        files = {
            graph: nx.node_link_data(self.networkx_graph(), edges="links"),
            grid: [{"x": float(x), "y": 0.0, "z": float(z)} for x, z in self.graph.positions],
            visible: self.visible_object_map(),
        }
        return [write_text(out_dir / name, json.dumps(data)) for name, data in files.items()]


def scene_seed(base_seed: int, scene_id: str, attempt: int) -> int:
    h = hashlib.sha256(f"{GENERATOR_VERSION}:{base_seed}:{scene_id}:{attempt}".encode()).digest()
    return int.from_bytes(h[:8], "little")


def compute_visibility(
    renderer: Renderer, graph: StateGraph, n_instances: int, cfg: VisibilityConfig, batch: int = 64
) -> np.ndarray:
    """Instance visible from state: at least ``min_pixels`` pixels in view and the nearest of
    them within ``max_distance`` (ray length), measured on a ``resolution`` render."""
    res = cfg.resolution
    visible = np.zeros((graph.num_states, n_instances + 1), dtype=bool)
    for start in range(0, graph.num_states, batch):
        states = range(start, min(start + batch, graph.num_states))
        inst, length = renderer.cast_many([graph.pose(s) for s in states], res, res)
        visible[start : start + len(states)] = visibility_from_render(
            inst, length, n_instances, cfg
        )
    visible[:, 0] = False
    return visible


def visibility_from_render(
    inst: np.ndarray, length: np.ndarray, n_instances: int, cfg: VisibilityConfig
) -> np.ndarray:
    """(N, I + 1) visibility from per-pixel instance ids and ray lengths of N renders."""
    n = inst.shape[0]
    offs = (np.arange(n)[:, None] * (n_instances + 1) + inst.reshape(n, -1)).ravel()
    counts = np.bincount(offs, minlength=n * (n_instances + 1)).reshape(n, -1)
    near = np.bincount(
        offs[length.reshape(-1) <= cfg.max_distance], minlength=n * (n_instances + 1)
    ).reshape(n, -1)
    return (counts >= cfg.min_pixels) & (near > 0)


def generate_scene(scene_id: str, cfg: PipelineConfig) -> Scene:
    """Generate a scene deterministically from the profile's seed and the scene id.

    A layout in which something does not fit, or some target class is visible from no
    reachable state, is never emitted: the next seed is tried, and ``generation`` records each
    rejected attempt and why.
    """
    info = parse_scene_id(scene_id)
    sc = cfg.scenes
    rejected = []
    for attempt in range(sc.max_attempts):
        seed = scene_seed(sc.seed, scene_id, attempt)
        rng = np.random.default_rng(seed)
        try:
            room = build_room(info.room_type, rng, sc.size_scale)
        except PlacementError as e:
            rejected.append({"attempt": attempt, "seed": seed, "reason": str(e)})
            continue
        graph = build_graph(room.cells, room.origin, room.blocking, sc.agent_radius)
        if len(graph.positions) < 0.35 * room.cells.sum():
            rejected.append(
                {
                    "attempt": attempt,
                    "seed": seed,
                    "reason": f"only {len(graph.positions)} reachable positions",
                }
            )
            continue
        renderer = Renderer.for_scene(room, cfg.render)
        visible = compute_visibility(renderer, graph, len(room.instances), cfg.visibility)
        unseen = [
            t
            for t in TARGETS[info.room_type]
            if not visible[:, [i.id for i in room.instances if i.cls == t]].any()
        ]
        if unseen:
            rejected.append(
                {
                    "attempt": attempt,
                    "seed": seed,
                    "reason": f"not visible from any reachable state: {unseen}",
                }
            )
            continue
        generation = {
            "attempts": attempt + 1,
            "rejected": rejected,
            "generator_version": GENERATOR_VERSION,
            "config_fingerprint": scene_config_fingerprint(cfg),
        }
        return Scene(
            info,
            seed,
            room.cells,
            room.origin,
            room.parts,
            room.materials,
            room.instances,
            room.blocking,
            room.light,
            graph,
            visible,
            generation,
        )
    raise RuntimeError(
        f"{scene_id}: no valid layout in {sc.max_attempts} attempts; last reasons: "
        f"{[r['reason'] for r in rejected[-3:]]}. Small rooms reject more draws: raise "
        f"scenes.max_attempts (now {sc.max_attempts}) or scenes.size_scale "
        f"(now {sc.size_scale})"
    )


def scene_config_fingerprint(cfg: PipelineConfig) -> str:
    """What a generated scene depends on: the scene, render and visibility settings."""
    relevant = {
        "generator_version": GENERATOR_VERSION,
        "scenes": asdict(cfg.scenes),
        "camera": {"fov_deg": cfg.render.fov_deg, "camera_height": cfg.render.camera_height},
        "visibility": asdict(cfg.visibility),
    }
    relevant["scenes"].pop("train_per_room_type")
    relevant["scenes"].pop("val_per_room_type")
    relevant["scenes"].pop("test_per_room_type")
    return hashlib.sha256(dumps(relevant).encode()).hexdigest()[:16]
