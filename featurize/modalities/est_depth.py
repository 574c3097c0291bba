"""The estimated depth modality: the perception stage's depth network's map (metres) of the
RGB frame, at ``map_size``: the ``depth`` sensor's layout with the network's errors. Training
inputs ``est_depth`` (Table I's depth row) and ``est_depth_native``, processed as their exact
twins."""

from __future__ import annotations

import torch.nn.functional as F

from featurize import registry
from featurize.modalities.depth import DEPTH, DepthConfig
from featurize.perceived import PerceptionEncoder, checkpoint_files, share_processors

EST_DEPTH = registry.register(
    registry.Modality("est_depth", settings=DepthConfig, files=checkpoint_files)
)


@EST_DEPTH.encoder("model", "perception_monodepth", default=True)
class EstimatedDepth(PerceptionEncoder):
    """The perception depth network's prediction, resized to ``map_size``."""

    task = "depth"

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        self.net = self.network(spec)
        self.outputs = {"features": ((1, *spec.map_size), "float")}

    def encode(self, batch):
        d = self.run(self.images(batch))
        return {"features": F.interpolate(d, size=tuple(self.spec.map_size), mode="bilinear")}


share_processors(EST_DEPTH, DEPTH)
