"""The RGB video encoder the rollout writer gives LeRobot in place of its streaming encoder.

LeRobot's ``StreamingVideoEncoder`` encodes in a thread while frames arrive, which is what the
writer wants, but it costs more than the encoding: per frame it copies the image, converts it
through PIL and updates running statistics whose histograms are 5,000 sorted bins per channel
(about two thirds of that thread's time at 128x128, more than x264 itself), and when its queue
is full it drops frames with only a log line. This one keeps the same interface
(``start_episode``, ``feed_frame``, ``finish_episode``, ``cancel_episode``, ``close``) and the
same files and statistics LeRobot stores, and differs in three ways:

- frames are never dropped: the queue has no bound (a whole episode of 128x128 RGB frames is
  49 KB a frame), so ``feed_frame`` never waits and never loses one;
- frames go to PyAV as they are (``VideoFrame.from_ndarray``), not copied nor through PIL: the
  writer hands over arrays it does not touch again;
- the statistics count each channel's 256 values (``np.bincount``) and are turned into LeRobot's
  (min, max, mean, std, quantiles, count in pixels) once, at the end of the episode, by LeRobot's
  own ``RunningQuantileStats`` from those exact counts: min, max, mean and std are exact, and the
  quantiles are LeRobot's interpolation in its 5,000 bins over the episode's range.
"""

from __future__ import annotations

import queue
import shutil
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np

from pipeline.rollouts.stats import channel_counts, stats_from_counts


class _EpisodeEncoder(threading.Thread):
    """Encodes one episode's frames of one camera from a queue into ``path`` and counts their
    values; ``None`` in the queue ends the episode."""

    def __init__(self, path: Path, fps: int, encoder, threads: int | None):
        super().__init__(daemon=True, name=f"encode {path.name}")
        self.path, self.fps, self.encoder, self.threads = path, fps, encoder, threads
        self.frames: queue.SimpleQueue = queue.SimpleQueue()
        self.cancelled = threading.Event()
        self.counts: np.ndarray | None = None
        self.frame_count = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        import av

        container = stream = None
        try:
            while (rgb := self.frames.get()) is not None:
                if self.cancelled.is_set():
                    continue
                if container is None:
                    container = av.open(str(self.path), "w")
                    opts = self.encoder.get_codec_options(self.threads, as_strings=True)
                    stream = container.add_stream(self.encoder.vcodec, self.fps, options=opts)
                    stream.pix_fmt = self.encoder.pix_fmt
                    stream.height, stream.width = rgb.shape[:2]
                    stream.time_base = Fraction(1, self.fps)
                    self.counts = np.zeros((rgb.shape[2], 256), np.int64)
                frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
                frame.pts, frame.time_base = self.frame_count, Fraction(1, self.fps)
                container.mux(stream.encode(frame))
                self.counts += channel_counts(rgb)
                self.frame_count += 1
            if stream is not None and not self.cancelled.is_set():
                container.mux(stream.encode())
        except BaseException as e:  # handed to the writer's thread by finish_episode
            self.error = e
        finally:
            if container is not None:
                container.close()


class RGBStreamEncoder:
    """Drop-in for LeRobot's ``StreamingVideoEncoder`` (RGB cameras only): see the module."""

    def __init__(self, fps: int, rgb_encoder, encoder_threads: int | None = None):
        self.fps = fps
        self._rgb_encoder = rgb_encoder
        self._encoder_threads = encoder_threads
        self._threads: dict[str, _EpisodeEncoder] = {}
        self._dropped_frames: dict[str, int] = {}
        """Always empty: nothing is dropped (what the writer's guard reads)."""

    def start_episode(
        self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None
    ) -> None:
        if depth_video_keys:
            raise ValueError(f"depth videos {depth_video_keys} are not recorded by this encoder")
        self.cancel_episode()
        for key in video_keys:
            path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}.mp4"
            t = _EpisodeEncoder(path, self.fps, self._rgb_encoder, self._encoder_threads)
            t.start()
            self._threads[key] = t

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        t = self._threads.get(video_key)
        if t is None:
            raise RuntimeError(f"no episode is being encoded for {video_key}")
        if t.error is not None or not t.is_alive():
            raise RuntimeError(f"the encoder of {video_key} stopped: {t.error!r}")
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(
                f"{video_key}: expected (H, W, 3) uint8, got {image.dtype} {image.shape}"
            )
        t.frames.put(image)

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        threads, self._threads = self._threads, {}
        for t in threads.values():
            t.frames.put(None)
        results = {}
        for key, t in threads.items():
            t.join()
            if t.error is not None:
                raise RuntimeError(f"encoding {key} failed: {t.error!r}") from t.error
            stats = stats_from_counts(t.counts) if t.frame_count >= 2 else None
            results[key] = (t.path, stats)
        return results

    def cancel_episode(self) -> None:
        threads, self._threads = self._threads, {}
        for t in threads.values():
            t.cancelled.set()
            t.frames.put(None)
        for t in threads.values():
            t.join()
            shutil.rmtree(t.path.parent, ignore_errors=True)

    def close(self) -> None:
        self.cancel_episode()
