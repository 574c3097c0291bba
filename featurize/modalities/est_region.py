"""The estimated region modality: the perception stage's detector (Faster R-CNN) on the RGB
frame, its ``regions`` most confident detections, each with its box-head feature: the paper's
region input, with the detector's misses, false alarms and loose boxes. The ``region`` cache's
layout (``features``, ``boxes`` normalised x, y, w, h, ``mask``), and its training inputs
``est_region_feature``, ``est_region_attention`` and ``est_region_proposal``."""

from __future__ import annotations

import torch

from featurize import registry
from featurize.modalities.region import REGION, RegionConfig, RegionEncoder, rcnn_regions
from featurize.perceived import PerceptionEncoder, checkpoint_files, share_processors

DISTINCT_IOU = 0.5
"""Detections overlapping a more confident one by more than this IoU, of any class, are not
taken: the slots hold distinct objects, as the sensor's instances are."""

EST_REGION = registry.register(
    registry.Modality(
        "est_region",
        settings=RegionConfig,
        layout=REGION.layout,
        files=checkpoint_files,
    )
)


@EST_REGION.encoder("model", "perception_faster_rcnn", default=True)
class EstimatedRegions(PerceptionEncoder, RegionEncoder):
    """The detector's ``regions`` most confident distinct detections (any detected class, none
    overlapping a more confident one by IoU > ``DISTINCT_IOU``; fewer are padded and masked)
    with their box-head features."""

    task = "detection"

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        size = max(self.input_size)
        self.net = self.network(spec, size=size)
        self.outputs = self.region_outputs(self.net.roi_heads.box_head.fc7.out_features)

    def encode(self, batch):
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bfloat16):
            out = rcnn_regions(self.net, list(self.images(batch)), self.spec.regions, DISTINCT_IOU)
        return {k: v.float() if v.is_floating_point() else v for k, v in out.items()}


share_processors(EST_REGION, REGION)
