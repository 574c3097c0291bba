"""One recorded episode as MCAP that Foxglove shows without plugins.

Foxglove recognises JSON messages whose schema is named ``foxglove.X`` (schema encoding
``jsonschema``, message encoding ``json``, bytes as base64). Topics:

- ``/camera/rgb``, ``/camera/semantic``: ``foxglove.CompressedImage`` (PNG);
- ``/camera/depth``: ``foxglove.RawImage`` (``32FC1``, metres);
- ``/camera/objects``: ``foxglove.ImageAnnotations`` (a box and a label per object in view);
- ``/tf``: ``foxglove.FrameTransform`` world -> agent (yaw) and agent -> camera (pitch);
- ``/map``: ``foxglove.CompressedImage`` of the top-down map, once, with the episode's path.

The simulator is y-up with heading 0 facing +z and 90 facing +x; Foxglove's world is z-up and
right-handed, so world (X, Y) = sim (x, z) and yaw = 90 - heading (degrees, counter-clockwise).
"""

from __future__ import annotations

import base64
import io
import json
import math
from pathlib import Path

import numpy as np

from pipeline.constants import CLASSES, OBS_DEPTH, OBS_OBJECTS, OBS_RGB, OBS_SEMANTIC, OBS_STATE
from pipeline.outputs import replace, temporary_path

_BYTES = {"type": "string", "contentEncoding": "base64"}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_POINT2 = {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}}


def _obj(**props) -> dict:
    return {"type": "object", "properties": props}


SCHEMAS: dict[str, dict] = {
    "foxglove.CompressedImage": _obj(
        timestamp=_TIME, frame_id={"type": "string"}, data=_BYTES, format={"type": "string"}
    ),
    "foxglove.RawImage": _obj(
        timestamp=_TIME,
        frame_id={"type": "string"},
        width={"type": "integer"},
        height={"type": "integer"},
        encoding={"type": "string"},
        step={"type": "integer"},
        data=_BYTES,
    ),
    "foxglove.FrameTransform": _obj(
        timestamp=_TIME,
        parent_frame_id={"type": "string"},
        child_frame_id={"type": "string"},
        translation=_VEC3,
        rotation=_QUAT,
    ),
    "foxglove.ImageAnnotations": _obj(
        circles={"type": "array", "items": {"type": "object"}},
        points={
            "type": "array",
            "items": _obj(
                timestamp=_TIME,
                type={"type": "integer"},
                points={"type": "array", "items": _POINT2},
                outline_color=_COLOR,
                outline_colors={"type": "array", "items": _COLOR},
                fill_color=_COLOR,
                thickness={"type": "number"},
            ),
        },
        texts={
            "type": "array",
            "items": _obj(
                timestamp=_TIME,
                position=_POINT2,
                text={"type": "string"},
                font_size={"type": "number"},
                text_color=_COLOR,
                background_color=_COLOR,
            ),
        },
    ),
}
TOPICS: dict[str, str] = {
    "/camera/rgb": "foxglove.CompressedImage",
    "/camera/semantic": "foxglove.CompressedImage",
    "/camera/depth": "foxglove.RawImage",
    "/camera/objects": "foxglove.ImageAnnotations",
    "/tf": "foxglove.FrameTransform",
    "/map": "foxglove.CompressedImage",
}
LINE_LOOP = 2  # foxglove.PointsAnnotationType


def _png(img: np.ndarray) -> str:
    import cv2

    ok, buf = cv2.imencode(".png", img[..., ::-1] if img.ndim == 3 else img)
    if not ok:
        raise ValueError("PNG encoding failed")
    return base64.b64encode(buf.tobytes()).decode()


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _yaw_quat(deg: float) -> dict:
    h = math.radians(deg) / 2
    return {"x": 0.0, "y": 0.0, "z": math.sin(h), "w": math.cos(h)}


def _pitch_quat(deg: float) -> dict:
    # Looking down is a positive rotation about the agent's y axis in a z-up, x-forward frame.
    h = math.radians(deg) / 2
    return {"x": 0.0, "y": math.sin(h), "z": 0.0, "w": math.cos(h)}


def _label_colors(n: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    palette = rng.integers(40, 255, size=(n, 3)).astype(np.uint8)
    palette[0] = 0
    return palette


def _annotations(ts: dict, frame: dict) -> dict:
    white = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
    clear = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}
    points, texts = [], []
    n = int(frame[f"{OBS_OBJECTS}.count"])
    for k in range(n):
        x0, y0, x1, y1 = (float(v) for v in frame[f"{OBS_OBJECTS}.box"][k])
        corners = [(x0, y0), (x1 + 1, y0), (x1 + 1, y1 + 1), (x0, y1 + 1)]
        points.append(
            {
                "timestamp": ts,
                "type": LINE_LOOP,
                "points": [{"x": x, "y": y} for x, y in corners],
                "outline_color": white,
                "outline_colors": [],
                "fill_color": clear,
                "thickness": 1.0,
            }
        )
        texts.append(
            {
                "timestamp": ts,
                "position": {"x": x0, "y": y0},
                "text": CLASSES[int(frame[f"{OBS_OBJECTS}.class"][k])],
                "font_size": 8.0,
                "text_color": white,
                "background_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.5},
            }
        )
    return {"circles": [], "points": points, "texts": texts}


class FoxgloveWriter:
    """Foxglove JSON messages into an MCAP file, written under a temporary name and renamed when
    the block ends without error (a reader never sees half a file). ``counts``: per topic."""

    def __init__(self, out: Path, topics: dict[str, str]):
        self.out, self.topics = Path(out), topics
        self.tmp = temporary_path(self.out)
        self.counts = dict.fromkeys(topics, 0)

    def __enter__(self) -> FoxgloveWriter:
        from mcap.writer import Writer

        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.tmp.open("wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="mvv-in")
        ids = {
            name: self._writer.register_schema(name, "jsonschema", json.dumps(s).encode())
            for name, s in SCHEMAS.items()
        }
        self._channels = {
            t: self._writer.register_channel(t, "json", ids[name])
            for t, name in self.topics.items()
        }
        return self

    def put(self, topic: str, t_ns: int, msg: dict) -> None:
        self._writer.add_message(self._channels[topic], t_ns, json.dumps(msg).encode(), t_ns)
        self.counts[topic] += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self._writer.finish()
        self._file.close()
        if exc_type is None:
            replace(self.tmp, self.out)
        else:
            self.tmp.unlink(missing_ok=True)


def export_episode(
    dataset: Path, episode: int, out: Path, max_frames: int | None = None
) -> dict[str, int]:
    """Write episode ``episode`` of the split at ``dataset`` to ``out``; message count per topic."""
    from pipeline.rollouts.reader import RolloutDataset
    from pipeline.sim.topdown import draw_topdown

    ds = RolloutDataset(dataset)
    frames = ds.episode_frames(episode)
    if max_frames is not None:
        frames = frames[:max_frames]
    ep = ds.episodes[episode]
    scene = ds.scene(ep["scene_id"])
    palette = _label_colors(256)
    dt = 1_000_000_000 // ds.meta["rollouts"]["fps"]

    with FoxgloveWriter(out, TOPICS) as w:
        put = w.put
        keys = ds.table["state_key"].to_numpy()
        path = [scene.graph.index(keys[i]) for i in frames]
        fig = draw_topdown(scene, path_states=path, title=f"{scene.id} episode {episode}")
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        import matplotlib.pyplot as plt

        plt.close(fig)
        put("/map", 0, {"timestamp": _stamp(0), "frame_id": "map", "format": "png",
                        "data": base64.b64encode(buf.getvalue()).decode()})  # fmt: skip

        for n, i in enumerate(frames):
            x = ds[i]
            t_ns = n * dt
            ts = _stamp(t_ns)
            rgb = (x[OBS_RGB].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
            depth = (x[OBS_DEPTH].numpy()[0] / 1000.0).astype(np.float32)  # mm -> m
            sem = palette[x[OBS_SEMANTIC].numpy().astype(np.int64)]
            frame = {k: v.numpy() for k, v in x.items() if k.startswith(OBS_OBJECTS)}
            put("/camera/rgb", t_ns, {"timestamp": ts, "frame_id": "camera", "format": "png",
                                      "data": _png(rgb)})  # fmt: skip
            put("/camera/semantic", t_ns, {"timestamp": ts, "frame_id": "camera",
                                           "format": "png", "data": _png(sem)})  # fmt: skip
            h, wd = depth.shape
            put("/camera/depth", t_ns, {
                "timestamp": ts, "frame_id": "camera", "width": wd, "height": h,
                "encoding": "32FC1", "step": 4 * wd,
                "data": base64.b64encode(depth.tobytes()).decode(),
            })  # fmt: skip
            put("/camera/objects", t_ns, _annotations(ts, frame))
            px, pz, rot, hor = (float(v) for v in x[OBS_STATE].numpy())
            put("/tf", t_ns, {
                "timestamp": ts, "parent_frame_id": "world", "child_frame_id": "agent",
                "translation": {"x": px, "y": pz, "z": 0.0}, "rotation": _yaw_quat(90.0 - rot),
            })  # fmt: skip
            put("/tf", t_ns, {
                "timestamp": ts, "parent_frame_id": "agent", "child_frame_id": "camera",
                "translation": {"x": 0.0, "y": 0.0, "z": float(ds.meta["render"]["camera_height"])},
                "rotation": _pitch_quat(hor),
            })  # fmt: skip
    return w.counts
