"""Frame sources: what the encoders read, one distinct (scene, state) per cache row.

A frame source is a ``torch.utils.data.Dataset`` whose item ``row`` is a dict of numpy arrays
(the keys in ``FRAME_KEYS`` it was asked for, plus ``row``), with ``items`` (the (scene_id,
state_index) of every row, sorted) and ``num_states`` (states per scene, for the cache index).
A ``DataLoader`` with workers runs ``__getitem__`` (video decoding) in other processes while the
encoder runs here.

- :class:`RolloutFrames` reads a recorded split (``pipeline.rollouts.reader.RolloutDataset``,
  LeRobot v3 through ``video_backend="pyav"``): the first frame recorded at each state. It
  decodes only the video stream its keys need (``rgb``: the RGB video; depth, masks and objects
  are parquet columns, depth in whole millimetres). A damaged dataset or video raises the
  reader's ``CorruptDatasetError`` naming the file (when the source is made, or when a frame
  fails to decode).
  A loader's batch (``__getitems__``) decodes its rgb frames in one pass per video file: the
  container opened once, frames close ahead of the last one decoded reached by decoding on,
  others by a seek to their keyframe (the same pixels as LeRobot's per-frame decode, which
  opens the file and seeks for every frame: about six times the cost), and its parquet columns
  (depth, masks, objects) in one Arrow read (``RolloutDataset.read_columns``: the same values and
  dtypes as LeRobot's row formatting, which builds Python lists of every mask).
- :class:`SimFrames` renders the states with the simulator (tests, benchmarks, no dataset).

Either may be given the rgb modality's feature cache (:meth:`FrameSource.use_rgb_cache`), which
supplies the ``rgb_map`` key: the cached RGB feature map of the row's state, so the region
sensor pools from it instead of running the backbone again (``featurize.region.backbone: cache``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from pipeline.config import dumps
from pipeline.constants import (
    APPEARANCE,
    CLASS_INDEX,
    OBS_DEPTH,
    OBS_OBJECTS,
    OBS_RGB,
    OBS_SEMANTIC,
    SCENE_ID,
    STATE_KEY,
)
from pipeline.sim.appearance import appearance_key, split_appearance_key

FRAME_KEYS = (
    "rgb",  # (H, W, 3) uint8
    "depth",  # (H, W) float32 z-depth in metres
    "semantic",  # (H, W) uint8 class id (constants.CLASSES)
    "objects.class",  # (K,) int32 class id of each instance in view, -1 padding
    "objects.box",  # (K, 4) int32 inclusive pixel box x0, y0, x1, y1
    "objects.pixels",  # (K,) int32 pixels of the instance in view
    "objects.distance",  # (K,) float32 metres to its nearest pixel
    "image_size",  # (2,) int64 height, width of the frame (the boxes' pixel grid)
    "rgb_map",  # (C, h, w) float16 the rgb cache's feature map of the state (use_rgb_cache)
)
# What a source gives by default: everything read from the frames themselves.
DEFAULT_KEYS = tuple(k for k in FRAME_KEYS if k != "rgb_map")
# Frame key -> the LeRobot feature it is read from (rgb: a video stream).
FEATURE_KEYS = {
    "rgb": OBS_RGB,
    "depth": OBS_DEPTH,
    "semantic": OBS_SEMANTIC,
    **{k: f"{OBS_OBJECTS}.{k.split('.', 1)[1]}" for k in FRAME_KEYS if k.startswith("objects.")},
}


def evenly(items: list, limit: int) -> list:
    """At most ``limit`` items spread evenly over the list (0: all of them)."""
    if not limit or len(items) <= limit:
        return list(items)
    keep = np.unique(np.linspace(0, len(items) - 1, limit).round().astype(int))
    return [items[i] for i in keep]


class FrameSource(torch.utils.data.Dataset):
    items: list[tuple[str, int]]
    num_states: dict[str, int]
    keys: tuple[str, ...]
    rgb_cache = None  # the FeatureCache ``rgb_map`` rows come from (use_rgb_cache)
    aliases: dict[str, str] = {}  # index key -> the key whose rows it shares

    def __len__(self) -> int:
        return len(self.items)

    def index(self) -> dict[str, list[int]]:
        """scene_id -> row of each state (-1: not featurized), the cache's ``index``."""
        index = {sid: [-1] * n for sid, n in self.num_states.items()}
        for row, (sid, s) in enumerate(self.items):
            index[sid][s] = row
        for key, same in self.aliases.items():
            index[key] = index[same]
        return dict(sorted(index.items()))

    def fingerprint(self) -> str:
        raise NotImplementedError

    def use_rgb_cache(self, cache) -> None:
        """Take ``rgb_map`` from ``cache`` (the rgb modality's ``FeatureCache`` of the same
        frames): every row's state must have a row there."""
        from featurize.cache import CacheError

        index = {sid: cache.rows_for(sid) for sid in {sid for sid, _ in self.items}}
        rows = []
        for sid, s in self.items:
            r = int(index[sid][s]) if s < len(index[sid]) else -1
            if r < 0:
                raise CacheError(
                    f"{cache.path}: no rgb features for state {s} of {sid} (the rgb cache covers "
                    f"other states); re-run `dvc repro featurize@rgb`"
                )
            rows.append(r)
        self.rgb_cache, self._rgb_rows = cache, rows

    def inputs(self) -> dict:
        """What else the rows are made from (recorded in the cache's plan and metadata)."""
        if self.rgb_cache is None:
            return {}
        return {"rgb_cache": cache_fingerprint(self.rgb_cache)}

    def row_meta(self) -> dict:
        """Per-row lookups stored in the cache metadata (beyond ``index``)."""
        return {"items": [[sid, s] for sid, s in self.items]}

    def load(self, row: int) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def __getitem__(self, row: int) -> dict[str, np.ndarray]:
        return self._item(int(row), self.load(int(row)))

    def __getitems__(self, rows: list[int]) -> list[dict[str, np.ndarray]]:
        """The items of a loader batch (``torch.utils.data`` fetches a batch through this)."""
        return [self[r] for r in rows]

    def _item(self, row: int, out: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if "rgb_map" in self.keys:
            if self.rgb_cache is None:
                raise RuntimeError("rgb_map asked for, but no rgb cache was given (use_rgb_cache)")
            out["rgb_map"] = np.array(self.rgb_cache.features[self._rgb_rows[row]])  # a copy
        return {**{k: out[k] for k in self.keys}, "row": np.int64(row)}


class RolloutFrames(FrameSource):
    """The distinct states of a recorded rollout split, each read from its first frame."""

    def __init__(self, root: Path | str, keys=DEFAULT_KEYS, max_frames: int = 0):
        from pipeline.rollouts.reader import RolloutDataset

        self.root = Path(root)
        self.dataset = RolloutDataset(self.root)
        self.keys = tuple(keys)
        self.max_frames = max_frames
        items, frames, self.num_states, graphs = [], {}, {}, {}
        table = self.dataset.table
        # Rows are indexed by scene and appearance sample (``appearance_key``: the scene id
        # itself for the scene as generated).
        # Keys that do not see the RGB frame read the same arrays under every sample: their
        # rows are made once, from the scene as generated, and the other samples' keys share them.
        invariant = not {"rgb", "rgb_map"} & set(self.keys)
        pairs = zip(table[SCENE_ID], table[APPEARANCE], strict=True)
        keyed = [appearance_key(s, int(a)) for s, a in pairs]
        table = table.assign(_key=keyed)
        self.aliases = {}
        # Every scene is indexed under every sample the split holds (a scene without frames
        # too, every state -1), so a missing key always means other rollouts.
        samples = sorted({0, *table[APPEARANCE]})
        for sid in self.dataset.scene_ids:
            graph = graphs[sid] = self.dataset.scene(sid).graph
            for a in samples:
                k = appearance_key(sid, int(a))
                if invariant and a > 0:
                    self.aliases[k] = sid
                    continue
                self.num_states[k] = graph.num_states
                sel = table[table["_key"] == k].drop_duplicates(STATE_KEY, keep="first")
                for key, frame in zip(sel[STATE_KEY], sel["index"], strict=True):
                    s = graph.index(key)
                    frames[(k, s)] = int(frame)
                    items.append((k, s))
        self.items = evenly(sorted(items), max_frames)
        # Opened and warmed here (imports, metadata, parquet rows; no video decoded, see LeRobot's
        # note on decoding before forking) so forked loader workers inherit it, not redo it.
        self.dataset.warm()
        self._features = [FEATURE_KEYS[k] for k in self.keys if k in FEATURE_KEYS]
        h, w = self.dataset.lerobot.meta.features[OBS_RGB]["shape"][:2]
        self._image_size = np.array([h, w], np.int64)
        self.frames = [frames[it] for it in self.items]
        row_of = {it: r for r, it in enumerate(self.items)}
        keys = table[STATE_KEY].to_numpy()
        self._frame_rows = [  # every recorded frame (duplicates included) -> its row or -1
            row_of.get((self.aliases.get(ak, ak), graphs[sid].index(k)), -1)
            for sid, ak, k in zip(table[SCENE_ID], table["_key"], keys, strict=True)
        ]
        self._keys = [graphs[split_appearance_key(k)[0]].key(s) for k, s in self.items]
        self._rgb_at = self._video_locations(OBS_RGB) if "rgb" in self.keys else None

    def _video_locations(self, key: str) -> list[tuple[str, float]]:
        """Per row: the video file holding its ``key`` frame and the frame's time in that file
        (LeRobot v3 concatenates episodes in a file: the episode's offset plus the frame's)."""
        meta, timing = self.dataset.lerobot.meta, self.dataset._timing
        out = []
        for frame in self.frames:
            ep = int(timing["episode"][frame])
            offset = float(meta.episodes[ep][f"videos/{key}/from_timestamp"])
            path = str(self.root / meta.get_video_file_path(ep, key))
            out.append((path, offset + float(timing["timestamp"][frame])))
        return out

    batch_decode = True
    """Decode a loader batch's rgb frames in one pass per file (False: frame by frame through
    LeRobot, as ``self[row]``; same pixels, the benchmark's baseline)."""

    def __getitems__(self, rows):
        rows = [int(r) for r in rows]
        columns = [f for f in self._features if f != OBS_RGB]
        read = self.dataset.read_columns([self.frames[r] for r in rows], columns)
        rgb = [None] * len(rows)
        if self._rgb_at is not None and self.batch_decode:
            # On a decoding error the frames keep no rgb, and load's per-frame path (LeRobot's)
            # decodes them and names the damaged file.
            with contextlib.suppress(Exception):
                at = [self._rgb_at[r] for r in rows]
                rgb = decode_frames(at, self.dataset.lerobot.tolerance_s)
        return [self._item(r, self.load(r, rgb[i], read[i])) for i, r in enumerate(rows)]

    def row_meta(self):
        return {
            **super().row_meta(),
            "state_keys": self._keys,
            "frame_rows": self._frame_rows,
            "rows_frame": self.frames,
        }

    def fingerprint(self) -> str:
        """The recorded dataset (its finalising metadata) and the subset taken of it."""
        from pipeline.provenance import file_fingerprint
        from pipeline.rollouts.layout import ROLLOUTS_META

        return dataset_fingerprint(file_fingerprint(self.root / ROLLOUTS_META), self.max_frames)

    def load(self, row, rgb: np.ndarray | None = None, columns: dict | None = None):
        # Only the features the keys need: no video stream is decoded unless rgb is asked for
        # and not given (decoded already, for a whole batch), and then only that one; no parquet
        # column is read when ``columns`` holds them (read for a whole batch).
        features = [f for f in self._features if rgb is None or f != OBS_RGB]
        if columns is not None:
            features = [f for f in features if f not in columns]
        x = dict(columns or {})
        if features:
            x.update(self.dataset.read(self.frames[row], features))
        out = {}
        if rgb is not None:
            out["rgb"] = rgb
        elif "rgb" in self.keys:
            rgb = x[OBS_RGB].mul(255).round_().clamp_(0, 255).to(torch.uint8)
            out["rgb"] = rgb.permute(1, 2, 0).numpy()
        if "depth" in self.keys:
            out["depth"] = (x[OBS_DEPTH][0].float() / 1000.0).numpy()  # whole millimetres
        if "semantic" in self.keys:
            out["semantic"] = np.asarray(x[OBS_SEMANTIC], np.uint8)
        for k in self.keys:
            if k.startswith("objects."):
                out[k] = np.asarray(x[FEATURE_KEYS[k]])
        if "image_size" in self.keys:
            out["image_size"] = self._image_size
        return out


DECODE_ON = 8
"""A frame at most this many frames after the last one decoded is reached by decoding on; a
farther one (or an earlier one) by seeking to its keyframe."""


def decode_frames(where: list[tuple[str, float]], tolerance_s: float) -> list[np.ndarray]:
    """(H, W, 3) uint8 RGB of each (video file, time in seconds), in order: one pass per file,
    in time order. A frame is the one within ``tolerance_s`` of its time (LeRobot's rule);
    none there raises LookupError."""
    import av

    out: list[np.ndarray | None] = [None] * len(where)
    by_file: dict[str, list[tuple[float, int]]] = {}
    for i, (path, t) in enumerate(where):
        by_file.setdefault(path, []).append((t, i))
    for path, wanted in by_file.items():
        wanted.sort()
        with av.open(path) as container:
            stream = container.streams.video[0]
            step = 1.0 / float(stream.average_rate or 1)
            frames, last, given = None, None, None
            for t, i in wanted:
                ahead = last is not None and last - tolerance_s < t <= last + DECODE_ON * step
                if not ahead:
                    # LeRobot's seek: the keyframe at or before one tick ahead of the time
                    container.seek(round(t / stream.time_base) - 1, backward=True,
                                   any_frame=False, stream=stream)  # fmt: skip
                    frames = (f for f in container.decode(stream) if f.pts is not None)
                    last = None
                if last is not None and abs(last - t) < tolerance_s:  # the frame just given
                    out[i] = given
                    continue
                for f in frames:
                    last = float(f.pts * stream.time_base)
                    if abs(last - t) < tolerance_s:
                        out[i] = given = f.to_ndarray(format="rgb24")
                        break
                    if last > t:
                        raise LookupError(f"{path}: no frame at {t:.4f} s (next at {last:.4f} s)")
                else:
                    raise LookupError(f"{path}: no frame at {t:.4f} s (the video ends first)")
    return out


class SimFrames(FrameSource):
    """Render the given states of generated scenes (no dataset needed)."""

    def __init__(self, scenes: dict, render, states: dict[str, list[int]], keys=DEFAULT_KEYS):
        self.scenes, self.render, self.keys = scenes, render, tuple(keys)
        self.num_states = {sid: sc.graph.num_states for sid, sc in scenes.items()}
        self.items = sorted({(sid, int(s)) for sid, ss in states.items() for s in ss})
        self._renderers: dict = {}

    def fingerprint(self) -> str:
        return dataset_fingerprint(dumps({"sim": sorted(self.scenes), "render": self.render}), 0)

    def load(self, row):
        sid, s = self.items[row]
        scene = self.scenes[sid]
        if sid not in self._renderers:  # built lazily: one per worker process
            self._renderers[sid] = scene.renderer(self.render)
        f = self._renderers[sid].render(*scene.graph.pose(s))
        return frame_dict(f, [CLASS_INDEX[i.cls] for i in scene.instances])


def frame_dict(f, instance_classes: list[int], max_objects: int = 64) -> dict[str, np.ndarray]:
    """A simulator ``Frame`` as a frame-source item, objects padded to ``max_objects``."""
    n = len(f.box_instances)
    cls = np.full(max_objects, -1, np.int32)
    box = np.full((max_objects, 4), -1, np.int32)
    pix = np.zeros(max_objects, np.int32)
    dist = np.full(max_objects, -1.0, np.float32)
    cls[:n] = np.asarray(instance_classes)[f.box_instances.astype(int) - 1]
    box[:n], pix[:n], dist[:n] = f.boxes, f.pixels, f.distance
    return {
        "rgb": f.rgb,
        "image_size": np.array(f.rgb.shape[:2], np.int64),
        "depth": f.depth.astype(np.float32),
        "semantic": f.semantic.astype(np.uint8),
        "objects.class": cls,
        "objects.box": box,
        "objects.pixels": pix,
        "objects.distance": dist,
    }


def cache_fingerprint(cache) -> dict:
    """What identifies a feature cache another one is made from: its metadata file (which holds
    its index, settings and provenance) and what made it."""
    from pipeline.provenance import file_fingerprint

    keys = ("modality", "encoder", "weights_fingerprint", "input_size", "dataset_fingerprint")
    return {
        "path": str(cache.path),
        "meta_fingerprint": file_fingerprint(Path(cache.path) / "meta.json"),
        **{k: cache.meta.get(k) for k in keys},
    }


def dataset_fingerprint(dataset: str, max_frames: int) -> str:
    blob = json.dumps({"dataset": dataset, "max_frames": int(max_frames)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
