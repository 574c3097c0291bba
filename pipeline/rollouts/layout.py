"""What a rollout dataset holds, as its writer and its readers name it: where its metadata are,
its format version and repo id, the LeRobot features of a frame and the task of an episode."""

from __future__ import annotations

from pipeline.config import RenderConfig
from pipeline.constants import (
    ACTION,
    APPEARANCE,
    OBS_DEPTH,
    OBS_INSTANCE,
    OBS_OBJECTS,
    OBS_RGB,
    OBS_SEMANTIC,
    OBS_STATE,
    SCENE_ID,
    STATE_KEY,
)

ROLLOUTS_META = "meta/rollouts.json"
SCENES_META = "meta/scenes"
FORMAT_VERSION = 2
"""2: depth as a uint16 millimetre column (1: a 12-bit log-quantised HEVC video)."""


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


def task_text(room_type: str) -> str:
    return f"explore the {room_type.replace('_', ' ')}"
