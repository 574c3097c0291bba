"""Writing a stage's outputs safely: one writer per output, unique temporaries, atomic renames.

Every stage that writes an output folder or file (rollouts, featurize caches, training's model
folder, evaluation folders, the report) does so as::

    with output_lock(out):            # a second process on the same output is refused
        clean_stale_temporaries(out)  # what a killed run left behind
        tmp = temporary_path(out)     # OUT.<pid>.tmp: unique per process
        ...write into tmp...
        replace(tmp, out)             # atomic rename (a folder is swapped in)

``write_text`` / ``write_bytes`` do the last three steps for one file, ``writing_folder`` for a
folder.

Locks are ``filelock`` files beside the output (``.NAME.lock``), so they work across processes
on one machine and are released when the process dies.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

from filelock import FileLock, Timeout

from pipeline.errors import UserError

_TMP = re.compile(r"^(?P<name>.+)\.(?P<pid>\d+)\.tmp$")


class OutputBusyError(UserError):
    """Another process is writing the same output."""


def lock_path(out: Path | str) -> Path:
    out = Path(out)
    return out.with_name(f".{out.name}.lock")


@contextlib.contextmanager
def output_lock(out: Path | str, what: str = "") -> Iterator[None]:
    """Hold the lock of ``out`` for the block; refuse at once when another process holds it."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(lock_path(out), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise OutputBusyError(
            f"{out} is being written by another process{f' ({what})' if what else ''} "
            f"(lock {lock_path(out)}); wait for it to finish, or stop it, then run again"
        ) from None
    try:
        yield
    finally:
        lock.release()


def temporary_path(out: Path | str, suffix: str = "") -> Path:
    """``OUT.<pid>.tmp`` (plus ``suffix``): unique per process, found by
    :func:`clean_stale_temporaries` once that process is gone."""
    out = Path(out)
    return out.with_name(f"{out.name}.{os.getpid()}.tmp{suffix}")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temporaries(out: Path | str) -> list[Path]:
    """Remove ``OUT.<pid>.tmp*`` left by processes that no longer run; returns what went."""
    out = Path(out)
    if not out.parent.exists():
        return []
    gone = []
    for p in out.parent.iterdir():
        stem = p.name
        for ext in (".old", ".png", ".json", ".npz", ".pt", ".jsonl"):
            stem = stem.removesuffix(ext)
        m = _TMP.match(stem)
        if not m or m["name"] != out.name or _alive(int(m["pid"])):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        gone.append(p)
    return gone


def replace(tmp: Path | str, out: Path | str) -> Path:
    """Move ``tmp`` to ``out`` atomically; a folder at ``out`` is swapped out first."""
    tmp, out = Path(tmp), Path(out)
    if out.is_dir() and not out.is_symlink():
        old = out.with_name(f"{out.name}.{os.getpid()}.tmp.old")
        if old.exists():  # left by an earlier process that had the same pid
            shutil.rmtree(old)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        os.replace(tmp, out)
    return out


def write_bytes(path: Path | str, data: bytes | memoryview) -> Path:
    """Write a file atomically (unique temporary, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    tmp.write_bytes(data)
    return replace(tmp, path)


def write_torch(path: Path | str, obj) -> Path:
    """``torch.save(obj)`` written atomically. Saved through a buffer: torch names the archive's
    records after the file it writes, and a temporary's name holds the process id, which would
    change the bytes from run to run."""
    import io

    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return write_bytes(path, buf.getvalue())


def write_text(path: Path | str, text: str) -> Path:
    """Write a text file atomically (unique temporary, then rename)."""
    return write_bytes(path, text.encode())


@contextlib.contextmanager
def writing_folder(out: Path | str, create: bool = True) -> Iterator[Path]:
    """A fresh temporary folder to fill; it replaces ``out`` atomically when the block ends
    (and is removed when the block raises). ``create=False`` leaves making the folder to the
    block (for a writer that refuses a folder that exists); its parent is made either way."""
    out = Path(out)
    tmp = temporary_path(out)
    if tmp.exists():
        shutil.rmtree(tmp)
    if create:
        tmp.mkdir(parents=True)
    else:
        tmp.parent.mkdir(parents=True, exist_ok=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    replace(tmp, out)
