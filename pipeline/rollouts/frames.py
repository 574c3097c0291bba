"""Rendering of rollout frames, a chunk at a time in worker processes, and the map that hands
the chunks back in write order."""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pipeline.config import RenderConfig
from pipeline.constants import (
    ACTION,
    APPEARANCE,
    CLASS_INDEX,
    OBS_DEPTH,
    OBS_INSTANCE,
    OBS_RGB,
    OBS_SEMANTIC,
    OBS_STATE,
    SCENE_ID,
    STATE_KEY,
)
from pipeline.rollouts.config import RolloutsConfig
from pipeline.rollouts.layout import object_key
from pipeline.rollouts.plan import EpisodePlan
from pipeline.sim.store import load_scene

DEPTH_MM_MAX = np.iinfo(np.uint16).max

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
