"""The estimated segmentation modality: the perception stage's segmentation network run on the
RGB frame, its per-pixel class probabilities (the network's last layer) averaged over the cells
of a grid: the layout of the ``segmentation`` sensor's occupancy grid, with the network's
errors. Training input ``est_segmentation`` (the segmentation row's 1x1 conv -> 64)."""

from __future__ import annotations

import torch.nn.functional as F

from featurize import registry
from featurize.modalities.segmentation import SEGMENTATION, SegmentationConfig
from featurize.perceived import PerceptionEncoder, checkpoint_files, share_processors
from pipeline.constants import CLASSES

EST_SEGMENTATION = registry.register(
    registry.Modality("est_segmentation", settings=SegmentationConfig, files=checkpoint_files)
)


@EST_SEGMENTATION.encoder("model", "perception_deeplab", default=True)
class EstimatedSegmentation(PerceptionEncoder):
    """Class probabilities of the perception segmentation network, pooled to ``grid`` cells."""

    task = "segmentation"

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        self.net = self.network(spec)
        self.outputs = {"features": ((len(CLASSES), spec.grid, spec.grid), "float")}

    def encode(self, batch):
        probs = self.run(self.images(batch)).softmax(1)
        return {"features": F.adaptive_avg_pool2d(probs, self.spec.grid)}


share_processors(EST_SEGMENTATION, SEGMENTATION)
