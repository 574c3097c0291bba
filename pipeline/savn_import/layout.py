"""Where the import's files lie in the scene store: names the stages that read them share."""

from __future__ import annotations

from pathlib import Path

EPISODE_SPLITS = ("val", "test")
"""The splits SAVN's release has episodes of."""
IMPORT_REPORT = "savn_import.json"
GLOVE_TABLE = "savn_glove_300d.json"
"""The targets' 300-d GloVe vectors (class -> list of floats), when the release has them."""


def episodes_file(store: Path, split: str) -> Path:
    """Where the imported SAVN episodes of ``split`` are kept in the scene store."""
    return Path(store) / f"savn_episodes_{split}.jsonl"
