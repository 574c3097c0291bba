"""The import: release -> scene store, rollout datasets, rgb caches, episodes, GloVe table.

Everything is read and checked first (every scene's JSON files, the HDF5 files' keys and
shapes, the episode pickles), so bad input stops the import before anything is written. Then
each output is written in the format its own stage writes, so the later stages read it
unchanged:

- ``OUT/scenes/ID/``: ``pipeline.sim.store.save_scene`` (graph, visibility, optimal lengths),
  recorded under the profile's scene fingerprint so ``get_scene`` loads it;
- ``OUT/rollouts/SPLIT/``: a LeRobot v3 dataset of the states that have an image (one episode
  per scene, frames in state order, ``action`` -1: a listing of states, not a trajectory),
  with ``meta/scenes`` and ``meta/rollouts.json`` as ``pipeline.rollouts.writer`` lays them out;
- ``OUT/features/SPLIT/rgb/``: ``featurize.cache.write_cache`` of the release's feature maps,
  encoder ``savn_resnet18``, tied to the rollout split by its dataset fingerprint;
- ``OUT/scenes/savn_episodes_{val,test}.jsonl``: SAVN's episodes as ``Episode`` records;
- ``OUT/scenes/savn_glove_300d.json``: the targets' 300-d GloVe vectors, when the release has them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.constants import (
    ACTION,
    OBS_RGB,
    OBS_STATE,
    ROOM_TYPES,
    SCENE_ID,
    STATE_KEY,
    TARGET_CLASSES,
    TARGETS,
)
from pipeline.outputs import replace, write_text
from pipeline.protocol import is_hard
from pipeline.provenance import file_fingerprint, provenance
from pipeline.savn_import.release import (
    FEATURE_SHAPE,
    GLOVE_FILE,
    SavnFormatError,
    check_image,
    feature_map,
    find_offline_dir,
    find_optional,
    open_hdf5,
    problem,
    read_glove,
    scene_folder,
    scene_id_of,
)
from pipeline.savn_import.scenes import ImportedScene, import_scene
from pipeline.savn_import.switch import RGB_FROM_RELEASE, rgb_uses_release
from pipeline.savn_import.unpickle import load_episode_pickle
from pipeline.sim.episodes import Episode
from pipeline.sim.scene import scene_ids

EPISODE_SPLITS = ("val", "test")
NO_ACTION = -1
IMPORT_REPORT = "savn_import.json"
GLOVE_TABLE = "savn_glove_300d.json"


def episodes_file(store: Path, split: str) -> Path:
    """Where the imported SAVN episodes of ``split`` are kept in the scene store."""
    return Path(store) / f"savn_episodes_{split}.jsonl"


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
    _write_json(store / "manifest.json", manifest)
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


def frame_features(height: int, width: int) -> dict:
    """LeRobot features of an imported frame: the release has RGB only (no depth, masks or
    object boxes), so only those of ``pipeline.rollouts.writer.features`` it can fill."""
    return {
        OBS_RGB: {
            "dtype": "video",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        },
        OBS_STATE: {"dtype": "float32", "shape": (4,), "names": ["x", "z", "rotation", "horizon"]},
        ACTION: {"dtype": "int64", "shape": (1,), "names": ["action"]},
        STATE_KEY: {"dtype": "string", "shape": (1,), "names": None},
        SCENE_ID: {"dtype": "string", "shape": (1,), "names": None},
    }


def image_states(imported: ImportedScene) -> list[tuple[int, str]]:
    """(state, release key) of every image, in state order."""
    path = imported.images_path
    if path is None:
        return []
    with open_hdf5(imported.scene.id, path) as f:
        return sorted((imported.state_of(path, k), k) for k in f)


def write_rollouts(
    release: Release, cfg: PipelineConfig, store: Path, out: Path, overwrite: bool = False
) -> dict:
    """One LeRobot dataset per split (the states with images), with the scene metadata and
    ``meta/rollouts.json``; a split without any image gets the metadata only."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from pipeline.rollouts.config import rollouts_config
    from pipeline.rollouts.writer import (
        FORMAT_VERSION,
        ROLLOUTS_META,
        SCENES_META,
        VIDEO_BACKEND,
        repo_id,
        rgb_encoder,
        task_text,
    )

    rcfg = rollouts_config(cfg)
    out = Path(out)
    summary = {}
    for split in ("train", "val", "test"):
        scenes = release.split_scenes(split)
        if not scenes:
            continue
        final = out / split
        if final.exists() and not overwrite:
            raise SavnFormatError(f"{final} exists: pass --overwrite to replace it")
        plans = [(imp, image_states(imp)) for imp in scenes]
        shape = None
        tmp = final.with_name(f"{split}.{os.getpid()}.tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.parent.mkdir(parents=True, exist_ok=True)
        ds, episodes, index = None, [], 0
        try:
            for imp, states in plans:
                if not states:
                    continue
                sid = imp.scene.id
                with open_hdf5(sid, imp.images_path) as f:
                    for s, key in states:
                        img = check_image(sid, imp.images_path, key, np.asarray(f[key]))
                        if shape is None:
                            shape = img.shape
                            ds = LeRobotDataset.create(
                                repo_id(split), rcfg.fps, frame_features(*shape[:2]), root=tmp,
                                use_videos=True, video_backend=VIDEO_BACKEND,
                                streaming_encoding=True,
                                encoder_queue_maxsize=max(len(st) for _, st in plans) + 1,
                                rgb_encoder=rgb_encoder(rcfg),
                                encoder_threads=rcfg.encoder_threads or None,
                            )  # fmt: skip
                        elif img.shape != shape:
                            raise problem(
                                sid,
                                imp.images_path,
                                f"state {key}: image of shape {img.shape}, the split's others are {shape}",
                            )
                        ds.add_frame({
                            OBS_RGB: img,
                            OBS_STATE: np.array(imp.scene.graph.pose(s), np.float32),
                            ACTION: np.array([NO_ACTION], np.int64),
                            STATE_KEY: imp.scene.graph.key(s),
                            SCENE_ID: sid,
                            "task": task_text(imp.scene.room_type),
                        })  # fmt: skip
                ds.save_episode()
                episodes.append({
                    "episode_index": len(episodes), "scene_id": sid,
                    "room_type": imp.scene.room_type, "number": 0, "policy": "savn_images",
                    "start_key": imp.scene.graph.key(states[0][0]), "length": len(states),
                    "from_index": index, "to_index": index + len(states),
                })  # fmt: skip
                index += len(states)
            if ds is not None:
                ds.finalize()
            tmp.mkdir(parents=True, exist_ok=True)
            for imp in scenes:
                shutil.copytree(Path(store) / imp.scene.id, tmp / SCENES_META / imp.scene.id)
            h, w = (shape or (0, 0, 3))[:2]
            meta = {
                "format_version": FORMAT_VERSION,
                "repo_id": repo_id(split),
                "split": split,
                "total_frames": index,
                "scenes": {imp.scene.id: {"room_type": imp.scene.room_type} for imp in scenes},
                "episodes": episodes,
                "rollouts": {**dataclasses.asdict(rcfg), "policy": "savn_images"},
                "render": {"width": int(w), "height": int(h)},
                "source": "savn",
                "features_missing": ["observation.depth", "observation.semantic",
                                     "observation.instance", "observation.objects"],
                "provenance": provenance(cfg, stage="rollouts", inputs=release_inputs_of(scenes)),
            }  # fmt: skip
            _write_json(tmp / ROLLOUTS_META, meta)
            replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        summary[split] = {
            "frames": index,
            "episodes": len(episodes),
            "scenes": [i.scene.id for i in scenes],
        }
    return summary


def release_inputs_of(scenes: list[ImportedScene]) -> dict[str, str]:
    out = {}
    for imp in scenes:
        for p in (imp.features_path, imp.images_path):
            if p is not None and p.exists():
                out[str(p)] = file_fingerprint(p)
    return out


def savn_rgb_config(cfg: PipelineConfig) -> PipelineConfig:
    """``cfg`` with ``featurize.rgb`` naming the release's maps (encoder ``savn_resnet18``,
    weights ``savn_release``; its other keys kept): what the imported rgb caches are made
    under, whatever the profile's rgb encoder is."""
    sections = dict(cfg.sections)
    fsec = dict(sections.get("featurize", {}))
    fsec["rgb"] = {**dict(fsec.get("rgb", {})), **RGB_FROM_RELEASE}
    sections["featurize"] = fsec
    return dataclasses.replace(cfg, sections=sections)


def write_rgb_caches(release: Release, cfg: PipelineConfig, rollouts: Path, features: Path) -> dict:
    """The rgb cache of every split from ``resnet18_featuremap.hdf5``, with the metadata
    ``featurize.stage.expected_for`` asks of a ``savn_resnet18`` cache of the imported rollout
    split, so training accepts it once ``featurize.rgb`` names that encoder."""
    from featurize.cache import write_cache
    from featurize.config import featurize_config
    from featurize.stage import cache_path, expected_for

    savn_cfg = savn_rgb_config(cfg)
    dtype = np.float16 if featurize_config(savn_cfg).dtype == "float16" else np.float32
    summary = {}
    for split in ("train", "val", "test"):
        scenes = sorted(release.split_scenes(split), key=lambda i: i.scene.id)
        if not scenes:
            continue
        plan, index = [], {}  # (scene, state, key) of every row, in (scene, state) order
        for imp in scenes:
            sid, path = imp.scene.id, imp.features_path
            index[sid] = [-1] * imp.scene.graph.num_states
            with open_hdf5(sid, path) as f:
                for s, key in sorted((imp.state_of(path, k), k) for k in f):
                    index[sid][s] = len(plan)
                    plan.append((imp, s, key))
        # Filled row by row on disk: a split of the full release is gigabytes of maps.
        cache = cache_path(features, split, "rgb")
        cache.parent.mkdir(parents=True, exist_ok=True)
        staging = cache.with_name(f"{cache.name}.import-{os.getpid()}.npy")
        shape = (len(plan), *FEATURE_SHAPE)
        maps = (
            np.lib.format.open_memmap(staging, "w+", dtype, shape)
            if plan
            else np.zeros(shape, dtype)
        )
        try:
            for imp in scenes:
                sid, path = imp.scene.id, imp.features_path
                with open_hdf5(sid, path) as f:
                    for s in np.nonzero(np.asarray(index[sid]) >= 0)[0]:
                        row = index[sid][s]
                        key = plan[row][2]
                        a = feature_map(sid, path, key, f[key][()])
                        if not np.isfinite(a).all():
                            raise problem(sid, path, f"state {key}: NaN or Inf in the feature map")
                        maps[row] = a
            meta = {
                **expected_for(savn_cfg, "rgb", split, rollouts),
                "split": split,
                "items": [[imp.scene.id, int(s)] for imp, s, _ in plan],
                "state_keys": [imp.scene.graph.key(s) for imp, s, _ in plan],
                "computed_by": "SAVN's release (resnet18_featuremap.hdf5), not this pipeline",
                "provenance": provenance(cfg, stage="featurize", inputs=release_inputs_of(scenes)),
            }
            path = write_cache(cache, {"features": maps}, index, meta)
        finally:
            del maps
            staging.unlink(missing_ok=True)
        summary[split] = {"path": str(path), "rows": len(plan)}
    return summary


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


def read_episode_list(path: Path, scenes: list) -> list[Episode]:
    """Imported episodes of the given scenes (``pipeline.sim.episodes.Episode``), checked
    against them: the evaluation list instead of the seeded sample."""
    by_id = {s.id: s for s in scenes}
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        e = Episode(**json.loads(line))
        scene = by_id.get(e.scene_id)
        if scene is None:
            continue
        if scene.graph.key(e.start_state) != e.start_key:
            raise SavnFormatError(
                f"{path}: line {n}: start {e.start_key} is not state {e.start_state} of {e.scene_id}; re-run the import"
            )
        out.append(e)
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
        _write_json(store / GLOVE_TABLE, table)
        glove = {"path": str(store / GLOVE_TABLE), "classes": sorted(release.glove)}
    report = {
        "source": str(release.offline_dir),
        "scenes": {sid: imp.report for sid, imp in release.scenes.items()},
        "episodes": episodes,
        "glove": glove,
        "featurize_rgb_matches": rgb_uses_release(cfg),
        "not_in_release": ["depth", "segmentation", "instance masks", "object boxes"],
    }
    _write_json(store / IMPORT_REPORT, report)
    return report


def release_episodes(cfg: PipelineConfig, split: str, store: Path) -> tuple[list, list[Episode]]:
    """The scenes and SAVN's episodes of ``split`` from an imported store: the evaluation list
    when ``scenes.source`` is ``savn`` (the scenes are those of the episodes, whatever split
    this project's numbering gives them)."""
    from pipeline.sim.store import load_scene

    path = episodes_file(store, split)
    if split not in EPISODE_SPLITS or not path.exists():
        raise SavnFormatError(
            f"{path} not found: SAVN's release has val and test episodes; run "
            f"`dvc repro scenes` (scenes.source: savn) or `python -m pipeline import-savn SRC`"
        )
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    ids = sorted({r["scene_id"] for r in rows})
    missing = [sid for sid in ids if not (Path(store) / sid).is_dir()]
    if missing:
        raise SavnFormatError(f"{path}: scenes {missing} are not in {store}; re-run the import")
    scenes = [load_scene(Path(store) / sid, cfg) for sid in ids]
    return scenes, read_episode_list(path, scenes)


def run_import(
    src: Path,
    cfg: PipelineConfig,
    out: Path = Path("datasets"),
    episodes_dir: Path | None = None,
    overwrite: bool = False,
    any_type: bool = False,
) -> dict:
    """The whole import (see the module docstring): ``OUT/scenes``, ``OUT/rollouts``,
    ``OUT/features/SPLIT/rgb``. Returns the report (also in ``OUT/scenes/savn_import.json``)."""
    release = read_release(src, cfg, episodes_dir, any_type)
    out = Path(out)
    store = out / "scenes"
    print(f"read {len(release.scenes)} scenes from {release.offline_dir}", file=sys.stderr)
    report = write_scene_store(release, cfg, store)
    report["rollouts"] = write_rollouts(release, cfg, store, out / "rollouts", overwrite)
    report["rgb_caches"] = write_rgb_caches(release, cfg, out / "rollouts", out / "features")
    _write_json(store / IMPORT_REPORT, report)
    return report


# --- The DVC stages, when ``scenes.source`` is ``savn`` -------------------------------------------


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


def rollouts_stage(cfg: PipelineConfig, store: Path, out: Path, overwrite: bool = False) -> dict:
    """``dvc repro rollouts``: the release's images as one LeRobot dataset per split."""
    return write_rollouts(read_release(release_dir(cfg), cfg), cfg, store, out, overwrite)


def rgb_stage(cfg: PipelineConfig, rollouts: Path, features: Path) -> list[Path]:
    """``dvc repro featurize@rgb``: the release's feature maps as the rgb caches."""
    caches = write_rgb_caches(read_release(release_dir(cfg), cfg), cfg, rollouts, features)
    return [Path(c["path"]) for c in caches.values()]


def _write_json(path: Path, data) -> None:
    write_text(path, json.dumps(data, indent=1))
