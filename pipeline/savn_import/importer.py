"""The release read and checked, and its scenes, episodes and GloVe table written to the scene
store (the ``scenes`` stage's output when ``scenes.source`` is ``savn``).

Everything is read and checked first (every scene's JSON files, the HDF5 files' keys and
shapes, the episode pickles), so bad input stops the import before anything is written. The
store is written as ``pipeline.sim.store.save_scene`` writes it, recorded under the profile's
scene fingerprint so ``get_scene`` loads it, with ``savn_episodes_{val,test}.jsonl`` (SAVN's
episodes as ``Episode`` records) and ``savn_glove_300d.json`` (the targets' 300-d GloVe vectors,
when the release has them). The rollout datasets and rgb caches are written by
``pipeline.savn_import.rollouts`` and ``pipeline.savn_import.features``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.constants import ROOM_TYPES, TARGET_CLASSES, TARGETS
from pipeline.outputs import write_text
from pipeline.protocol import is_hard
from pipeline.provenance import file_fingerprint, provenance
from pipeline.savn_import.layout import EPISODE_SPLITS, GLOVE_TABLE, IMPORT_REPORT, episodes_file
from pipeline.savn_import.release import (
    GLOVE_FILE,
    SavnFormatError,
    find_offline_dir,
    find_optional,
    read_glove,
    scene_folder,
    scene_id_of,
)
from pipeline.savn_import.scenes import ImportedScene, import_scene
from pipeline.savn_import.switch import rgb_uses_release
from pipeline.savn_import.unpickle import load_episode_pickle
from pipeline.sim.episodes import Episode
from pipeline.sim.scene import scene_ids


@dataclass
class Release:
    src: Path
    offline_dir: Path
    scenes: dict[str, ImportedScene]
    episodes: dict[str, list[Episode]] = field(default_factory=dict)
    episode_files: dict[str, str] = field(default_factory=dict)
    dropped_episodes: dict[str, int] = field(default_factory=dict)
    task_data_differs: dict[str, int] = field(default_factory=dict)
    """Episodes whose ``task_data`` is not every imported instance of the target class (SAVN
    judges success on those ids, this pipeline on the class)."""
    other_split_scenes: dict[str, dict[str, str]] = field(default_factory=dict)
    """Per episode split, the scenes of its episodes that this project's numbering puts in
    another split (scene -> that split)."""
    glove: dict[str, np.ndarray] = field(default_factory=dict)
    glove_path: Path | None = None

    def split_scenes(self, split: str) -> list[ImportedScene]:
        """The scenes of ``split`` (this project's numbering), and those of SAVN's episodes of
        ``split``: SAVN's pickles put val in FloorPlan21, 23, ... 29 and test in 22, 24, ... 30
        (of each room type), so a split's datasets and caches hold both."""
        ids = {sid for sid, s in self.scenes.items() if s.scene.info.split == split}
        ids |= {e.scene_id for e in self.episodes.get(split, [])}
        return [self.scenes[sid] for sid in sorted(ids)]


def read_release(
    src: Path, cfg: PipelineConfig, episodes_dir: Path | None = None, any_type: bool = False
) -> Release:
    """Read and check the profile's scenes, SAVN's episodes and the GloVe map (no writing)."""
    src = Path(src)
    offline = find_offline_dir(src)
    scenes = {}
    for info in scene_ids(cfg.scenes):
        folder = scene_folder(offline, info.id)
        scenes[info.id] = import_scene(info.id, folder, cfg, any_type)
    release = Release(src, offline, scenes)
    split_dir = Path(episodes_dir) if episodes_dir else find_optional(src, "test_val_split")
    if split_dir is not None:
        read_episodes(release, split_dir, cfg)
    glove = find_optional(src, f"thor_glove/{GLOVE_FILE}")
    if glove is not None:
        release.glove, release.glove_path = read_glove(glove, TARGET_CLASSES), glove
    return release


def read_episodes(release: Release, split_dir: Path, cfg: PipelineConfig) -> None:
    """SAVN's val and test episodes of the profile's room types, as ``Episode`` records with
    optimal lengths from the imported graphs. Episodes in scenes the profile does not import
    are dropped (counted); anything inconsistent is an error naming pickle and episode."""
    for split in EPISODE_SPLITS:
        episodes, dropped = [], 0
        for room_type in (t for t in ROOM_TYPES if t in cfg.scenes.room_types):
            path = Path(split_dir) / f"{room_type}_{split}.pkl"
            if not path.exists():
                raise SavnFormatError(
                    f"{path}: file is missing (SAVN's {split} episodes of {room_type})"
                )
            release.episode_files[str(path)] = file_fingerprint(path)
            for k, ep in enumerate(load_episode_pickle(path)):
                sid = scene_id_of(ep["scene"])
                where = f"{path}: episode {k} ({sid})"
                if sid not in release.scenes:
                    dropped += 1
                    continue
                imported = release.scenes[sid]
                scene = imported.scene
                if scene.room_type != room_type:
                    raise SavnFormatError(f"{where}: a {scene.room_type} in the {room_type} file")
                if scene.info.split != split:
                    other = release.other_split_scenes.setdefault(split, {})
                    other[sid] = scene.info.split
                target = ep["goal_object_type"]
                if target not in TARGETS[room_type]:
                    raise SavnFormatError(
                        f"{where}: {target!r} is not a {room_type} target; valid: {list(TARGETS[room_type])}"
                    )
                st = ep["state"]
                key = f"{st.x:.2f}|{st.z:.2f}|{round(st.rotation):d}|{round(st.horizon):d}"
                s = imported.state_of(path, key)
                instances = {i.object_id for i in scene.instances_of(target)}
                if set(ep["task_data"]) != instances:
                    release.task_data_differs[split] = release.task_data_differs.get(split, 0) + 1
                length = int(scene.optimal[target][s])
                if length < 1:
                    raise SavnFormatError(
                        f"{where}: {target} is visible from no state reachable from {key}"
                    )
                episodes.append(
                    Episode(f"{room_type}-{len([e for e in episodes if e.room_type == room_type]):04d}",
                            sid, room_type, target, scene.graph.key(s), s, length,
                            is_hard(length))
                )  # fmt: skip
        release.episodes[split], release.dropped_episodes[split] = episodes, dropped


# --- Writing -------------------------------------------------------------------------------------


def write_scenes(release: Release, cfg: PipelineConfig, store: Path) -> list[dict]:
    from pipeline.sim.store import save_scene

    store = Path(store)
    store.mkdir(parents=True, exist_ok=True)
    figures = []
    for imported in release.scenes.values():
        save_scene(imported.scene, store, cfg)
        figures.append(imported.scene.figures())
    manifest = {
        "scenes": figures,
        "source": "savn",
        "provenance": provenance(cfg, stage="scenes", inputs=release_inputs(release)),
    }
    write_json(store / "manifest.json", manifest)
    return figures


def release_inputs(release: Release) -> dict[str, str]:
    """Fingerprints of every release file the import read."""
    out = {}
    for imported in release.scenes.values():
        for f in sorted(imported.folder.iterdir()):
            if f.is_file():
                out[str(f)] = file_fingerprint(f)
    out.update(release.episode_files)
    if release.glove_path is not None:
        out[str(release.glove_path)] = file_fingerprint(release.glove_path)
    return out


def release_inputs_of(scenes: list[ImportedScene]) -> dict[str, str]:
    out = {}
    for imp in scenes:
        for p in (imp.features_path, imp.images_path):
            if p is not None and p.exists():
                out[str(p)] = file_fingerprint(p)
    return out


def write_episodes(release: Release, store: Path) -> dict:
    out = {}
    for split, episodes in release.episodes.items():
        path = episodes_file(store, split)
        write_text(path, "".join(json.dumps(e.to_dict()) + "\n" for e in episodes))
        out[split] = {"path": str(path), "episodes": len(episodes),
                      "hard": sum(e.hard for e in episodes),
                      "dropped_outside_profile": release.dropped_episodes.get(split, 0),
                      "task_data_not_all_instances": release.task_data_differs.get(split, 0),
                      "scenes_numbered_in_another_split": release.other_split_scenes.get(split, {})}  # fmt: skip
    return out


def write_scene_store(release: Release, cfg: PipelineConfig, store: Path) -> dict:
    """Scenes, SAVN's episodes and the GloVe table into the scene store (the ``scenes``
    stage's output), with the import report."""
    store = Path(store)
    write_scenes(release, cfg, store)
    episodes = write_episodes(release, store)
    glove = None
    if release.glove:
        table = {c: [float(x) for x in v] for c, v in release.glove.items()}
        write_json(store / GLOVE_TABLE, table)
        glove = {"path": str(store / GLOVE_TABLE), "classes": sorted(release.glove)}
    report = {
        "source": str(release.offline_dir),
        "scenes": {sid: imp.report for sid, imp in release.scenes.items()},
        "episodes": episodes,
        "glove": glove,
        "featurize_rgb_matches": rgb_uses_release(cfg),
        "not_in_release": ["depth", "segmentation", "instance masks", "object boxes"],
    }
    write_json(store / IMPORT_REPORT, report)
    return report


def release_dir(cfg: PipelineConfig) -> Path:
    src = getattr(cfg.scenes, "savn_dir", "")
    if not src:
        raise SavnFormatError(
            "SAVN's release is asked for (scenes.source: savn, or featurize.rgb weights: "
            "savn_release) but scenes.savn_dir is empty: set it to SAVN's checkout or its data/ "
            "folder (thor_offline_data, thor_glove, test_val_split)"
        )
    return Path(src)


def scenes_stage(cfg: PipelineConfig, store: Path) -> dict:
    """``dvc repro scenes``: the release's scenes (and episodes, GloVe) into the store."""
    return write_scene_store(read_release(release_dir(cfg), cfg), cfg, store)


def write_json(path: Path, data) -> None:
    write_text(path, json.dumps(data, indent=1))
