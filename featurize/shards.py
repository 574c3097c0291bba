"""The shards a featurize run saves under ``OUT.partial/``: their files, records and checksums,
verified when read back, and the row batches that fill them."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from pipeline.outputs import write_bytes

SHARD_RECORD = "__shard__"
"""Key of a shard's own record (plan, row range, checksums) inside its ``.npz``."""


def shard_batches(
    shards: list[int], rows: int, shard_size: int, batch_size: int
) -> list[list[int]]:
    """Row batches of the given shards, in order; none crosses a shard boundary."""
    out = []
    for k in shards:
        lo, hi = k * shard_size, min((k + 1) * shard_size, rows)
        out += [list(range(i, min(i + batch_size, hi))) for i in range(lo, hi, batch_size)]
    return out


class BadShard(Exception):
    """A shard file that does not hold what this run's plan needs at its place."""


def shard_file(partial: Path, k: int) -> Path:
    return Path(partial) / f"shard-{k:05d}.npz"


def array_sha256(a: np.ndarray) -> str:
    """Checksum of an array's type, shape and values."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.reshape(-1).view(np.uint8).data)
    return h.hexdigest()


def save_shard(path: Path, plan_id: str, rows: tuple[int, int], arrays: dict[str, np.ndarray]):
    """Write a shard and its record atomically, through a temporary unique to this process."""
    record = {
        "plan": plan_id,
        "rows": list(rows),
        "arrays": {n: {"shape": list(a.shape), "dtype": str(a.dtype), "sha256": array_sha256(a)}
                   for n, a in arrays.items()},
    }  # fmt: skip
    buf = io.BytesIO()  # a file object: np.savez would append .npz to a name
    np.savez(buf, **arrays, **{SHARD_RECORD: np.array(json.dumps(record, sort_keys=True))})
    write_bytes(path, buf.getbuffer())


def read_shard(
    path: Path, plan_id: str, rows: tuple[int, int], outputs: dict[str, tuple[tuple, np.dtype]]
) -> dict[str, np.ndarray]:
    """The arrays of a shard, verified against its record and what ``plan_id`` puts at
    ``rows``; raises BadShard saying what is wrong (torn, another plan's, other rows, edited)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            record = json.loads(str(z[SHARD_RECORD][()]))
            if not isinstance(record, dict) or not isinstance(record.get("arrays"), dict):
                raise BadShard("its record is not one this stage writes")
            if record.get("plan") != plan_id:
                raise BadShard(f"it was made under another plan ({record.get('plan')})")
            if record.get("rows") != list(rows):
                raise BadShard(f"it holds rows {record.get('rows')}, not {list(rows)}")
            arrays = {n: z[n] for n in outputs}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as e:
        raise BadShard(f"it is torn or unreadable ({type(e).__name__}: {e})") from None
    for n, (shape, dtype) in outputs.items():
        a, want = arrays[n], record["arrays"].get(n, {})
        if a.shape != (rows[1] - rows[0], *shape) or a.dtype != dtype:
            raise BadShard(f"its {n!r} is {a.shape} {a.dtype}, not {(rows[1] - rows[0], *shape)}")
        if array_sha256(a) != want.get("sha256"):
            raise BadShard(f"its {n!r} does not match its checksum")
    return arrays
