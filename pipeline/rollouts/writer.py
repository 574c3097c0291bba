"""Render exploration rollouts and record them as LeRobot v3 datasets, one per split.

Lifecycle: plan every episode from the stored scene graphs (cheap, in this process), render
fixed chunks of frames in worker processes, and write them here in plan order, so the data do
not depend on the number of workers. Everything goes to a temporary folder renamed into place
at the end: an interrupted run leaves nothing a later stage can take for a finished dataset.

Layout of ``OUT/SPLIT/`` (a LeRobot dataset): LeRobot's own ``meta/``, ``data/``, ``videos/``,
plus ``meta/scenes/ID/`` (copies of the scene folders: graph, grid, visibility map, objects)
and ``meta/rollouts.json`` (episodes, settings, provenance), written last.

Same inputs, same bytes: depth is a parquet column of whole millimetres (exact, no codec), and
the only video (RGB, ``rollouts.rgb_codec``) is encoded the same way on every run, so DVC sees no
change when nothing changed.

Where the time goes (``python -m pipeline bench rollouts``): rendering, in a worker process
(``rollouts.workers: 1``) while this one writes; here, LeRobot's bookkeeping, lightened where it
cost more than the rendering: its video encoder's per-frame statistics and PIL copies
(``encoder.RGBStreamEncoder`` instead), its episode statistics sorted after the last frame
(``recording.counted_stats``: value counts added as chunks arrive), its parquet dictionaries on
pixel columns (``recording.parquet_options``) and its row-by-row embedding pass
(``recording.skip_empty_embedding``). One run per output at a time (a lock beside it); what a
killed run left (``OUT.PID.tmp``) is removed by the next one.

Modules: ``layout`` (what a dataset holds: metadata paths, repo ids, a frame's features),
``plan`` (the episodes), ``frames`` (rendering, in worker processes), ``recording`` (LeRobot's
video settings and what the writer changes in its dataset writer); here, the recording of the
planned episodes and the stage around it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from pathlib import Path

from pipeline.config import ConfigError, PipelineConfig
from pipeline.outputs import (
    clean_stale_temporaries,
    output_lock,
    replace,
    temporary_path,
    write_text,
)
from pipeline.provenance import execution_keys, file_fingerprint, provenance
from pipeline.rollouts.config import RolloutsConfig
from pipeline.rollouts.frames import ordered_map, render_frames, render_jobs
from pipeline.rollouts.layout import (
    FORMAT_VERSION,
    ROLLOUTS_META,
    SCENES_META,
    features,
    repo_id,
    task_text,
)
from pipeline.rollouts.plan import EpisodePlan, plan_episodes

# ``record`` finds these here: the benchmark and tests replace them on this module.
from pipeline.rollouts.recording import (
    VIDEO_BACKEND,
    counted_stats,
    describe_video,
    parquet_options,
    quiet_video_logs,
    rgb_encoder,
    skip_empty_embedding,
)
from pipeline.rollouts.stats import EpisodeCounts

DEFAULT_OUT = Path("datasets/rollouts")


class DatasetExistsError(ValueError):
    """The output is there already and the run was not asked to replace it."""


def _recording_class():
    """LeRobotDataset whose streaming encoder is ``encoder.RGBStreamEncoder`` (LeRobot builds
    it in ``_build_streaming_encoder``; ``_create`` checks that it did)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from pipeline.rollouts.encoder import RGBStreamEncoder

    class Recording(LeRobotDataset):
        @staticmethod
        def _build_streaming_encoder(fps, rgb_encoder, depth_encoder, queue_size, threads):
            return RGBStreamEncoder(fps, rgb_encoder, threads)

    return Recording


def _create(root: Path, split: str, cfg: PipelineConfig, rcfg: RolloutsConfig):
    from pipeline.rollouts.encoder import RGBStreamEncoder

    ds = _recording_class().create(
        repo_id(split),
        rcfg.fps,
        features(cfg.render, rcfg.max_objects, rcfg.appearances),
        root=root,
        use_videos=True,
        video_backend=VIDEO_BACKEND,
        # Encode while frames arrive, in a thread beside the writer's Python work (PyAV releases
        # the GIL), instead of writing PNGs first and encoding at the end.
        streaming_encoding=True,
        rgb_encoder=rgb_encoder(rcfg),
        encoder_threads=rcfg.encoder_threads or None,
    )
    encoder = getattr(getattr(ds, "writer", None), "_streaming_encoder", None)
    if not isinstance(encoder, RGBStreamEncoder):
        from importlib.metadata import version

        raise RuntimeError(
            f"LeRobot {version('lerobot')} did not take the rollout writer's video encoder "
            f"(its writer has {type(encoder).__name__} instead of RGBStreamEncoder): adapt "
            f"_recording_class in {__file__} to how it builds its streaming encoder now"
        )
    return ds


def record(
    plans: list[EpisodePlan],
    cfg: PipelineConfig,
    rcfg: RolloutsConfig,
    out_dir: Path,
    workers: int,
    progress: bool = True,
) -> dict[str, list[dict]]:
    """Render and write ``plans`` into ``out_dir/SPLIT`` (LeRobot datasets, finalised)."""
    from tqdm import tqdm

    quiet_video_logs()
    if progress:
        print(describe_video(rcfg), file=sys.stderr)
    total = sum(len(p.states) for p in plans)
    bar = tqdm(total=total, desc="rollout frames", file=sys.stderr, disable=not progress)
    episodes: dict[str, list[dict]] = {}
    ds, split, index = None, None, 0
    jobs = list(render_jobs(plans, cfg.render, rcfg))
    render = ordered_map(render_frames, (j for _, _, j in jobs), workers)
    counts = EpisodeCounts(features(cfg.render, rcfg.max_objects, rcfg.appearances))
    with (
        render as results,
        skip_empty_embedding(),
        parquet_options(),
        counted_stats(counts) as counting,
    ):
        try:
            for e, last, _ in jobs:
                p = plans[e]
                if p.split != split:
                    # Before this chunk's frames are awaited: the first dataset's creation
                    # (LeRobot's import included) overlaps the render workers' start-up.
                    if ds is not None:
                        ds.finalize()
                    split, index = p.split, 0
                    ds = _create(out_dir / split, split, cfg, rcfg)
                    episodes[split] = []
                task = task_text(p.room_type)
                frames = next(results)
                if counting:
                    counts.add(frames)
                for f in frames:
                    ds.add_frame({**f, "task": task})
                bar.update(len(frames))
                if last:
                    ds.save_episode()
                    episodes[split].append(
                        {
                            "episode_index": len(episodes[split]),
                            "scene_id": p.scene_id,
                            "room_type": p.room_type,
                            "number": p.number,
                            **({"appearance": p.appearance} if rcfg.appearances > 1 else {}),
                            "policy": rcfg.policy,
                            "start_key": p.start_key,
                            "length": len(p.states),
                            "from_index": index,
                            "to_index": index + len(p.states),
                        }
                    )
                    index += len(p.states)
        finally:
            bar.close()
            if ds is not None:
                ds.finalize()
    return episodes


def write_rollouts(
    cfg: PipelineConfig,
    rcfg: RolloutsConfig,
    store: Path,
    out: Path = DEFAULT_OUT,
    overwrite: bool = False,
    workers: int | None = None,
    progress: bool = True,
) -> dict:
    """The whole stage: plan, record, attach scene metadata and provenance, rename into place."""
    out = Path(out)
    with output_lock(out, "rollouts"):
        clean_stale_temporaries(out)
        if out.exists() and not overwrite:
            raise DatasetExistsError(
                f"{out} exists: pass --overwrite to replace it (or let `dvc repro` remove it)"
            )
        return _write_rollouts(cfg, rcfg, Path(store), out, workers, progress)


def _write_rollouts(cfg, rcfg, store: Path, out: Path, workers, progress: bool) -> dict:
    if not store.is_dir():
        raise FileNotFoundError(f"scene store {store} is missing: run `dvc repro scenes` first")
    plans = plan_episodes(cfg, rcfg, store)
    if not plans:
        raise ConfigError(f"profile {cfg.profile!r} has no scenes in splits {list(rcfg.splits)}")
    workers = rcfg.workers if workers is None else workers
    tmp = temporary_path(out)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        episodes = record(plans, cfg, rcfg, tmp, workers, progress)
        summary = {"splits": {}}
        for split, eps in episodes.items():
            summary["splits"][split] = _attach_metadata(tmp / split, split, eps, cfg, rcfg, store)
        summary["provenance"] = provenance(cfg, stage="rollouts", inputs=_inputs(store, plans))
        (tmp / "manifest.json").write_text(json.dumps(summary, indent=1))
        replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def _inputs(store: Path, plans: list[EpisodePlan]) -> dict[str, str]:
    ids = sorted({p.scene_id for p in plans})
    return {f"{store / i}/tables.npz": file_fingerprint(store / i / "tables.npz") for i in ids}


STATS = "meta/stats.json"


def canonical_stats(root: Path) -> None:
    """Rewrite LeRobot's ``meta/stats.json`` with its keys sorted. LeRobot builds it from sets
    of feature names, whose order follows Python's per-process string hash, so two identical
    runs would otherwise write the same numbers in another order (other bytes for DVC)."""
    path = Path(root) / STATS
    if path.exists():
        stats = json.loads(path.read_text())
        write_text(path, json.dumps(stats, indent=4, ensure_ascii=False, sort_keys=True))


def _attach_metadata(
    root: Path, split: str, eps: list[dict], cfg: PipelineConfig, rcfg: RolloutsConfig, store: Path
) -> dict:
    canonical_stats(root)
    scenes = sorted({e["scene_id"] for e in eps})
    for sid in scenes:
        shutil.copytree(store / sid, root / SCENES_META / sid)
    frames = sum(e["length"] for e in eps)
    execution = execution_keys("rollouts")
    meta = {
        "format_version": FORMAT_VERSION,
        "repo_id": repo_id(split),
        "split": split,
        "total_frames": frames,
        "scenes": {
            sid: {"room_type": next(e["room_type"] for e in eps if e["scene_id"] == sid)}
            for sid in scenes
        },
        "episodes": eps,
        "rollouts": {k: v for k, v in dataclasses.asdict(rcfg).items() if k not in execution},
        "render": dataclasses.asdict(cfg.render),
        "provenance": provenance(cfg, stage="rollouts", inputs={}),
    }
    # Written last: its presence marks the split as complete.
    (root / ROLLOUTS_META).write_text(json.dumps(meta, indent=1))
    return {"frames": frames, "episodes": len(eps), "scenes": scenes}
