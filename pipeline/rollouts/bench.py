"""Rollout benchmark: frames/s recorded end to end (render, encode, write) against rendering
alone, measured in one run on the same frames and workers; the same recording with the earlier
settings (render in the writing process, LeRobot's default AV1 settings) side by side; the size on
disk per frame; the RGB video's quality (PSNR against the render); and the candidate RGB
encoder settings measured on the same frames (what ``rollouts.rgb_*`` was chosen from).

LeRobot is imported before anything is timed (``lerobot_import_s``, once per run of the stage):
on 1000 frames its import would be a third of the recording, on the stage's 26,000 noise."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.bench import benchmark
from pipeline.config import load_config

CANDIDATES: list[dict] = [
    {
        "rgb_codec": "libsvtav1",
        "rgb_preset": 12,
        "rgb_crf": 30,
        "encoder_threads": 0,
    },  # LeRobot default
    {"rgb_codec": "libsvtav1", "rgb_preset": 12, "rgb_crf": 30, "encoder_threads": 1},
    {"rgb_codec": "libsvtav1", "rgb_preset": 8, "rgb_crf": 30, "encoder_threads": 1},
    {"rgb_codec": "libsvtav1", "rgb_preset": 12, "rgb_crf": 23, "encoder_threads": 1},
    {"rgb_codec": "h264", "rgb_preset": "veryfast", "rgb_crf": 23, "encoder_threads": 1},
    {"rgb_codec": "h264", "rgb_preset": "faster", "rgb_crf": 23, "encoder_threads": 1},
    {"rgb_codec": "h264", "rgb_preset": "ultrafast", "rgb_crf": 23, "encoder_threads": 1},
    {"rgb_codec": "hevc", "rgb_preset": "ultrafast", "rgb_crf": 28, "encoder_threads": 1},
]
"""RGB encoder settings compared on the benchmark's frames (GOP: ``rollouts.video_gop``)."""

PREVIOUS = {
    "workers": 0,
    "rgb_codec": "libsvtav1",
    "rgb_crf": 30,
    "rgb_preset": None,
    "encoder_threads": 0,
}
"""The earlier settings, recorded by today's writer: rendered in the writing process, LeRobot's
AV1 defaults, and LeRobot's row-by-row embedding pass (see ``recording.skip_empty_embedding``)."""


@contextlib.contextmanager
def _replaced(module, name: str, value):
    old = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, old)


def _size_mb(root: Path) -> float:
    return sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 1e6


def psnr_db(decoded: np.ndarray, reference: np.ndarray) -> float:
    """Mean over frames of each frame's PSNR (8-bit RGB, every channel and pixel)."""
    err = (decoded.astype(np.float64) - reference.astype(np.float64)) ** 2
    mse = np.maximum(err.reshape(len(err), -1).mean(axis=1), 1e-10)
    return float(np.mean(10 * np.log10(255.0**2 / mse)))


def decode_rgb(video: Path | bytes) -> np.ndarray:
    """Every frame of a video, in order, as uint8 ``(N, H, W, 3)`` (pyav)."""
    import av

    src = io.BytesIO(video) if isinstance(video, bytes) else str(video)
    with av.open(src) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])


def encode_rgb(frames: np.ndarray, rcfg, fps: int) -> tuple[bytes, float]:
    """``frames`` encoded as the writer's encoder thread does (``encoder.RGBStreamEncoder``), with
    ``rcfg``'s settings; and the process CPU seconds it took (encoder threads included)."""
    from fractions import Fraction

    import av

    from pipeline.rollouts.recording import rgb_encoder

    enc = rgb_encoder(rcfg)
    buf = io.BytesIO()
    cpu = time.process_time()
    with av.open(buf, "w", format="mp4") as out:
        opts = enc.get_codec_options(rcfg.encoder_threads or None, as_strings=True)
        stream = out.add_stream(enc.vcodec, fps, options=opts)
        stream.pix_fmt, stream.width, stream.height = enc.pix_fmt, frames.shape[2], frames.shape[1]
        stream.time_base = Fraction(1, fps)
        for i, rgb in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts, frame.time_base = i, Fraction(1, fps)
            out.mux(stream.encode(frame))
        out.mux(stream.encode())
    return buf.getvalue(), time.process_time() - cpu


def compare_encoders(frames: np.ndarray, rcfg) -> list[dict]:
    out = []
    for change in CANDIDATES:
        c = dataclasses.replace(rcfg, **change)
        data, cpu = encode_rgb(frames, c, rcfg.fps)
        out.append(
            {
                **change,
                "rgb_crf": c.rgb_crf,
                "video_gop": c.video_gop,
                "encode_cpu_ms_per_frame": round(cpu / len(frames) * 1000, 2),
                "mb_per_1000_frames": round(len(data) / len(frames) * 1000 / 1e6, 3),
                "psnr_db": round(psnr_db(decode_rgb(data), frames), 2),
            }
        )
    return out


@benchmark("rollouts")
def bench_rollouts(args) -> dict:
    """Coverage frames of one living room (the largest rooms) at the profile's render size."""
    from pipeline.constants import OBS_RGB
    from pipeline.rollouts import writer
    from pipeline.rollouts.config import rollouts_config
    from pipeline.rollouts.frames import ordered_map, render_frames, render_jobs
    from pipeline.rollouts.plan import EpisodePlan, plan_episodes
    from pipeline.rollouts.recording import describe_video, quiet_video_logs
    from pipeline.rollouts.writer import record
    from pipeline.sim.store import DEFAULT_STORE, get_scene, save_scene

    cfg = load_config(args.profile or "default", args.params)
    scene_id = "FloorPlan201"
    n = 60 if args.quick else 1000
    t = time.perf_counter()
    import lerobot.datasets.lerobot_dataset  # noqa: F401

    import_s = time.perf_counter() - t
    quiet_video_logs()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        save_scene(get_scene(scene_id, cfg, DEFAULT_STORE), tmp / "scenes", cfg)
        rcfg = dataclasses.replace(
            rollouts_config(cfg), policy="coverage", scenes=(scene_id,), splits=("train",)
        )
        previous = dataclasses.replace(rcfg, **PREVIOUS)
        plan = plan_episodes(cfg, rcfg, tmp / "scenes")[0]
        plan = EpisodePlan(**{**dataclasses.asdict(plan), "actions": plan.actions[:n],
                              "states": plan.states[:n]})  # fmt: skip
        n = len(plan.states)
        jobs = [j for _, _, j in render_jobs([plan], cfg.render, rcfg)]
        rgb: list[np.ndarray] = []

        def render_only() -> float:
            rgb.clear()
            t = time.perf_counter()
            with ordered_map(render_frames, jobs, rcfg.workers) as results:
                for frames in results:
                    rgb.extend(f[OBS_RGB] for f in frames)
            return time.perf_counter() - t

        def record_with(r, embedding=writer.skip_empty_embedding) -> tuple[float, Path]:
            out = tmp / f"out{len(list(tmp.glob('out*')))}"
            t = time.perf_counter()
            with _replaced(writer, "skip_empty_embedding", embedding):
                record([plan], cfg, r, out, r.workers, progress=False)
            return time.perf_counter() - t, out / "train"

        # A short recording first: the first in a process pays one-off costs (LeRobot's lazy
        # imports, first writers) that would fall on whichever path went first. Then renders
        # bracket the recordings in the order A B B A (A: this path, B: the previous one), so a
        # machine that speeds up or slows down during the run biases neither side.
        warm = EpisodePlan(**{**dataclasses.asdict(plan), "actions": plan.actions[:32],
                              "states": plan.states[:32]})  # fmt: skip
        record([warm], cfg, rcfg, tmp / "warm", 0, progress=False)
        renders, e2e, e2e_prev = [render_only()], [], []
        for this_first in (True, False):
            for r in (rcfg, previous) if this_first else (previous, rcfg):
                if r is rcfg:
                    t, root = record_with(rcfg)
                    e2e.append(t)
                else:
                    t, root_prev = record_with(previous, contextlib.nullcontext)
                    e2e_prev.append(t)
            renders.append(render_only())
        rendered = np.stack(rgb)
        (video,) = (root / "videos" / OBS_RGB).rglob("*.mp4")
        psnr = psnr_db(decode_rgb(video), rendered)
        (video_prev,) = (root_prev / "videos" / OBS_RGB).rglob("*.mp4")
        psnr_prev = psnr_db(decode_rgb(video_prev), rendered)
        size, videos = _size_mb(root), _size_mb(root / "videos")
        size_prev = _size_mb(root_prev)
        candidates = compare_encoders(rendered, rcfg)
    render_fps = n / np.mean(renders)
    e2e_fps = n / np.mean(e2e)
    return {
        "profile": cfg.profile,
        "frames": n,
        "width": cfg.render.width,
        "height": cfg.render.height,
        "workers": rcfg.workers,
        "cpus": os.cpu_count(),
        "rgb_encoder": describe_video(rcfg),
        "lerobot_import_s": round(import_s, 2),
        "render_fps": round(render_fps, 1),
        "render_s": [round(t, 2) for t in renders],
        "end_to_end_fps": round(e2e_fps, 1),
        "end_to_end_over_render": round(e2e_fps / render_fps, 3),
        "end_to_end_s": [round(t, 2) for t in e2e],
        "rgb_psnr_db": round(psnr, 2),
        "mb_per_1000_frames": round(size / n * 1000, 2),
        "video_mb_per_1000_frames": round(videos / n * 1000, 2),
        "previous_end_to_end_fps": round(n / np.mean(e2e_prev), 1),
        "previous_end_to_end_over_render": round(n / np.mean(e2e_prev) / render_fps, 3),
        "previous_end_to_end_s": [round(t, 2) for t in e2e_prev],
        "speedup_vs_previous": round(np.mean(e2e_prev) / np.mean(e2e), 3),
        "previous_rgb_psnr_db": round(psnr_prev, 2),
        "previous_mb_per_1000_frames": round(size_prev / n * 1000, 2),
        "rgb_candidates": candidates,
    }
