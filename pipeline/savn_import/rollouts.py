"""The release's images as the ``rollouts`` stage's output: ``OUT/rollouts/SPLIT/``, a LeRobot v3
dataset of the states that have an image (one episode per scene, frames in state order,
``action`` -1: a listing of states, not a trajectory), with ``meta/scenes`` and
``meta/rollouts.json`` as ``pipeline.rollouts.writer`` lays them out."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.constants import ACTION, OBS_RGB, OBS_STATE, SCENE_ID, STATE_KEY
from pipeline.outputs import writing_folder
from pipeline.provenance import provenance
from pipeline.savn_import.importer import (
    Release,
    read_release,
    release_dir,
    release_inputs_of,
    write_json,
)
from pipeline.savn_import.release import SavnFormatError, check_image, open_hdf5, problem
from pipeline.savn_import.scenes import ImportedScene

NO_ACTION = -1


def frame_features(height: int, width: int) -> dict:
    """LeRobot features of an imported frame: the release has RGB only (no depth, masks or
    object boxes), so only those of ``pipeline.rollouts.layout.features`` it can fill."""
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
    from pipeline.rollouts.layout import (
        FORMAT_VERSION,
        ROLLOUTS_META,
        SCENES_META,
        repo_id,
        task_text,
    )
    from pipeline.rollouts.recording import VIDEO_BACKEND, rgb_encoder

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
        ds, episodes, index = None, [], 0
        # LeRobot makes the dataset's folder itself and refuses one that exists.
        with writing_folder(final, create=False) as tmp:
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
            write_json(tmp / ROLLOUTS_META, meta)
        summary[split] = {
            "frames": index,
            "episodes": len(episodes),
            "scenes": [i.scene.id for i in scenes],
        }
    return summary


def rollouts_stage(cfg: PipelineConfig, store: Path, out: Path, overwrite: bool = False) -> dict:
    """``dvc repro rollouts``: the release's images as one LeRobot dataset per split."""
    return write_rollouts(read_release(release_dir(cfg), cfg), cfg, store, out, overwrite)
