"""One release scene -> this project's ``Scene`` (state graph, visibility, path lengths).

The release has no geometry: the scene gets no parts, materials or obstacles, its instances
are the objects of the visibility file (centre from the object id, a 10 cm box around it),
and ``cells`` marks the reachable grid points. What training reads (the next-state table, the
visibility of each target class, SAVN's optimal lengths) is complete.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.constants import (
    CLASSES,
    GRID_SIZE,
    LOOK_DOWN,
    LOOK_UP,
    MOVE_AHEAD,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    ROTATIONS,
    TARGETS,
    category_of,
)
from pipeline.savn_import.release import (
    FEATURES_FILE,
    GRAPH_FILE,
    IMAGES_FILE,
    open_hdf5,
    parse_object_id,
    parse_state_key,
    problem,
    read_graph,
    read_grid,
    read_visibility,
)
from pipeline.sim.graph import NUM_HOR, NUM_ROT, STEP, StateGraph
from pipeline.sim.layout import Instance
from pipeline.sim.scene import GENERATOR_VERSION, Scene, parse_scene_id, scene_config_fingerprint

SOURCE = "savn"
HALF_BOX = 0.05  # metres: the release gives object centres, not extents
STEP_CM = round(GRID_SIZE * 100)


@dataclass
class ImportedScene:
    scene: Scene
    folder: Path
    lookup: dict[tuple[int, int, int, int], int]
    """(x cm, z cm, rotation, horizon) -> state index."""
    report: dict = field(default_factory=dict)

    def state_of(self, path: Path | str, key: str) -> int:
        return lookup_state(self.scene.id, self.lookup, path, key)

    @property
    def features_path(self) -> Path:
        return self.folder / FEATURES_FILE

    @property
    def images_path(self) -> Path | None:
        p = self.folder / IMAGES_FILE
        return p if p.exists() else None


def lookup_state(scene_id: str, lookup: dict, path: Path | str, key: str) -> int:
    """The state index of a release key, or an error naming scene and file."""
    parsed = parse_state_key(scene_id, path, key)
    if parsed not in lookup:
        raise problem(scene_id, path, f"state {key!r} is not in {GRAPH_FILE}")
    return lookup[parsed]


def infer_action(a: tuple, b: tuple) -> int | None:
    """The one action taking state ``a`` to ``b`` ((x cm, z cm, rotation, horizon)), or None."""
    (xa, za, ra, ha), (xb, zb, rb, hb) = a, b
    if (xa, za) == (xb, zb):
        if ha == hb and rb == (ra + 45) % 360:
            return ROTATE_RIGHT
        if ha == hb and rb == (ra - 45) % 360:
            return ROTATE_LEFT
        if ra == rb and (ha, hb) == (0, 30):
            return LOOK_DOWN
        if ra == rb and (ha, hb) == (30, 0):
            return LOOK_UP
        return None
    dx, dz = STEP[ROTATIONS.index(ra)] * STEP_CM
    if (ra, ha) == (rb, hb) and (xb - xa, zb - za) == (dx, dz):
        return MOVE_AHEAD
    return None


def build_graph(
    scene_id: str, folder: Path
) -> tuple[StateGraph, dict[tuple[int, int, int, int], int]]:
    """``graph.json`` as a ``StateGraph``: positions sorted by (x, z), every position with all
    8 x 2 rotation-horizon states, each edge identified as the one action it stands for."""
    path = folder / GRAPH_FILE
    nodes, edges = read_graph(scene_id, folder)
    parsed = {n: parse_state_key(scene_id, path, n) for n in nodes}
    if not parsed:
        raise problem(scene_id, path, "the graph has no states")
    positions = sorted({(x, z) for x, z, _, _ in parsed.values()})
    pos_index = {p: k for k, p in enumerate(positions)}
    lookup = {}
    for x, z, r, h in parsed.values():
        lookup[(x, z, r, h)] = (pos_index[(x, z)] * NUM_ROT + ROTATIONS.index(r)) * NUM_HOR + (
            h // 30
        )
    n = len(positions) * NUM_ROT * NUM_HOR
    if len(lookup) != n:
        have: dict[tuple[int, int], int] = {}
        for x, z, _, _ in lookup:
            have[(x, z)] = have.get((x, z), 0) + 1
        (x, z), k = next((p, k) for p, k in have.items() if k != NUM_ROT * NUM_HOR)
        raise problem(
            scene_id, path,
            f"position x={x / 100:.2f}, z={z / 100:.2f} has {k} of the {NUM_ROT * NUM_HOR} "
            f"rotation x horizon states",
        )  # fmt: skip
    nxt = np.repeat(np.arange(n, dtype=np.int32)[:, None], 6, 1)
    for a, b in edges:
        pa, pb = parsed[a], parsed[b]
        action = infer_action(pa, pb)
        if action is None:
            raise problem(scene_id, path, f"edge {a} -> {b} is not one of SAVN's actions")
        s, t = lookup[pa], lookup[pb]
        if nxt[s, action] not in (s, t):
            raise problem(scene_id, path, f"state {a} has two successors for one action")
        nxt[s, action] = t
    xz = np.array(positions, np.float64).reshape(-1, 2) / 100.0
    return StateGraph(positions=xz + 0.0, next_state=nxt), lookup


def import_scene(
    scene_id: str, folder: Path, cfg: PipelineConfig, any_type: bool = False
) -> ImportedScene:
    """Read and check one scene folder (graph, grid, visibility, the HDF5 files' keys and
    shapes) and build its ``Scene``. Nothing is written. Objects of a type this project does not
    model are left out (counted in the report); an unknown type is an error unless
    ``any_type``."""
    info = parse_scene_id(scene_id)
    graph, lookup = build_graph(scene_id, folder)
    grid = read_grid(scene_id, folder)
    grid_cm = {(round(x * 100), round(z * 100)) for x, _, z in grid}
    missing = [
        p for p in map(tuple, np.round(graph.positions * 100).astype(int)) if p not in grid_cm
    ]
    if missing:
        x, z = missing[0]
        raise problem(
            scene_id,
            folder / "grid.json",
            f"{len(missing)} positions of {GRAPH_FILE} are not in it, e.g. x={x / 100:.2f}, z={z / 100:.2f}",
        )
    vis_map, vis_path = read_visibility(scene_id, folder)
    objects, skipped, unseen = [], {}, []
    for oid in sorted(vis_map):
        cls, centre = parse_object_id(scene_id, vis_path, oid, any_type)
        states = sorted({lookup_state(scene_id, lookup, vis_path, k) for k in vis_map[oid]})
        if cls not in CLASSES:
            skipped[cls] = skipped.get(cls, 0) + 1  # an AI2-THOR type this project does not model
            continue
        if cls in TARGETS[info.room_type] and not states:
            unseen.append(oid)  # a target never visible: no episode could be solved
            continue
        objects.append((oid, cls, centre, states))
    instances, visible = [], np.zeros((graph.num_states, len(objects) + 1), bool)
    for k, (_, cls, centre, states) in enumerate(objects, start=1):
        c = np.asarray(centre)
        instances.append(
            Instance(k, cls, category_of(cls), tuple(map(float, c)),
                     tuple(map(float, c - HALF_BOX)), tuple(map(float, c + HALF_BOX)))
        )  # fmt: skip
        visible[states, k] = True
    check_hdf5_keys(scene_id, lookup, folder)
    # One floor cell centred on each reachable point (the release has no floor plan).
    cells_at = np.round((graph.positions - graph.positions.min(0)) / GRID_SIZE).astype(int)
    cells = np.zeros(cells_at.max(0) + 1, bool)
    cells[cells_at[:, 0], cells_at[:, 1]] = True
    report = {
        "folder": folder.name,
        "visibility_file": vis_path.name,
        "images": (folder / IMAGES_FILE).exists(),
        "skipped_types": dict(sorted(skipped.items())),
        "targets_never_visible": unseen,
        "absent_targets": [t for t in TARGETS[info.room_type] if t not in {o[1] for o in objects}],
    }
    generation = {
        "attempts": 1,
        "rejected": [],
        "generator_version": GENERATOR_VERSION,
        "config_fingerprint": scene_config_fingerprint(cfg),
        "source": SOURCE,
        "savn": report,
    }
    scene = Scene(
        info, 0, cells, graph.positions.min(0) - GRID_SIZE / 2, [], [], instances, [], np.zeros(3),
        graph, visible, generation,
    )  # fmt: skip
    return ImportedScene(scene, folder, lookup, report)


def check_hdf5_keys(sid: str, lookup: dict, folder: Path) -> None:
    """Every key of the feature and image files is a state of the graph; shapes are checked
    per dataset header (no data read)."""
    from pipeline.savn_import.release import FEATURE_SHAPE

    for name, required in ((FEATURES_FILE, True), (IMAGES_FILE, False)):
        path = folder / name
        if not path.exists() and not required:
            continue
        with open_hdf5(sid, path) as f:
            for key in f:
                lookup_state(sid, lookup, path, key)
                shape = f[key].shape
                if name == FEATURES_FILE and shape not in (FEATURE_SHAPE, (1, *FEATURE_SHAPE)):
                    raise problem(
                        sid,
                        path,
                        f"state {key}: feature map of shape {shape}, expected {FEATURE_SHAPE}",
                    )
                if name == IMAGES_FILE and (len(shape) != 3 or shape[2] != 3):
                    raise problem(
                        sid, path, f"state {key}: image of shape {shape}, expected (H, W, 3)"
                    )
