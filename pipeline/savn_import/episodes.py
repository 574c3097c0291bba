"""SAVN's episodes read back from an imported scene store: the evaluation list when
``scenes.source`` is ``savn``."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.config import PipelineConfig
from pipeline.savn_import.layout import EPISODE_SPLITS, episodes_file
from pipeline.savn_import.release import SavnFormatError
from pipeline.sim.episodes import Episode


def read_episode_list(path: Path, scenes: list) -> list[Episode]:
    """Imported episodes of the given scenes (``pipeline.sim.episodes.Episode``), checked
    against them: the evaluation list instead of the seeded sample."""
    by_id = {s.id: s for s in scenes}
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        e = Episode(**json.loads(line))
        scene = by_id.get(e.scene_id)
        if scene is None:
            continue
        if scene.graph.key(e.start_state) != e.start_key:
            raise SavnFormatError(
                f"{path}: line {n}: start {e.start_key} is not state {e.start_state} of {e.scene_id}; re-run the import"
            )
        out.append(e)
    return out


def release_episodes(cfg: PipelineConfig, split: str, store: Path) -> tuple[list, list[Episode]]:
    """The scenes and SAVN's episodes of ``split`` from an imported store: the evaluation list
    when ``scenes.source`` is ``savn`` (the scenes are those of the episodes, whatever split
    this project's numbering gives them)."""
    from pipeline.sim.store import load_scene

    path = episodes_file(store, split)
    if split not in EPISODE_SPLITS or not path.exists():
        raise SavnFormatError(
            f"{path} not found: SAVN's release has val and test episodes; run "
            f"`dvc repro scenes` (scenes.source: savn) or `python -m pipeline import-savn SRC`"
        )
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    ids = sorted({r["scene_id"] for r in rows})
    missing = [sid for sid in ids if not (Path(store) / sid).is_dir()]
    if missing:
        raise SavnFormatError(f"{path}: scenes {missing} are not in {store}; re-run the import")
    scenes = [load_scene(Path(store) / sid, cfg) for sid in ids]
    return scenes, read_episode_list(path, scenes)
