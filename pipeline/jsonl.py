"""JSON Lines files (episode logs, recognised commands), read with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.errors import UserError


def read_jsonl(path: Path | str, mend: str) -> list[dict[str, Any]]:
    """Every line of ``path`` as a dict; a missing file, a torn or non-object line is an error
    naming the file, the line and ``mend`` (the command that rewrites it)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"{path} not found; {mend}") from None
    except IsADirectoryError:
        raise UserError(f"{path} is a folder, not a JSON Lines file; {mend}") from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise UserError(
                f"{path}:{n}: not valid JSON ({e.msg}); the file is torn; {mend}"
            ) from None
        if not isinstance(obj, dict):
            raise UserError(f"{path}:{n}: expected a JSON object, got {type(obj).__name__}; {mend}")
        out.append(obj)
    return out
