"""The feature cache: plain memory-mappable arrays plus a small metadata file.

Layout of one cache (one dataset split x one modality), e.g. ``datasets/features/train/rgb/``::

    meta.json        what made it (see REQUIRED_META), the index from states to rows, and the
                     integrity block: each array file's sha256 and meta.json's own checksum
    features.npy     (R, *shape) float16 or float32, one row per distinct (scene, state)
    <name>.npy       further per-row arrays a modality needs (region: boxes, mask)

``meta["index"][scene_id]`` is a list with one entry per state of that scene, in the scene
graph's state order (``StateGraph`` index), giving the row or -1 when that state has no frame.
Duplicate states are stored once. Training memory-maps the arrays and never runs an encoder.

Integrity: ``write_cache`` refuses NaN and Inf and records a checksum of every file it writes;
``open_cache`` refuses a cache whose files no longer match them (a NaN written into
``features.npy``, a hand-edited ``meta.json``, a truncated array). Hashing a large cache costs
about a second per GB, so it is done once per state of the files: a verified state (size,
mtime, ctime and inode of each file) is remembered outside the cache folder (DVC hashes that
folder), under ``$XDG_CACHE_HOME/mvv-in/verified/``, and later opens only ``stat`` the files.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.outputs import clean_stale_temporaries, replace, temporary_path, write_text

CACHE_VERSION = 2
REQUIRED_META = (
    "modality",
    "encoder",
    "source",
    "weights_fingerprint",
    "input_size",
    "dataset_fingerprint",
)
INTEGRITY = "integrity"
"""meta.json key of the checksums block; the only key its own checksum leaves out."""
RACY_NS = 2_000_000_000
"""A file changed less than this before its state was recorded may change again within the
same timestamp tick without its ``stat`` changing, so such a record is not trusted (git's
"racily clean" rule); the margin also covers coarse and network file-system clocks."""


class CacheError(RuntimeError):
    """A cache is missing, incomplete, corrupt, or made under other settings."""


def _rerun(modality: str) -> str:
    return f"re-run `dvc repro featurize@{modality}`"


@dataclass
class FeatureCache:
    path: Path
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]

    @property
    def features(self) -> np.ndarray:
        return self.arrays["features"]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.features.shape[1:])

    def rows_for(self, scene_id: str) -> np.ndarray:
        """(S,) int64 row of every state of ``scene_id`` (-1 where the scene has no frame)."""
        try:
            return np.asarray(self.meta["index"][scene_id], dtype=np.int64)
        except KeyError:
            known = sorted(self.meta["index"])
            raise CacheError(
                f"{self.path}: no features for scene {scene_id!r}; it has {known[:8]}"
                f"{'...' if len(known) > 8 else ''}; {_rerun(self.meta['modality'])}"
            ) from None

    def gather(self, scene_id: str, states: np.ndarray) -> dict[str, np.ndarray]:
        rows = self.rows_for(scene_id)[np.asarray(states)]
        if (rows < 0).any():
            raise CacheError(
                f"{self.path}: states without features in {scene_id}: {np.asarray(states)[rows < 0][:5]}"
            )
        return {k: np.asarray(v[rows]) for k, v in self.arrays.items()}


def file_sha256(path: Path) -> str:
    """sha256 of a file's bytes (header and data of an ``.npy``)."""
    with Path(path).open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def meta_sha256(meta: dict[str, Any]) -> str:
    """Checksum of everything in meta.json but the integrity block, in a canonical form (so it
    does not depend on key order or spacing, only on content)."""
    body = {k: v for k, v in meta.items() if k != INTEGRITY}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def non_finite_rows(a: np.ndarray, limit: int = 5) -> list[int]:
    """The first rows of ``a`` holding NaN or Inf (none for non-float arrays)."""
    if not np.issubdtype(a.dtype, np.floating):
        return []
    bad: list[int] = []
    step = max(1, (64 << 20) // max(1, a[:1].nbytes))  # ~64 MB at a time: bounded memory
    for lo in range(0, len(a), step):
        block = np.asarray(a[lo : lo + step])
        rows = ~np.isfinite(block.reshape(len(block), -1)).all(1)
        bad += (np.flatnonzero(rows)[: limit - len(bad)] + lo).tolist()
        if len(bad) >= limit:
            break
    return bad


def write_cache(
    path: Path,
    arrays: dict[str, np.ndarray],
    index: dict[str, list[int]],
    meta: dict[str, Any],
    saved: dict[str, Path] | None = None,
) -> Path:
    """Write a cache atomically (a temporary folder unique to this process, then rename), with
    the checksums ``open_cache`` verifies. NaN or Inf is an error. ``saved``: arrays of
    ``arrays`` already written as ``.npy`` files on the cache's filesystem (e.g. through
    ``np.lib.format.open_memmap``), moved into the cache instead of written again: the same
    bytes as ``np.save`` gives, without a second copy of a cache that may not fit in memory.

    A caller that can race another writer of ``path`` holds ``pipeline.outputs.output_lock``
    (the featurize stage does); this function only makes sure two writers never share a
    temporary folder."""
    path = Path(path)
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"cache metadata lacks {missing}")
    if "features" not in arrays:
        raise ValueError("a cache needs a 'features' array")
    rows = len(arrays["features"])
    for name, a in arrays.items():
        if len(a) != rows:
            raise ValueError(f"array {name!r} has {len(a)} rows, features has {rows}")
        bad = non_finite_rows(a)
        if bad:
            raise CacheError(f"{meta['modality']}: NaN or Inf in {name!r} at rows {bad}")
    for scene_id, r in index.items():
        r = np.asarray(r)
        if len(r) and (r.max() >= rows or r.min() < -1):
            raise ValueError(f"index of {scene_id} points outside the {rows} rows")
    clean_stale_temporaries(path)
    tmp = temporary_path(path)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    specs = {}
    saved = saved or {}
    for name, a in arrays.items():
        dst = tmp / f"{name}.npy"
        if name in saved:
            os.replace(saved[name], dst)
            on_disk = np.load(dst, mmap_mode="r")
            if on_disk.shape != a.shape or on_disk.dtype != a.dtype:
                raise ValueError(f"{saved[name]} holds {on_disk.shape} {on_disk.dtype}, not "
                                 f"the {a.shape} {a.dtype} of array {name!r}")  # fmt: skip
            del on_disk
        else:
            np.save(dst, a)
        specs[name] = {
            "shape": list(a.shape[1:]),
            "dtype": str(a.dtype),
            "sha256": file_sha256(dst),
        }
    full = {
        **meta,
        "cache_version": CACHE_VERSION,
        "rows": rows,
        "arrays": specs,
        "index": {k: [int(x) for x in v] for k, v in index.items()},
    }
    full = json.loads(json.dumps(full))  # the form open_cache will read back
    full[INTEGRITY] = {"finite": True, "meta_sha256": meta_sha256(full)}
    (tmp / "meta.json").write_text(json.dumps(full))
    return replace(tmp, path)


# --- Verification, remembered per file state ------------------------------------------------------


def verified_dir() -> Path:
    """Where verified cache states are remembered: outside every DVC-tracked folder."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mvv-in" / "verified"


def _record_path(path: Path) -> Path:
    key = hashlib.sha256(str(Path(path).resolve()).encode()).hexdigest()[:32]
    return verified_dir() / f"{key}.json"


def _file_state(files: list[Path]) -> dict[str, list[int]]:
    out = {}
    for f in files:
        st = f.stat()
        out[f.name] = [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev]
    return out


def _is_verified(path: Path, state: dict[str, list[int]]) -> bool:
    try:
        rec = json.loads(_record_path(path).read_text())
    except (OSError, ValueError):
        return False
    if rec.get("cache") != str(Path(path).resolve()) or rec.get("state") != state:
        return False
    newest = max(max(s[1], s[2]) for s in state.values())
    return newest < rec.get("recorded_ns", 0) - RACY_NS


def _remember_verified(path: Path, state: dict[str, list[int]], now_ns: int) -> None:
    rec = {"cache": str(Path(path).resolve()), "state": state, "recorded_ns": now_ns}
    with contextlib.suppress(OSError):  # nowhere to remember it: the next open verifies again
        write_text(_record_path(path), json.dumps(rec))


def _verify_meta(path: Path, meta: dict[str, Any], modality: str) -> None:
    """Refuse a meta.json edited after ``write_cache`` wrote it."""
    meta_path = path / "meta.json"
    integrity = meta.get(INTEGRITY)
    if not isinstance(integrity, dict) or integrity.get("meta_sha256") != meta_sha256(meta):
        raise CacheError(
            f"{meta_path} was edited after the cache was written (its content no longer "
            f"matches its checksum); {_rerun(modality)}"
        )
    if integrity.get("finite") is not True:
        raise CacheError(f"{meta_path}: the arrays were never checked finite; {_rerun(modality)}")


def _verify_arrays(path: Path, meta: dict[str, Any], modality: str) -> None:
    """Refuse array files that differ from what ``write_cache`` wrote (and checked finite)."""
    for name, spec in meta["arrays"].items():
        f = path / f"{name}.npy"
        if file_sha256(f) == spec.get("sha256"):
            continue
        what = "its bytes no longer match the checksum in meta.json"
        try:
            bad = non_finite_rows(np.load(f, mmap_mode="r"))
            if bad:
                what = f"it now holds NaN or Inf (rows {bad})"
        except (OSError, ValueError):
            what = "it is truncated or not an array file"
        raise CacheError(f"{f} was changed after the cache was written: {what}; {_rerun(modality)}")


def _check_expected(path: Path, meta: dict[str, Any], expect: dict[str, Any], modality: str):
    for key, want in expect.items():
        want = json.loads(json.dumps(want))  # tuples -> lists, as meta.json holds them
        have = meta.get(key)
        if have == want:
            continue
        if isinstance(have, dict) and isinstance(want, dict):
            diff = sorted(k for k in {*have, *want} if have.get(k) != want.get(k))
            made = ", ".join(f"{key}.{k}={have.get(k)!r}" for k in diff)
            asks = ", ".join(f"{key}.{k}={want.get(k)!r}" for k in diff)
        else:
            made, asks = f"{key}={have!r}", repr(want)
        raise CacheError(
            f"{path}: the cache was made with {made} but the config asks for {asks}; "
            f"{_rerun(modality)}"
        )


def open_cache(path: Path, expect: dict[str, Any] | None = None, mmap: bool = True) -> FeatureCache:
    """Open a cache, refusing one whose metadata disagrees with ``expect`` (encoder, source,
    weights, input size, dataset, numeric path...), or whose files were changed after they were
    written (checksums, verified once per state of the files), with a message naming the stage
    to re-run."""
    path = Path(path)
    meta_path = path / "meta.json"
    modality = (expect or {}).get("modality", path.name)
    if not meta_path.exists():
        raise CacheError(
            f"{meta_path} not found: the {modality} cache is missing or incomplete; {_rerun(modality)}"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CacheError(f"{meta_path} is corrupt ({e}); {_rerun(modality)}") from None
    if not isinstance(meta, dict) or meta.get("cache_version") != CACHE_VERSION:
        have = meta.get("cache_version") if isinstance(meta, dict) else None
        raise CacheError(
            f"{meta_path}: cache version {have} is not {CACHE_VERSION}; {_rerun(modality)}"
        )
    modality = (expect or {}).get("modality") or meta.get("modality", modality)
    if not isinstance(meta.get("arrays"), dict):
        raise CacheError(f"{meta_path} lists no arrays; {_rerun(modality)}")
    files = [meta_path]
    for name in meta["arrays"]:
        f = path / f"{name}.npy"
        if not f.exists():
            raise CacheError(f"{f} is missing; {_rerun(modality)}")
        files.append(f)
    now = time.time_ns()  # before the stat: a change from here on makes the record racy
    state = _file_state(files)
    known = _is_verified(path, state)
    if not known:  # meta.json first: a hand edit is reported as such, not as another config
        _verify_meta(path, meta, modality)
    _check_expected(path, meta, expect or {}, modality)
    if not known:
        _verify_arrays(path, meta, modality)
        _remember_verified(path, state, now)
    arrays = {}
    for name, spec in meta["arrays"].items():
        f = path / f"{name}.npy"
        a = np.load(f, mmap_mode="r" if mmap else None)
        if (len(a), list(a.shape[1:]), str(a.dtype)) != (
            meta["rows"],
            spec["shape"],
            spec["dtype"],
        ):
            raise CacheError(
                f"{f} has shape {a.shape} {a.dtype}, meta.json says ({meta['rows']}, "
                f"{spec['shape']}) {spec['dtype']}; {_rerun(modality)}"
            )
        arrays[name] = a
    return FeatureCache(path, meta, arrays)
