"""Checkpoints: what a training run saves (``last.pt``, ``best.pt``) and how it is read back.

A checkpoint holds the resolved config, the cache shapes and fingerprints, the model, the
learned loss, the optimizer and the loop state; the same run gives the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import torch

from pipeline.config import dumps
from pipeline.errors import UserError
from pipeline.outputs import write_torch

REQUIRED = ("config", "shapes", "inputs", "model", "state")


def save_checkpoint(path: Path, record: dict) -> None:
    """Write ``record`` to ``path`` atomically, the same bytes from any process."""
    write_torch(path, record)


def load_checkpoint(path: Path, device, mend: str) -> dict:
    """``torch.load`` of a checkpoint, with a clear error (naming ``mend``) for a file that is
    truncated, empty or not a checkpoint."""
    try:
        ck = torch.load(path, map_location=device, weights_only=False)
    except FileNotFoundError:
        raise UserError(f"{path} not found; {mend}") from None
    except Exception as e:  # torch raises several types for a damaged zip or pickle
        raise UserError(
            f"{path} is not a readable checkpoint ({type(e).__name__}: {e}); {mend}"
        ) from None
    missing = [k for k in REQUIRED if k not in ck]
    if not isinstance(ck, dict) or missing:
        raise UserError(f"{path} is not an MVV-IN checkpoint (lacks {missing}); {mend}")
    return ck


def check_resumable(ck: dict, path: Path, resolved: dict, shapes: dict, inputs: dict) -> None:
    """Refuse to resume from a checkpoint made with other settings or other feature caches."""
    if dumps(ck["config"]) != dumps(resolved) or ck["shapes"] != shapes:
        changed = changed_settings({"config": ck["config"], "shapes": ck["shapes"]},
                                   {"config": resolved, "shapes": shapes})  # fmt: skip
        raise UserError(
            f"{path} was made with other settings ({changed}); pass --fresh to start over"
        )
    if dumps(ck["inputs"]) != dumps(inputs):
        raise UserError(
            f"{path} was trained on other feature caches ({changed_input(ck['inputs'], inputs)}); "
            f"pass --fresh to start over on the current ones"
        )


ABSENT = "(absent)"


def flatten(d, prefix: str = "") -> dict[str, object]:
    """A nested dict as ``{"a.b.c": leaf}`` (lists and other values are leaves)."""
    if not isinstance(d, dict) or not d:
        return {prefix: d}
    out = {}
    for k, v in d.items():
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def changed_settings(old: dict, new: dict, limit: int = 3) -> str:
    """The settings that differ between two records, as ``key: then, now`` for the first
    ``limit`` dotted keys in order and a count of the rest (a key one of them lacks, e.g. a
    setting added after the checkpoint was made, shows as ``(absent)``)."""
    a, b = flatten(old), flatten(new)
    keys = [k for k in sorted(set(a) | set(b)) if k not in a or k not in b or a[k] != b[k]]

    def shown_value(d: dict, k: str) -> str:
        return repr(d[k]) if k in d else ABSENT

    shown = [f"{k}: {shown_value(a, k)} then, {shown_value(b, k)} now" for k in keys[:limit]]
    more = f"; {len(keys) - limit} more" if len(keys) > limit else ""
    return "; ".join(shown) + more if keys else "?"


def changed_input(old: dict, new: dict) -> str:
    """The first differing fingerprint between two ``inputs`` records, as ``split/m/key``."""
    for split in sorted(set(old) | set(new)):
        for m in sorted(set(old.get(split, {})) | set(new.get(split, {}))):
            a, b = old.get(split, {}).get(m, {}), new.get(split, {}).get(m, {})
            for k in sorted(set(a) | set(b)):
                if a.get(k) != b.get(k):
                    return f"{split}/{m} {k}: {a.get(k)!r} then, {b.get(k)!r} now"
    return "?"
