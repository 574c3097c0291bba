"""Render exploration rollouts and record them as LeRobot v3 datasets, one per split.

Lifecycle: plan every episode from the stored scene graphs (cheap, in this process), render
fixed chunks of frames in worker processes, and write them here in plan order, so the data do
not depend on the number of workers. Everything goes to a temporary folder renamed into place
at the end: an interrupted run leaves nothing a later stage can take for a finished dataset.

Layout of ``OUT/SPLIT/`` (a LeRobot dataset): LeRobot's own ``meta/``, ``data/``, ``videos/``,
plus ``meta/scenes/ID/`` (copies of the scene folders: graph, grid, visibility map, objects)
and ``meta/rollouts.json`` (episodes, settings, provenance), written last.

Same inputs, same bytes: depth is a parquet column of whole millimetres (exact, no codec), and
the only video (RGB, SVT-AV1) is encoded the same way on every run, so DVC sees no change when
nothing changed. One run per output at a time (a lock beside it); what a killed run left
(``OUT.PID.tmp``) is removed by the next one.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import shutil
import sys
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.config import ConfigError, PipelineConfig, RenderConfig
from pipeline.constants import (
    ACTION,
    CLASS_INDEX,
    OBS_DEPTH,
    OBS_INSTANCE,
    OBS_OBJECTS,
    OBS_RGB,
    OBS_SEMANTIC,
    OBS_STATE,
    SCENE_ID,
    STATE_KEY,
)
from pipeline.outputs import (
    clean_stale_temporaries,
    output_lock,
    replace,
    temporary_path,
    write_text,
)
from pipeline.provenance import file_fingerprint, provenance
from pipeline.rollouts.config import RolloutsConfig
from pipeline.rollouts.policies import POLICIES, start_state, states_of
from pipeline.sim.scene import scene_ids
from pipeline.sim.store import load_scene

DEFAULT_OUT = Path("datasets/rollouts")
ROLLOUTS_META = "meta/rollouts.json"
SCENES_META = "meta/scenes"
FORMAT_VERSION = 2
"""2: depth as a uint16 millimetre column (1: a 12-bit log-quantised HEVC video)."""
DEPTH_MM_MAX = np.iinfo(np.uint16).max


class DatasetExistsError(ValueError):
    """The output is there already and the run was not asked to replace it."""


def repo_id(split: str) -> str:
    return f"mvv-in/rollouts-{split}"


def object_key(field: str) -> str:
    return f"{OBS_OBJECTS}.{field}"


def features(render: RenderConfig, max_objects: int) -> dict:
    """LeRobot features of one frame."""
    h, w, k = render.height, render.width, max_objects
    hwc = ["height", "width", "channels"]
    return {
        OBS_RGB: {"dtype": "video", "shape": (h, w, 3), "names": hwc},
        # Whole millimetres in parquet: exact and the same bytes on every run. LeRobot's depth
        # video (12-bit log codes in lossless HEVC) decoded a few pixels wrong at small frame
        # sizes, differently from run to run, and x265's bitstream varied between runs.
        OBS_DEPTH: {"dtype": "uint16", "shape": (h, w), "names": ["height", "width"]},
        # Masks as numeric arrays: parquet keeps them exact, a video would not (lossy codec).
        OBS_SEMANTIC: {"dtype": "uint8", "shape": (h, w), "names": ["height", "width"]},
        OBS_INSTANCE: {"dtype": "uint16", "shape": (h, w), "names": ["height", "width"]},
        OBS_STATE: {"dtype": "float32", "shape": (4,), "names": ["x", "z", "rotation", "horizon"]},
        ACTION: {"dtype": "int64", "shape": (1,), "names": ["action"]},
        STATE_KEY: {"dtype": "string", "shape": (1,), "names": None},
        SCENE_ID: {"dtype": "string", "shape": (1,), "names": None},
        object_key("count"): {"dtype": "int32", "shape": (1,), "names": None},
        object_key("instance"): {"dtype": "int32", "shape": (k,), "names": None},
        object_key("class"): {"dtype": "int32", "shape": (k,), "names": None},
        object_key("box"): {"dtype": "int32", "shape": (k, 4), "names": ["slot", "x0y0x1y1"]},
        object_key("pixels"): {"dtype": "int32", "shape": (k,), "names": None},
        object_key("distance"): {"dtype": "float32", "shape": (k,), "names": None},
        # SAVN visibility of the instance from this state (in view and within 1 m).
        object_key("visible"): {"dtype": "uint8", "shape": (k,), "names": None},
    }


@dataclass(frozen=True)
class EpisodePlan:
    split: str
    scene_id: str
    room_type: str
    scene_dir: str
    number: int
    """Episode number within the scene."""
    actions: tuple[int, ...]
    states: tuple[int, ...]
    start_key: str


def scene_rng(seed: int, scene_id: str) -> np.random.Generator:
    # crc32, not hash(): Python salts str hashes per process.
    return np.random.default_rng([seed, zlib.crc32(scene_id.encode())])


def selected_scenes(cfg: PipelineConfig, rcfg: RolloutsConfig):
    infos = [s for s in scene_ids(cfg.scenes) if s.split in rcfg.splits]
    if rcfg.scenes:
        known = {s.id for s in infos}
        bad = [s for s in rcfg.scenes if s not in known]
        if bad:
            raise ConfigError(
                f"rollouts.scenes: {bad} are not scenes of profile {cfg.profile!r} in splits "
                f"{list(rcfg.splits)}; valid: {sorted(known)}"
            )
        infos = [s for s in infos if s.id in rcfg.scenes]
    return infos


def plan_episodes(cfg: PipelineConfig, rcfg: RolloutsConfig, store: Path) -> list[EpisodePlan]:
    """Every episode of the run, in the order it is written (split, scene, episode)."""
    fn = POLICIES[rcfg.policy]
    plans = []
    infos = selected_scenes(cfg, rcfg)
    for split in rcfg.splits:
        for info in (i for i in infos if i.split == split):
            scene_dir = Path(store) / info.id
            scene = load_scene(scene_dir, cfg)
            if len(scene.instances) > rcfg.max_objects:
                raise ConfigError(
                    f"{info.id} has {len(scene.instances)} instances, more than "
                    f"rollouts.max_objects={rcfg.max_objects}: raise it"
                )
            rng = scene_rng(rcfg.seed, info.id)
            for number in range(rcfg.episodes_per_scene):
                start = start_state(scene.graph, rng)
                actions = fn(scene.graph, start, rng, rcfg)
                states = states_of(scene.graph, start, actions)
                plans.append(
                    EpisodePlan(
                        split, info.id, info.room_type, str(scene_dir), number,
                        tuple(actions), tuple(states), scene.graph.key(start),
                    )
                )  # fmt: skip
    return plans


# --- Rendering (runs in worker processes) ------------------------------------------------------

_WORKER_SCENES: dict[str, tuple] = {}


def _scene_and_renderer(scene_dir: str, render: RenderConfig):
    # The Embree scene cannot be pickled, so each worker builds its own and keeps it.
    key = f"{scene_dir}|{render}"
    if key not in _WORKER_SCENES:
        _WORKER_SCENES.clear()
        scene = load_scene(Path(scene_dir))
        _WORKER_SCENES[key] = (scene, scene.renderer(render))
    return _WORKER_SCENES[key]


def render_frames(job: tuple) -> list[dict]:
    """Frames of one chunk of an episode, as LeRobot ``add_frame`` values (without the task)."""
    scene_dir, render, max_objects, states, actions = job
    scene, renderer = _scene_and_renderer(scene_dir, render)
    classes = np.array([CLASS_INDEX[i.cls] for i in scene.instances], np.int32)
    out = []
    for s, a in zip(states, actions, strict=True):
        pose = scene.graph.pose(s)
        f = renderer.render(*pose)
        n = len(f.box_instances)
        inst = np.full(max_objects, -1, np.int32)
        cls = np.full(max_objects, -1, np.int32)
        box = np.full((max_objects, 4), -1, np.int32)
        pix = np.zeros(max_objects, np.int32)
        dist = np.full(max_objects, -1.0, np.float32)
        vis = np.zeros(max_objects, np.uint8)
        ids = f.box_instances.astype(np.int64)
        inst[:n], cls[:n], box[:n] = ids, classes[ids - 1], f.boxes
        pix[:n], dist[:n], vis[:n] = f.pixels, f.distance, scene.visible[s, ids]
        out.append(
            {
                OBS_RGB: f.rgb,
                OBS_DEPTH: depth_millimetres(f.depth),
                OBS_SEMANTIC: f.semantic.astype(np.uint8),
                OBS_INSTANCE: f.instance.astype(np.uint16),
                OBS_STATE: np.array(pose, np.float32),
                ACTION: np.array([a], np.int64),
                STATE_KEY: scene.graph.key(s),
                SCENE_ID: scene.id,
                object_key("count"): np.array([n], np.int32),
                object_key("instance"): inst,
                object_key("class"): cls,
                object_key("box"): box,
                object_key("pixels"): pix,
                object_key("distance"): dist,
                object_key("visible"): vis,
            }
        )
    return out


def depth_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """z-depth in metres -> uint16 whole millimetres (what ``observation.depth`` stores): rounded
    to the nearest mm, clipped to 0..65.535 m, 0 where nothing was hit."""
    mm = np.nan_to_num(np.asarray(depth_m, np.float64) * 1000.0, nan=0.0, posinf=DEPTH_MM_MAX)
    return np.rint(mm).clip(0, DEPTH_MM_MAX).astype(np.uint16)


def render_jobs(plans: list[EpisodePlan], render: RenderConfig, rcfg: RolloutsConfig):
    """(episode position, is last chunk, job) in write order."""
    n = rcfg.chunk_frames
    for e, p in enumerate(plans):
        for i in range(0, len(p.states), n):
            job = (p.scene_dir, render, rcfg.max_objects, p.states[i : i + n], p.actions[i : i + n])
            yield e, i + n >= len(p.states), job


@contextmanager
def ordered_map(fn: Callable, items: Iterable, workers: int, window: int | None = None):
    """A context whose value iterates ``map(fn, items)`` in order, over ``workers`` processes with a
    bounded number in flight (0 or 1: in this process, lazily).

    The workers start and the first jobs are submitted on entry, so whatever the caller does
    before reading the first result (importing LeRobot, creating the dataset) overlaps their
    start-up. One worker process is not used: on the shared 2-core machines here it made the
    recording slower than rendering in the writing process (30.6 against 49.9 frames/s in one
    run of ``bench rollouts``), its start-up and transfers costing more than the overlap gave.
    The bound keeps rendered frames from piling up in memory when writing is the slower side.
    """
    if workers <= 1:
        yield map(fn, items)
        return
    import multiprocessing as mp

    window = window or 2 * workers
    items = iter(items)
    # spawn, not fork: the writer runs encoder threads, and forking a threaded process can hang.
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        pending = deque(pool.submit(fn, item) for item in itertools.islice(items, window))

        def results() -> Iterator:
            for item in items:
                yield pending.popleft().result()
                pending.append(pool.submit(fn, item))
            while pending:
                yield pending.popleft().result()

        try:
            yield results()
        finally:
            for f in pending:
                f.cancel()


# --- Writing -----------------------------------------------------------------------------------


def task_text(room_type: str) -> str:
    return f"explore the {room_type.replace('_', ' ')}"


VIDEO_BACKEND = "pyav"
"""Decoder LeRobot is told to use: torchcodec's libraries do not load here (and would log a
traceback per dataset while LeRobot probes them)."""


def rgb_encoder(rcfg: RolloutsConfig):
    """LeRobot's encoder settings of the RGB video (its streaming encoder thread applies them)."""
    from lerobot.configs.video import RGBEncoderConfig

    # x265 prints its banner through its own logger, which only its parameters quiet.
    extra = {"x265-params": "log-level=error"} if rcfg.rgb_codec == "hevc" else {}
    return RGBEncoderConfig(
        vcodec=rcfg.rgb_codec,
        crf=rcfg.rgb_crf,
        g=rcfg.video_gop,
        preset=rcfg.rgb_preset,
        extra_options=extra,
    )


def quiet_video_logs() -> None:
    """Keep the stage's log to what matters: SVT-AV1 prints a banner of ~20 lines per episode to
    stderr (its own logger, not libav's; ``SVT_LOG`` is read when an encoder opens); LeRobot's
    encoder thread hands libav's log back to FFmpeg's printer at the end of each episode, whose
    level then decides (x264 prints its statistics at info); and the ``datasets`` library
    draws a progress bar per saved episode."""
    import av

    import datasets

    os.environ.setdefault("SVT_LOG", "1")  # errors only
    av.logging.set_libav_level(av.logging.ERROR)
    datasets.disable_progress_bars()


def describe_video(rcfg: RolloutsConfig) -> str:
    enc = rgb_encoder(rcfg)
    threads = rcfg.encoder_threads or "auto"
    return (
        f"rollouts: {OBS_RGB} encoded by LeRobot's streaming encoder as {enc.vcodec} "
        f"(crf {enc.crf}, preset {enc.preset}, gop {enc.g}, {enc.pix_fmt}, {threads} thread(s)); "
        f"video backend {VIDEO_BACKEND}"
    )


def _create(root: Path, split: str, cfg: PipelineConfig, rcfg: RolloutsConfig, longest: int):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset.create(
        repo_id(split),
        rcfg.fps,
        features(cfg.render, rcfg.max_objects),
        root=root,
        use_videos=True,
        video_backend=VIDEO_BACKEND,
        # Encode while frames arrive instead of writing PNGs first and encoding at the end: the
        # encoder runs in its own thread (PyAV releases the GIL) beside the writer's Python work.
        # LeRobot's streaming encoder DROPS frames when its queue is full (only a log warning),
        # which misaligns video and data; a queue that holds a whole episode never fills.
        streaming_encoding=True,
        encoder_queue_maxsize=longest + 1,
        rgb_encoder=rgb_encoder(rcfg),
        encoder_threads=rcfg.encoder_threads or None,
    )


@contextmanager
def skip_empty_embedding():
    """While recording, LeRobot's ``embed_images`` returns a dataset without image features
    unchanged, instead of mapping ``datasets``' embed_table_storage over it row by row (which
    copies every column of every frame to embed nothing: about a third of the writer's time per
    frame at 128x128). With no feature to embed, that function only rebuilds the same table: the
    data written are the same, and only the ``datasets`` fingerprint of that map is missing from
    the parquet schema's metadata (a test compares them). A LeRobot without the function is left
    alone."""
    try:
        import lerobot.datasets.dataset_writer as dataset_writer
        from datasets.features.features import require_storage_embed

        original = dataset_writer.embed_images
    except (ImportError, AttributeError):
        yield
        return

    def embed_images(dataset):
        if any(require_storage_embed(f) for f in dataset.features.values()):
            return original(dataset)
        return dataset

    dataset_writer.embed_images = embed_images
    try:
        yield
    finally:
        dataset_writer.embed_images = original


def _check_no_dropped_frames(ds, plan: EpisodePlan) -> None:
    # Belt and braces for the queue size above: LeRobot only logs dropped frames. Its counter is
    # private, so a LeRobot that renames it must stop the run, not silently disable the check.
    try:
        dropped = dict(ds.writer._streaming_encoder._dropped_frames)
    except (AttributeError, TypeError) as e:
        from importlib.metadata import version

        raise RuntimeError(
            f"cannot check LeRobot's video encoder for dropped frames ({e}): lerobot "
            f"{version('lerobot')} no longer has writer._streaming_encoder._dropped_frames; "
            f"adapt _check_no_dropped_frames in {__file__} to it"
        ) from None
    if any(dropped.values()):
        raise RuntimeError(
            f"LeRobot's video encoder dropped frames {dropped} in {plan.scene_id} episode "
            f"{plan.number}: the recording would be misaligned"
        )


def record(
    plans: list[EpisodePlan],
    cfg: PipelineConfig,
    rcfg: RolloutsConfig,
    out_dir: Path,
    workers: int,
    progress: bool = True,
) -> dict[str, list[dict]]:
    """Render and write ``plans`` into ``out_dir/SPLIT`` (LeRobot datasets, finalised)."""
    from tqdm import tqdm

    quiet_video_logs()
    if progress:
        print(describe_video(rcfg), file=sys.stderr)
    total = sum(len(p.states) for p in plans)
    bar = tqdm(total=total, desc="rollout frames", file=sys.stderr, disable=not progress)
    episodes: dict[str, list[dict]] = {}
    ds, split, index = None, None, 0
    jobs = list(render_jobs(plans, cfg.render, rcfg))
    render = ordered_map(render_frames, (j for _, _, j in jobs), workers)
    with render as results, skip_empty_embedding():
        try:
            for e, last, _ in jobs:
                p = plans[e]
                if p.split != split:
                    # Before this chunk's frames are awaited: the first dataset's creation
                    # (LeRobot's import included) overlaps the render workers' start-up.
                    if ds is not None:
                        ds.finalize()
                    split, index = p.split, 0
                    longest = max(len(q.states) for q in plans if q.split == split)
                    ds = _create(out_dir / split, split, cfg, rcfg, longest)
                    episodes[split] = []
                task = task_text(p.room_type)
                frames = next(results)
                for f in frames:
                    ds.add_frame({**f, "task": task})
                bar.update(len(frames))
                if last:
                    _check_no_dropped_frames(ds, p)
                    ds.save_episode()
                    episodes[split].append(
                        {
                            "episode_index": len(episodes[split]),
                            "scene_id": p.scene_id,
                            "room_type": p.room_type,
                            "number": p.number,
                            "policy": rcfg.policy,
                            "start_key": p.start_key,
                            "length": len(p.states),
                            "from_index": index,
                            "to_index": index + len(p.states),
                        }
                    )
                    index += len(p.states)
        finally:
            bar.close()
            if ds is not None:
                ds.finalize()
    return episodes


def write_rollouts(
    cfg: PipelineConfig,
    rcfg: RolloutsConfig,
    store: Path,
    out: Path = DEFAULT_OUT,
    overwrite: bool = False,
    workers: int | None = None,
    progress: bool = True,
) -> dict:
    """The whole stage: plan, record, attach scene metadata and provenance, rename into place."""
    out = Path(out)
    with output_lock(out, "rollouts"):
        clean_stale_temporaries(out)
        if out.exists() and not overwrite:
            raise DatasetExistsError(
                f"{out} exists: pass --overwrite to replace it (or let `dvc repro` remove it)"
            )
        return _write_rollouts(cfg, rcfg, Path(store), out, workers, progress)


def _write_rollouts(cfg, rcfg, store: Path, out: Path, workers, progress: bool) -> dict:
    if not store.is_dir():
        raise FileNotFoundError(f"scene store {store} is missing: run `dvc repro scenes` first")
    plans = plan_episodes(cfg, rcfg, store)
    if not plans:
        raise ConfigError(f"profile {cfg.profile!r} has no scenes in splits {list(rcfg.splits)}")
    workers = rcfg.workers if workers is None else workers
    tmp = temporary_path(out)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        episodes = record(plans, cfg, rcfg, tmp, workers, progress)
        summary = {"splits": {}}
        for split, eps in episodes.items():
            summary["splits"][split] = _attach_metadata(tmp / split, split, eps, cfg, rcfg, store)
        summary["provenance"] = provenance(cfg, stage="rollouts", inputs=_inputs(store, plans))
        (tmp / "manifest.json").write_text(json.dumps(summary, indent=1))
        replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def _inputs(store: Path, plans: list[EpisodePlan]) -> dict[str, str]:
    ids = sorted({p.scene_id for p in plans})
    return {f"{store / i}/tables.npz": file_fingerprint(store / i / "tables.npz") for i in ids}


STATS = "meta/stats.json"


def canonical_stats(root: Path) -> None:
    """Rewrite LeRobot's ``meta/stats.json`` with its keys sorted. LeRobot builds it from sets
    of feature names, whose order follows Python's per-process string hash, so two identical
    runs would otherwise write the same numbers in another order (other bytes for DVC)."""
    path = Path(root) / STATS
    if path.exists():
        stats = json.loads(path.read_text())
        write_text(path, json.dumps(stats, indent=4, ensure_ascii=False, sort_keys=True))


def _attach_metadata(
    root: Path, split: str, eps: list[dict], cfg: PipelineConfig, rcfg: RolloutsConfig, store: Path
) -> dict:
    canonical_stats(root)
    scenes = sorted({e["scene_id"] for e in eps})
    for sid in scenes:
        shutil.copytree(store / sid, root / SCENES_META / sid)
    frames = sum(e["length"] for e in eps)
    meta = {
        "format_version": FORMAT_VERSION,
        "repo_id": repo_id(split),
        "split": split,
        "total_frames": frames,
        "scenes": {
            sid: {"room_type": next(e["room_type"] for e in eps if e["scene_id"] == sid)}
            for sid in scenes
        },
        "episodes": eps,
        "rollouts": dataclasses.asdict(rcfg),
        "render": dataclasses.asdict(cfg.render),
        "provenance": provenance(cfg, stage="rollouts", inputs={}),
    }
    # Written last: its presence marks the split as complete.
    (root / ROLLOUTS_META).write_text(json.dumps(meta, indent=1))
    return {"frames": frames, "episodes": len(eps), "scenes": scenes}
