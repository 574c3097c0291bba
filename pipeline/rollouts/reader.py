"""Open a recorded split: check it is complete, list a scene's frames, map state keys to frames.

``RolloutDataset(root)`` checks the folder before anything reads it (finalised parquet files,
videos that open and hold every frame, scene metadata present, frame counts that agree) and
raises :class:`CorruptDatasetError` naming the file at fault; a video that fails to decode later
(damage inside the file) raises it too, naming the file. Frames are read through
``LeRobotDataset(..., video_backend="pyav")``: ``dataset[i]`` is LeRobot's whole item (every
video stream decoded, every column read); ``dataset.read(i, keys)`` decodes and reads only the
features named, with the same values. Depth (``observation.depth``) is given as LeRobot gives a
depth video: float32 ``(1, H, W)`` millimetres; it is stored as whole millimetres, so the values
are exact (datasets of format 1, a depth video, still read).
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path

import numpy as np

from pipeline.constants import APPEARANCE, OBS_DEPTH, SCENE_ID, STATE_KEY
from pipeline.rollouts.layout import ROLLOUTS_META, SCENES_META


class CorruptDatasetError(ValueError):
    """A rollout dataset is incomplete or damaged."""


REBUILD = "re-run `dvc repro rollouts` (or `dvc pull`)"


class RolloutDataset:
    def __init__(self, root: Path | str):
        self.root = Path(root)
        self.meta = self._check()

    def _check(self) -> dict:
        import pyarrow.parquet as pq

        root = self.root
        if not root.is_dir():
            raise FileNotFoundError(f"{root} is not a rollout dataset folder; {REBUILD}")
        info_path = root / "meta" / "info.json"
        if not info_path.exists():
            raise CorruptDatasetError(f"{info_path} is missing: not a LeRobot dataset; {REBUILD}")
        meta_path = root / ROLLOUTS_META
        if not meta_path.exists():
            raise CorruptDatasetError(
                f"{meta_path} is missing: the dataset was not finalised (an interrupted run?); "
                f"{REBUILD}"
            )
        meta = json.loads(meta_path.read_text())
        info = json.loads(info_path.read_text())
        rows = 0
        files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
        if not files:
            raise CorruptDatasetError(f"{root / 'data'} holds no parquet files; {REBUILD}")
        for f in files + sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
            try:
                n = pq.read_metadata(f).num_rows
            except Exception as e:  # pyarrow raises several types for a bad footer
                raise CorruptDatasetError(
                    f"{f} is unreadable ({e}): not finalised or damaged; {REBUILD}"
                ) from None
            if f.is_relative_to(root / "data"):
                rows += n
        for name, count in (("info.json total_frames", info.get("total_frames")),
                            (f"{ROLLOUTS_META} total_frames", meta.get("total_frames"))):  # fmt: skip
            if count != rows:
                raise CorruptDatasetError(
                    f"{root}: {name} is {count} but the data files hold {rows} frames; {REBUILD}"
                )
        if info.get("total_episodes") != len(meta["episodes"]):
            raise CorruptDatasetError(
                f"{info_path}: total_episodes {info.get('total_episodes')} disagrees with "
                f"{len(meta['episodes'])} episodes in {meta_path}; {REBUILD}"
            )
        for sid in meta["scenes"]:
            for name in ("scene.json", "tables.npz", "savn/graph.json"):
                p = root / SCENES_META / sid / name
                if not p.exists():
                    raise CorruptDatasetError(f"{p} is missing: scene metadata lost; {REBUILD}")
        for key, ft in info.get("features", {}).items():
            if ft.get("dtype") == "video":
                self._check_video(key, rows)
        return meta

    def _check_video(self, key: str, rows: int) -> None:
        """Every file of the ``key`` stream opens and together they hold ``rows`` frames (read
        from the container's index: nothing decoded). A truncated mp4 loses its index (written
        last) and fails to open."""
        import av

        folder = self.root / "videos" / key
        files = sorted(folder.glob("chunk-*/file-*.mp4"))
        if not files:
            raise CorruptDatasetError(f"{folder} holds no mp4 files; {REBUILD}")
        frames = 0
        for f in files:
            cut = _mp4_truncation(f)
            if cut:
                raise CorruptDatasetError(f"{f} is truncated or damaged ({cut}); {REBUILD}")
            try:
                with av.open(str(f)) as c:
                    frames += c.streams.video[0].frames
            except Exception as e:  # PyAV raises several types (InvalidDataError, IndexError...)
                raise CorruptDatasetError(
                    f"{f} is unreadable ({_reason(e)}): truncated or damaged; {REBUILD}"
                ) from None
        if frames != rows:
            raise CorruptDatasetError(
                f"{folder}: the videos hold {frames} frames but the data files {rows} "
                f"(a video truncated, lost or replaced); {REBUILD}"
            )

    # --- Frames ---------------------------------------------------------------------------------

    @cached_property
    def lerobot(self):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        return LeRobotDataset(self.meta["repo_id"], root=self.root, video_backend="pyav")

    def __len__(self) -> int:
        return self.meta["total_frames"]

    def __getitem__(self, index: int) -> dict:
        index = int(index)
        try:
            item = self.lerobot[index]
        except Exception:
            # Which stream failed? Decode each alone: the one that fails names its file.
            for key in self.lerobot.meta.video_keys:
                self.read(index, [key])
            raise
        return _as_depth_map(item)

    def read(self, index: int, keys) -> dict:
        """Frame ``index`` with only the LeRobot features ``keys``: the video streams among them
        are decoded (through LeRobot's own per-key decoding, depth dequantised as in
        ``self[index]``), the numeric columns read through :meth:`read_columns`, any other from
        the parquet rows as LeRobot formats them; nothing else is touched. The values equal
        those of ``self[index]`` for the same keys."""
        index, keys = int(index), tuple(keys)
        lerobot = self.lerobot
        videos = [k for k in keys if k in lerobot.meta.video_keys]
        numeric = [k for k in keys if k not in videos and self._numeric(k)]
        others = tuple(k for k in keys if k not in videos and k not in numeric)
        out = self.read_columns([index], numeric)[0]
        if others:
            out.update(self._columns(others)[index])
        if videos:
            ts, ep = float(self._timing["timestamp"][index]), int(self._timing["episode"][index])
            # DatasetReader._query_videos is what LeRobotDataset.__getitem__ runs for every video
            # key; given one key it decodes that stream only (lerobot is pinned in pyproject).
            reader = lerobot._ensure_reader()
            for k in videos:
                try:
                    out.update(reader._query_videos({k: [ts]}, ep))
                except Exception as e:
                    f = self.root / lerobot.meta.get_video_file_path(ep, k)
                    raise CorruptDatasetError(
                        f"{f}: frame {index} cannot be decoded ({_reason(e)}): the video is "
                        f"damaged; {REBUILD}"
                    ) from None
        return _as_depth_map(out)

    def read_columns(self, indices, columns) -> list[dict]:
        """``read(i, columns)`` of every frame in ``indices`` for numeric parquet ``columns``, in
        one read: the same values, shapes and dtypes (LeRobot's per-row formatting makes Python
        lists of every mask and then tensors of them, int64 for integers and float32 for
        floats; here the Arrow columns become arrays directly, about twenty times faster)."""
        import torch

        indices, columns = [int(i) for i in indices], list(columns)
        if not columns:
            return [{} for _ in indices]
        view = self.__dict__.setdefault("_arrow_views", {})
        key = tuple(columns)
        if key not in view:
            view[key] = self.lerobot.hf_dataset.select_columns(columns).with_format("arrow")
        table = view[key][indices]
        arrays = {c: _as_row_dtype(_arrow_numpy(table.column(c), c)) for c in columns}
        out = [{} for _ in indices]
        for c, a in arrays.items():
            for k, row in enumerate(torch.from_numpy(a).unbind(0)):
                out[k][c] = row
        return [_as_depth_map(x) for x in out]

    def _numeric(self, key: str) -> bool:
        """Whether ``key`` is a numeric column (what :meth:`read_columns` reads)."""
        return self.lerobot.meta.features.get(key, {}).get("dtype") not in (None, "string", "video")

    def _columns(self, columns: tuple[str, ...]):
        """The parquet rows restricted to ``columns`` (LeRobot's torch formatting kept)."""
        cache = self.__dict__.setdefault("_column_views", {})
        if columns not in cache:
            cache[columns] = self.lerobot.hf_dataset.select_columns(list(columns))
        return cache[columns]

    @cached_property
    def _timing(self) -> dict[str, np.ndarray]:
        """Per frame (LeRobot's row order) its timestamp and episode: where its video frame is."""
        rows = self.lerobot.hf_dataset.select_columns(["index", "timestamp", "episode_index"])
        rows = rows.with_format("numpy")[:]
        if not np.array_equal(rows["index"], np.arange(len(rows["index"]))):
            raise CorruptDatasetError(f"{self.root}: frame indices are not 0..N-1; {REBUILD}")
        return {"timestamp": rows["timestamp"], "episode": rows["episode_index"]}

    def warm(self) -> None:
        """Open LeRobot's metadata and parquet rows (and the frame timing) without decoding any
        video, so forked loader workers inherit them (LeRobot warns against decoding before
        forking) instead of each doing it again."""
        import lerobot.datasets.video_utils  # noqa: F401

        self.lerobot.hf_dataset[0]  # noqa: B018
        self._timing  # noqa: B018

    @cached_property
    def table(self):
        """Per-frame scene id, state key, appearance sample (0 in a dataset recorded with one)
        and episode of every frame (no images), as pandas."""
        import pandas as pd

        files = sorted((self.root / "data").glob("chunk-*/file-*.parquet"))
        cols = ["index", "episode_index", "frame_index", SCENE_ID, STATE_KEY]
        # The column exists when the recording had several samples (in every split's schema).
        sampled = int((self.meta.get("rollouts") or {}).get("appearances", 1)) > 1
        df = pd.concat(
            [pd.read_parquet(f, columns=cols + [APPEARANCE] * sampled) for f in files],
            ignore_index=True,
        )
        if not sampled:
            df[APPEARANCE] = 0
        return df.sort_values("index", kind="stable").reset_index(drop=True)

    @property
    def appearances(self) -> int:
        """Appearance samples this split holds per scene (``rollouts.appearances`` for the
        training split, 1 for the others and for a recording without samples)."""
        return 1 + max((int(e.get("appearance", 0)) for e in self.episodes), default=0)

    @property
    def scene_ids(self) -> list[str]:
        return sorted(self.meta["scenes"])

    @property
    def episodes(self) -> list[dict]:
        return self.meta["episodes"]

    def scene_frames(self, scene_id: str) -> np.ndarray:
        """Global frame indices recorded in ``scene_id``, in order."""
        self._known(scene_id)
        t = self.table
        return t["index"].to_numpy()[t[SCENE_ID].to_numpy() == scene_id]

    def state_frames(self, scene_id: str) -> dict[str, int]:
        """State key -> the first frame recorded at that state in ``scene_id``."""
        self._known(scene_id)
        t = self.table
        sel = t[t[SCENE_ID] == scene_id]
        first = sel.drop_duplicates(STATE_KEY, keep="first")
        return dict(zip(first[STATE_KEY], first["index"].astype(int), strict=True))

    def frame_of(self, scene_id: str, key: str) -> int:
        frames = self.state_frames(scene_id)
        if key not in frames:
            raise KeyError(f"state {key!r} was not recorded in {scene_id} of {self.root}")
        return frames[key]

    def episode_frames(self, episode_index: int) -> range:
        eps = self.meta["episodes"]
        if not 0 <= episode_index < len(eps):
            raise ValueError(f"episode {episode_index} out of range 0..{len(eps) - 1}")
        e = eps[episode_index]
        return range(e["from_index"], e["to_index"])

    # --- Scene metadata ---------------------------------------------------------------------------

    def scene_dir(self, scene_id: str) -> Path:
        self._known(scene_id)
        return self.root / SCENES_META / scene_id

    def scene(self, scene_id: str):
        """The stored Scene (graph, visibility, objects, path lengths) with no simulator run."""
        from pipeline.sim.store import load_scene

        return load_scene(self.scene_dir(scene_id))

    def _known(self, scene_id: str) -> None:
        if scene_id not in self.meta["scenes"]:
            raise KeyError(f"{scene_id} is not in {self.root}; it holds {self.scene_ids}")


def _arrow_numpy(column, name: str) -> np.ndarray:
    """A numeric Arrow column (plain, fixed-size list or Hugging Face ``ArrayND``) as one array
    (rows, *shape)."""
    import pyarrow as pa

    array = column.combine_chunks()
    if isinstance(array.type, pa.ExtensionType):  # datasets' Array2D..Array5D
        return np.asarray(array.to_numpy())
    if pa.types.is_fixed_size_list(array.type):
        return array.flatten().to_numpy().reshape(len(array), array.type.list_size)
    if pa.types.is_integer(array.type) or pa.types.is_floating(array.type):
        return array.to_numpy()
    raise TypeError(f"column {name!r} ({array.type}) is not numeric: read it with read()")


def _as_row_dtype(a: np.ndarray) -> np.ndarray:
    """The dtype ``torch.tensor`` gives the Python values of LeRobot's row formatting."""
    if a.dtype.kind == "b":
        return a
    if a.dtype.kind in "iu":
        return a.astype(np.int64)
    if a.dtype.kind == "f":
        return a.astype(np.float32)
    raise TypeError(f"unexpected column dtype {a.dtype}")


def _as_depth_map(item: dict) -> dict:
    """Depth stored as a ``(H, W)`` millimetre column, given as LeRobot gives a depth video:
    float32 ``(1, H, W)`` millimetres (a format-1 depth video is that already)."""
    d = item.get(OBS_DEPTH)
    if d is not None and d.ndim == 2:
        item[OBS_DEPTH] = d.float().unsqueeze(0)
    return item


def _mp4_truncation(path: Path) -> str | None:
    """What is wrong with the top-level boxes of an mp4 (each declares its size, so a file cut
    short or with bytes appended shows here without decoding anything), or None."""
    import struct

    size, pos = path.stat().st_size, 0
    with path.open("rb") as f:
        while pos < size:
            f.seek(pos)
            head = f.read(16)
            if len(head) < 8:
                return f"{size - pos} stray bytes after the last box"
            n, kind = struct.unpack(">I4s", head[:8])
            if n == 1 and len(head) == 16:
                n = struct.unpack(">Q", head[8:])[0]
            elif n == 0:  # the last box runs to the end of the file
                n = size - pos
            if n < 8:
                return f"a box of {n} bytes at byte {pos}"
            if pos + n > size:
                name = kind.decode("latin-1")
                name = repr(name) if name.isascii() and name.isprintable() else "(not a box)"
                return f"box {name} at byte {pos} declares {n} bytes, {size - pos} are left"
            pos += n
    return None if size else "empty file"


def _reason(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__
