"""SAVN's episode pickles, read without running any code they could name.

``test_val_split/{room_type}_{val,test}.pkl`` is a pickled list of dicts: ``scene``, ``state``
(``datasets.offline_controller_with_small_rotation.ThorAgentState``: x, y, z, rotation,
horizon), ``goal_object_type``, ``task_data`` (the target's object ids) and
``glove_embedding`` (a torch tensor, pickled by torch as ``_rebuild_tensor_v2`` over
``_load_from_bytes`` of a legacy ``torch.save`` blob).

A pickle may name any importable callable, so these files are untrusted input. The unpickler
here resolves exactly four names, none of them to the real thing: the agent state to a plain
record, the two torch functions to decoders of the storage bytes into numpy (the nested blob
is read with a second restricted unpickler), and ``collections.OrderedDict`` (torch's empty
backward hooks). Any other global, and any persistent id outside the nested blob, is refused.
"""

from __future__ import annotations

import collections
import io
import pickle
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.savn_import.release import SavnFormatError

LEGACY_MAGIC = 0x1950A86A20F9469CFC6C  # torch's legacy serialisation magic number
LEGACY_PROTOCOL = 1001
STORAGE_DTYPES = {
    "FloatStorage": np.float32,
    "DoubleStorage": np.float64,
    "HalfStorage": np.float16,
    "LongStorage": np.int64,
    "IntStorage": np.int32,
}
EPISODE_KEYS = ("scene", "state", "goal_object_type", "task_data")


class AgentState:
    """Stands for SAVN's ``ThorAgentState``: only its attributes are kept."""

    x: float
    y: float
    z: float
    rotation: float
    horizon: float


@dataclass(frozen=True)
class _StorageRef:
    dtype: type
    key: str
    size: int


class _StorageUnpickler(pickle.Unpickler):
    """The pickles of a legacy ``torch.save`` of one storage: plain values and storage types."""

    def find_class(self, module, name):
        if module == "torch" and name in STORAGE_DTYPES:
            return STORAGE_DTYPES[name]
        raise pickle.UnpicklingError(f"refused global {module}.{name} inside a tensor")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise pickle.UnpicklingError(f"unexpected persistent id {pid!r}")
        dtype, key, size = pid[1], str(pid[2]), int(pid[4])
        if dtype not in STORAGE_DTYPES.values():
            raise pickle.UnpicklingError(f"unexpected storage type {dtype!r}")
        return _StorageRef(dtype, key, size)


def storage_from_bytes(blob: bytes) -> np.ndarray:
    """A legacy ``torch.save(storage)`` blob (magic, protocol, system info, the storage's
    persistent id, its key list, then per key an int64 count and the raw little-endian data)."""
    f = io.BytesIO(blob)

    def load():
        return _StorageUnpickler(f).load()

    if load() != LEGACY_MAGIC or load() != LEGACY_PROTOCOL:
        raise pickle.UnpicklingError("not a legacy torch storage blob")
    info = load()
    if not isinstance(info, dict) or not info.get("little_endian", False):
        raise pickle.UnpicklingError("not a little-endian torch storage blob")
    ref = load()
    keys = load()
    if not isinstance(ref, _StorageRef) or keys != [ref.key]:
        raise pickle.UnpicklingError("a tensor blob must hold exactly one storage")
    (count,) = struct.unpack("<q", f.read(8))
    dtype = np.dtype(ref.dtype).newbyteorder("<")
    data = f.read(count * dtype.itemsize)
    if count != ref.size or len(data) != count * dtype.itemsize:
        raise pickle.UnpicklingError("tensor storage is truncated")
    return np.frombuffer(data, dtype).astype(ref.dtype)


def rebuild_tensor(storage, offset, size, stride, requires_grad=False, hooks=None, *_):
    """torch's ``_rebuild_tensor_v2`` on a numpy storage: a strided view, copied, bounds checked."""
    if not isinstance(storage, np.ndarray):
        raise pickle.UnpicklingError("tensor without a storage")
    size, stride, offset = tuple(int(s) for s in size), tuple(int(s) for s in stride), int(offset)
    last = offset + sum((n - 1) * s for n, s in zip(size, stride, strict=True) if n > 0)
    if offset < 0 or any(s < 0 for s in stride) or (all(size) and last >= len(storage)):
        raise pickle.UnpicklingError("tensor view outside its storage")
    item = storage.dtype.itemsize
    view = np.lib.stride_tricks.as_strided(
        storage[offset:], shape=size, strides=[s * item for s in stride]
    )
    return np.array(view)


class EpisodeUnpickler(pickle.Unpickler):
    ALLOWED = {
        ("datasets.offline_controller_with_small_rotation", "ThorAgentState"): AgentState,
        ("torch._utils", "_rebuild_tensor_v2"): rebuild_tensor,
        ("torch.storage", "_load_from_bytes"): storage_from_bytes,
        ("collections", "OrderedDict"): collections.OrderedDict,
    }

    def find_class(self, module, name):
        try:
            return self.ALLOWED[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"refused to load {module}.{name}: only SAVN's ThorAgentState and torch tensors are admitted"
            ) from None

    def persistent_load(self, pid):
        raise pickle.UnpicklingError(f"refused persistent id {pid!r}")


def load_episode_pickle(path: Path) -> list[dict]:
    """The episode dicts of one pickle, each checked to have SAVN's keys and types."""
    path = Path(path)
    if not path.exists():
        raise SavnFormatError(f"{path}: file is missing")
    try:
        with path.open("rb") as f:
            data = EpisodeUnpickler(f).load()
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        struct.error,
    ) as e:
        raise SavnFormatError(f"{path}: not a SAVN episode pickle ({e})") from None
    if not isinstance(data, list):
        raise SavnFormatError(f"{path}: expected a list of episodes, got {type(data).__name__}")
    for k, ep in enumerate(data):
        if not isinstance(ep, dict) or any(key not in ep for key in EPISODE_KEYS):
            raise SavnFormatError(f"{path}: episode {k}: expected a dict with {list(EPISODE_KEYS)}")
        st = ep["state"]
        ok = isinstance(st, AgentState) and all(
            isinstance(getattr(st, a, None), int | float) for a in ("x", "z", "rotation", "horizon")
        )
        if (
            not ok
            or not isinstance(ep["scene"], str)
            or not isinstance(ep["goal_object_type"], str)
        ):
            raise SavnFormatError(
                f"{path}: episode {k}: scene and goal_object_type must be strings and state an agent "
                f"state with x, z, rotation, horizon"
            )
        if not isinstance(ep["task_data"], list) or not all(
            isinstance(t, str) for t in ep["task_data"]
        ):
            raise SavnFormatError(f"{path}: episode {k}: task_data must be a list of object ids")
    return data
