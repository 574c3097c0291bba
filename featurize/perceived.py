"""What the encoders of the estimated modalities share: running a perception checkpoint
(``perception.models``, trained by the ``perception`` stage on the simulator's ground truth)
on the RGB frames, at the size it was trained at.

An estimated modality (``est_segmentation``, ``est_depth``, ``est_region``) has the cache
layout and the training inputs of its ground-truth twin, so a Table II row on estimates and the
same row on the simulator's channels differ only in the errors of perception. Its ``weights``
names the checkpoint (``datasets/perception/TASK.pt``); the cache's ``weights_fingerprint`` is
that file's fingerprint, so training refuses a cache made by another checkpoint. ``random``
builds the network with seeded random weights (tests).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import torch
import torch.nn.functional as F

from featurize.encoders import RANDOM_SEED, Encoder, WeightsMissingError, fingerprint_of


def share_processors(estimated, twin) -> None:
    """Register every training input of modality ``twin`` on ``estimated`` as ``est_<input>``,
    with the same processor factory: an estimated row is processed as its twin is."""
    for name, factory in twin.processors.items():
        estimated.processor(f"est_{name}")(factory)


def checkpoint_files(spec) -> tuple[str, ...]:
    """The checkpoint an estimated modality's settings name (``Modality.files``)."""
    return () if spec.weights in ("random", "pretrained") else (str(spec.weights),)


@cache
def _record(path: str, mtime_ns: int) -> dict:
    from perception.models import record_of

    return record_of(path)


class PerceptionEncoder(Encoder):
    """An encoder that runs the ``task`` checkpoint its ``weights`` names, in float32 or under
    bfloat16 autocast (``precision``)."""

    task: str
    precisions = ("float32", "bfloat16")

    @classmethod
    def weights_path(cls, spec) -> Path | None:
        if spec.weights == "random":
            return None
        path = Path(spec.weights)
        if spec.weights == "pretrained" or not path.is_file():
            raise WeightsMissingError(
                f"featurize.{cls.modality}: weights must name a {cls.task} checkpoint of the "
                f"perception stage (e.g. datasets/perception/{cls.task}.pt; "
                f"`dvc repro perception` makes it), not {spec.weights!r}"
            )
        return path

    @classmethod
    def fingerprint(cls, spec) -> str:
        return fingerprint_of(cls.weights_path(spec))

    @classmethod
    def trained_size(cls, spec) -> list[int]:
        """(height, width) of the frames the checkpoint learnt from (random: ``input_size``)."""
        path = cls.weights_path(spec)
        if path is None:
            return list(spec.input_size)
        return list(_record(str(path), path.stat().st_mtime_ns)["input_size"])

    @classmethod
    def input_size_of(cls, spec) -> list[int]:
        return cls.trained_size(spec)

    def network(self, spec, **random_args):
        from perception import models

        path = self.weights_path(spec)
        if path is None:
            torch.manual_seed(RANDOM_SEED)
            net = models.build(self.task, random_args, weights="random").eval()
        else:
            net = models.load(path, self.task)
        return net.to(self.device)

    def run(self, x):
        """The network on ``x`` (a batch tensor, or a list of images for a detector), float32
        out whatever the precision."""
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bfloat16):
            y = self.net(x)
        return y.float() if isinstance(y, torch.Tensor) else y

    def images(self, batch) -> torch.Tensor:
        """(B, 3, h, w) float in [0, 1] at the checkpoint's size."""
        x = batch["rgb"].permute(0, 3, 1, 2).float().div_(255.0)
        size = tuple(self.input_size)
        if tuple(x.shape[-2:]) != size:
            x = F.interpolate(x, size=size, mode="bilinear", antialias=True)
        return x
