"""Rollout benchmark: frames/s recorded end to end (render, encode, write) against rendering
alone, measured in one run on the same frames and workers, and the size on disk per frame."""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

from pipeline.bench import benchmark
from pipeline.config import load_config


def _size_mb(root: Path) -> float:
    return sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 1e6


@benchmark("rollouts")
def bench_rollouts(args) -> dict:
    """Coverage frames of one living room (the largest rooms) at the profile's render size."""
    from pipeline.rollouts.config import rollouts_config
    from pipeline.rollouts.writer import (
        EpisodePlan,
        ordered_map,
        plan_episodes,
        record,
        render_frames,
        render_jobs,
    )
    from pipeline.sim.store import DEFAULT_STORE, get_scene, save_scene

    cfg = load_config(args.profile or "default", args.params)
    scene_id = "FloorPlan201"
    n = 60 if args.quick else 1000
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        save_scene(get_scene(scene_id, cfg, DEFAULT_STORE), tmp / "scenes", cfg)
        rcfg = dataclasses.replace(
            rollouts_config(cfg), policy="coverage", scenes=(scene_id,), splits=("train",)
        )
        plan = plan_episodes(cfg, rcfg, tmp / "scenes")[0]
        plan = EpisodePlan(**{**dataclasses.asdict(plan), "actions": plan.actions[:n],
                              "states": plan.states[:n]})  # fmt: skip
        n = len(plan.states)
        jobs = [j for _, _, j in render_jobs([plan], cfg.render, rcfg)]

        def render_only() -> float:
            t = time.perf_counter()
            for _ in ordered_map(render_frames, jobs, rcfg.workers):
                pass
            return time.perf_counter() - t

        # Render, record, render again: the mean of the two renders brackets the recording, so a
        # machine that speeds up or slows down during the run biases neither side.
        r1 = render_only()
        t = time.perf_counter()
        record([plan], cfg, rcfg, tmp / "out", rcfg.workers, progress=False)
        e2e = time.perf_counter() - t
        r2 = render_only()
        size = _size_mb(tmp / "out" / "train")
        videos = _size_mb(tmp / "out" / "train" / "videos")
    render_fps = n / ((r1 + r2) / 2)
    e2e_fps = n / e2e
    return {
        "profile": cfg.profile,
        "frames": n,
        "width": cfg.render.width,
        "height": cfg.render.height,
        "workers": rcfg.workers,
        "cpus": os.cpu_count(),
        "render_fps": round(render_fps, 1),
        "end_to_end_fps": round(e2e_fps, 1),
        "ratio": round(e2e_fps / render_fps, 3),
        "mb_per_1000_frames": round(size / n * 1000, 2),
        "video_mb_per_1000_frames": round(videos / n * 1000, 2),
    }
