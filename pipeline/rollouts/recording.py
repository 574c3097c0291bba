"""How LeRobot records the rollouts: the RGB video's encoder settings and backend, its logs
kept quiet, and what the writer changes in LeRobot's dataset writer while recording (no empty
embedding pass, its own parquet options, statistics from counted values)."""

from __future__ import annotations

import os
from contextlib import contextmanager

from pipeline.constants import OBS_RGB, SCENE_ID, STATE_KEY
from pipeline.rollouts.config import RolloutsConfig
from pipeline.rollouts.stats import EpisodeCounts

VIDEO_BACKEND = "pyav"
"""Decoder LeRobot is told to use: torchcodec's libraries do not load here (and would log a
traceback per dataset while LeRobot probes them)."""


def rgb_encoder(rcfg: RolloutsConfig):
    """LeRobot's encoder settings of the RGB video (its streaming encoder thread applies them)."""
    from lerobot.configs.video import RGBEncoderConfig

    # x265 prints its banner through its own logger, which only its parameters quiet.
    extra = {"x265-params": "log-level=error"} if rcfg.rgb_codec == "hevc" else {}
    return RGBEncoderConfig(
        vcodec=rcfg.rgb_codec,
        crf=rcfg.rgb_crf,
        g=rcfg.video_gop,
        preset=rcfg.rgb_preset,
        extra_options=extra,
    )


def quiet_video_logs() -> None:
    """Keep the stage's log to what matters: SVT-AV1 prints a banner of ~20 lines per episode to
    stderr (its own logger, not libav's; ``SVT_LOG`` is read when an encoder opens); libav's
    level decides the rest (x264 prints its statistics at info); and the ``datasets`` library
    draws a progress bar per saved episode."""
    import av

    import datasets

    os.environ.setdefault("SVT_LOG", "1")  # errors only
    av.logging.set_libav_level(av.logging.ERROR)
    datasets.disable_progress_bars()


def describe_video(rcfg: RolloutsConfig) -> str:
    enc = rgb_encoder(rcfg)
    threads = rcfg.encoder_threads or "auto"
    return (
        f"rollouts: {OBS_RGB} encoded while recording as {enc.vcodec} "
        f"(crf {enc.crf}, preset {enc.preset}, gop {enc.g}, {enc.pix_fmt}, {threads} thread(s)); "
        f"video backend {VIDEO_BACKEND}"
    )


@contextmanager
def skip_empty_embedding():
    """While recording, LeRobot's ``embed_images`` returns a dataset without image features
    unchanged, instead of mapping ``datasets``' embed_table_storage over it row by row (which
    copies every column of every frame to embed nothing: about a third of the writer's time per
    frame at 128x128). With no feature to embed, that function only rebuilds the same table: the
    data written are the same, and only the ``datasets`` fingerprint of that map is missing from
    the parquet schema's metadata (a test compares them). A LeRobot without the function is left
    alone."""
    try:
        import lerobot.datasets.dataset_writer as dataset_writer
        from datasets.features.features import require_storage_embed

        original = dataset_writer.embed_images
    except (ImportError, AttributeError):
        yield
        return

    def embed_images(dataset):
        if any(require_storage_embed(f) for f in dataset.features.values()):
            return original(dataset)
        return dataset

    dataset_writer.embed_images = embed_images
    try:
        yield
    finally:
        dataset_writer.embed_images = original


PARQUET_OPTIONS = {"compression": "zstd", "use_dictionary": [STATE_KEY, SCENE_ID]}
"""How the frames' parquet files are written: zstd, dictionary pages only for the string columns.
LeRobot's snappy with a dictionary for every column spends most of its time trying dictionaries
on the depth and mask pixels; this writes them in under half the time and 20 % smaller."""


class _ParquetModule:
    """``pyarrow.parquet`` as LeRobot's writer sees it under ``parquet_options``: the same but
    for the options of its ``ParquetWriter``."""

    def __init__(self, module, options: dict):
        self._module, self._options = module, options

    def __getattr__(self, name):
        return getattr(self._module, name)

    def ParquetWriter(self, where, schema, **kwargs):  # noqa: N802 (pyarrow's name)
        return self._module.ParquetWriter(where, schema, **{**kwargs, **self._options})


@contextmanager
def parquet_options(options: dict = PARQUET_OPTIONS):
    """While recording, LeRobot's writer opens its parquet files with ``options`` (the data are
    the same, read back by any parquet reader; a LeRobot without ``dataset_writer.pq`` is left
    alone)."""
    try:
        import lerobot.datasets.dataset_writer as dataset_writer

        module = dataset_writer.pq
    except (ImportError, AttributeError):
        yield
        return
    dataset_writer.pq = _ParquetModule(module, options)
    try:
        yield
    finally:
        dataset_writer.pq = module


@contextmanager
def counted_stats(counts: EpisodeCounts):
    """While recording, LeRobot's ``compute_episode_stats`` takes the statistics of the integer
    image features (depth, masks) from ``counts`` (value counts added chunk by chunk, see
    ``stats.py``) instead of sorting every column of the episode after its last frame; its own
    code computes the rest. The value is whether it does (a LeRobot without the function is left
    alone, and then nothing needs counting)."""
    try:
        import lerobot.datasets.dataset_writer as dataset_writer

        original = dataset_writer.compute_episode_stats
    except (ImportError, AttributeError):
        yield False
        return

    def compute_episode_stats(episode_data, features, quantile_list=None):
        counted = set(counts.counts) if quantile_list is None else set()
        rest = {k: v for k, v in episode_data.items() if k not in counted}
        stats = original(rest, features, quantile_list)
        for k in counted & set(episode_data):
            stats[k] = counts.feature_stats(k, len(episode_data[k]))
        counts.reset()
        return {k: stats[k] for k in episode_data if k in stats}

    dataset_writer.compute_episode_stats = compute_episode_stats
    try:
        yield True
    finally:
        dataset_writer.compute_episode_stats = original
