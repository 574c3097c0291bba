"""Render exploration rollouts and record them as LeRobot v3 datasets, one per split.

Lifecycle: plan every episode from the stored scene graphs (cheap, in this process), render
fixed chunks of frames in worker processes, and write them here in plan order, so the data do
not depend on the number of workers. Everything goes to a temporary folder renamed into place
at the end: an interrupted run leaves nothing a later stage can take for a finished dataset.

Layout of ``OUT/SPLIT/`` (a LeRobot dataset): LeRobot's own ``meta/``, ``data/``, ``videos/``,
plus ``meta/scenes/ID/`` (copies of the scene folders: graph, grid, visibility map, objects)
and ``meta/rollouts.json`` (episodes, settings, provenance), written last.

Same inputs, same bytes: depth is a parquet column of whole millimetres (exact, no codec), and
the only video (RGB, ``rollouts.rgb_codec``) is encoded the same way on every run, so DVC sees no
change when nothing changed.

Where the time goes (``python -m pipeline bench rollouts``): rendering, in a worker process
(``rollouts.workers: 1``) while this one writes; here, LeRobot's bookkeeping, lightened where it
cost more than the rendering: its video encoder's per-frame statistics and PIL copies
(``encoder.RGBStreamEncoder`` instead), its episode statistics sorted after the last frame
(``counted_stats``: value counts added as chunks arrive), its parquet dictionaries on pixel
columns (``parquet_options``) and its row-by-row embedding pass (``skip_empty_embedding``). One run per output at a time (a lock beside it); what a killed run left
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
    APPEARANCE,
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
from pipeline.rollouts.stats import EpisodeCounts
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


def features(render: RenderConfig, max_objects: int, appearances: int = 1) -> dict:
    """LeRobot features of one frame (with its appearance sample when there are several)."""
    h, w, k = render.height, render.width, max_objects
    hwc = ["height", "width", "channels"]
    sample = {APPEARANCE: {"dtype": "int64", "shape": (1,), "names": None}}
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
        **(sample if appearances > 1 else {}),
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
    appearance: int = 0
    """Appearance sample it is rendered under (``pipeline.sim.appearance``; 0: as generated)."""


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
            walks = []
            for _ in range(rcfg.episodes_per_scene):
                start = start_state(scene.graph, rng)
                actions = fn(scene.graph, start, rng, rcfg)
                walks.append((start, actions, states_of(scene.graph, start, actions)))
            # A training scene's appearance samples replay the same walks: the same states
            # under other materials and lighting.
            samples = rcfg.appearances if split == "train" else 1
            for appearance in range(samples):
                for number, (start, actions, states) in enumerate(walks):
                    plans.append(
                        EpisodePlan(
                            split, info.id, info.room_type, str(scene_dir), number,
                            tuple(actions), tuple(states), scene.graph.key(start), appearance,
                        )
                    )  # fmt: skip
    return plans


# --- Rendering (runs in worker processes) ------------------------------------------------------

_WORKER_SCENES: dict[str, tuple] = {}


def _scene_and_renderer(scene_dir: str, render: RenderConfig, appearance: int, seed: int):
    # The Embree scene cannot be pickled, so each worker builds its own and keeps it.
    key = f"{scene_dir}|{render}|{appearance}|{seed}"
    if key not in _WORKER_SCENES:
        _WORKER_SCENES.clear()
        scene = load_scene(Path(scene_dir))
        _WORKER_SCENES[key] = (scene, scene.renderer(render, appearance, seed))
    return _WORKER_SCENES[key]


def render_frames(job: tuple) -> list[dict]:
    """Frames of one chunk of an episode, as LeRobot ``add_frame`` values (without the task)."""
    scene_dir, render, max_objects, states, actions, appearance, seed, tagged = job
    scene, renderer = _scene_and_renderer(scene_dir, render, appearance, seed)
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
                **({APPEARANCE: np.array([appearance], np.int64)} if tagged else {}),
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
            job = (p.scene_dir, render, rcfg.max_objects, p.states[i : i + n],
                   p.actions[i : i + n], p.appearance, rcfg.seed, rcfg.appearances > 1)  # fmt: skip
            yield e, i + n >= len(p.states), job


@contextmanager
def ordered_map(fn: Callable, items: Iterable, workers: int, window: int | None = None):
    """A context whose value iterates ``map(fn, items)`` in order, over ``workers`` processes with a
    bounded number in flight (0: in this process, lazily).

    The workers start and the first jobs are submitted on entry, so whatever the caller does
    before reading the first result (importing LeRobot, creating the dataset) overlaps their
    start-up. One worker is the usual choice on 2 cores: it renders while this process writes
    (LeRobot's bookkeeping, the encoder thread), where rendering here would queue behind them.
    The bound keeps rendered frames from piling up in memory when writing is the slower side.
    """
    if workers <= 0:
        yield map(fn, items)
        return
    import multiprocessing as mp

    window = window or max(2 * workers, 4)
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
    stderr (its own logger, not libav's; ``SVT_LOG`` is read when an encoder opens); libav's
    level decides the rest (x264 prints its statistics at info); and the ``datasets`` library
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
        f"rollouts: {OBS_RGB} encoded while recording as {enc.vcodec} "
        f"(crf {enc.crf}, preset {enc.preset}, gop {enc.g}, {enc.pix_fmt}, {threads} thread(s)); "
        f"video backend {VIDEO_BACKEND}"
    )


def _recording_class():
    """LeRobotDataset whose streaming encoder is ``encoder.RGBStreamEncoder`` (LeRobot builds
    it in ``_build_streaming_encoder``; ``_create`` checks that it did)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from pipeline.rollouts.encoder import RGBStreamEncoder

    class Recording(LeRobotDataset):
        @staticmethod
        def _build_streaming_encoder(fps, rgb_encoder, depth_encoder, queue_size, threads):
            return RGBStreamEncoder(fps, rgb_encoder, threads)

    return Recording


def _create(root: Path, split: str, cfg: PipelineConfig, rcfg: RolloutsConfig):
    from pipeline.rollouts.encoder import RGBStreamEncoder

    ds = _recording_class().create(
        repo_id(split),
        rcfg.fps,
        features(cfg.render, rcfg.max_objects, rcfg.appearances),
        root=root,
        use_videos=True,
        video_backend=VIDEO_BACKEND,
        # Encode while frames arrive, in a thread beside the writer's Python work (PyAV releases
        # the GIL), instead of writing PNGs first and encoding at the end.
        streaming_encoding=True,
        rgb_encoder=rgb_encoder(rcfg),
        encoder_threads=rcfg.encoder_threads or None,
    )
    encoder = getattr(getattr(ds, "writer", None), "_streaming_encoder", None)
    if not isinstance(encoder, RGBStreamEncoder):
        from importlib.metadata import version

        raise RuntimeError(
            f"LeRobot {version('lerobot')} did not take the rollout writer's video encoder "
            f"(its writer has {type(encoder).__name__} instead of RGBStreamEncoder): adapt "
            f"_recording_class in {__file__} to how it builds its streaming encoder now"
        )
    return ds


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


PARQUET_OPTIONS = {"compression": "zstd", "use_dictionary": [STATE_KEY, SCENE_ID]}
"""How the frames' parquet files are written: zstd, dictionary pages only for the string columns.
LeRobot's snappy with a dictionary for every column spends most of its time trying dictionaries
on the depth and mask pixels; this writes them in under half the time and 20 % smaller."""


class _ParquetModule:
    """``pyarrow.parquet`` as LeRobot's writer sees it under ``parquet_options``: the same but
    for the options of its ``ParquetWriter``."""

    def __init__(self, module, options: dict):
        self._module, self._options = module, options

    def __getattr__(self, name):
        return getattr(self._module, name)

    def ParquetWriter(self, where, schema, **kwargs):  # noqa: N802 (pyarrow's name)
        return self._module.ParquetWriter(where, schema, **{**kwargs, **self._options})


@contextmanager
def parquet_options(options: dict = PARQUET_OPTIONS):
    """While recording, LeRobot's writer opens its parquet files with ``options`` (the data are
    the same, read back by any parquet reader; a LeRobot without ``dataset_writer.pq`` is left
    alone)."""
    try:
        import lerobot.datasets.dataset_writer as dataset_writer

        module = dataset_writer.pq
    except (ImportError, AttributeError):
        yield
        return
    dataset_writer.pq = _ParquetModule(module, options)
    try:
        yield
    finally:
        dataset_writer.pq = module


@contextmanager
def counted_stats(counts: EpisodeCounts):
    """While recording, LeRobot's ``compute_episode_stats`` takes the statistics of the integer
    image features (depth, masks) from ``counts`` (value counts added chunk by chunk, see
    ``stats.py``) instead of sorting every column of the episode after its last frame; its own
    code computes the rest. The value is whether it does (a LeRobot without the function is left
    alone, and then nothing needs counting)."""
    try:
        import lerobot.datasets.dataset_writer as dataset_writer

        original = dataset_writer.compute_episode_stats
    except (ImportError, AttributeError):
        yield False
        return

    def compute_episode_stats(episode_data, features, quantile_list=None):
        counted = set(counts.counts) if quantile_list is None else set()
        rest = {k: v for k, v in episode_data.items() if k not in counted}
        stats = original(rest, features, quantile_list)
        for k in counted & set(episode_data):
            stats[k] = counts.feature_stats(k, len(episode_data[k]))
        counts.reset()
        return {k: stats[k] for k in episode_data if k in stats}

    dataset_writer.compute_episode_stats = compute_episode_stats
    try:
        yield True
    finally:
        dataset_writer.compute_episode_stats = original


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
    counts = EpisodeCounts(features(cfg.render, rcfg.max_objects, rcfg.appearances))
    with (
        render as results,
        skip_empty_embedding(),
        parquet_options(),
        counted_stats(counts) as counting,
    ):
        try:
            for e, last, _ in jobs:
                p = plans[e]
                if p.split != split:
                    # Before this chunk's frames are awaited: the first dataset's creation
                    # (LeRobot's import included) overlaps the render workers' start-up.
                    if ds is not None:
                        ds.finalize()
                    split, index = p.split, 0
                    ds = _create(out_dir / split, split, cfg, rcfg)
                    episodes[split] = []
                task = task_text(p.room_type)
                frames = next(results)
                if counting:
                    counts.add(frames)
                for f in frames:
                    ds.add_frame({**f, "task": task})
                bar.update(len(frames))
                if last:
                    ds.save_episode()
                    episodes[split].append(
                        {
                            "episode_index": len(episodes[split]),
                            "scene_id": p.scene_id,
                            "room_type": p.room_type,
                            "number": p.number,
                            **({"appearance": p.appearance} if rcfg.appearances > 1 else {}),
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
