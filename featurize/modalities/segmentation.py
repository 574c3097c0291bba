"""The segmentation modality: a segmentation network's last conv layer averaged over space
(paper: DeepLab-v3, 2048-d), or the simulator's semantic mask as per-class occupancy on a grid;
and the training input ``segmentation`` (a vector: FC -> 64; a grid: 1x1 conv -> 64).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from featurize import registry
from featurize.config import ModalityConfig
from featurize.encoders import RANDOM_SEED, Encoder, imagenet_normalise, load_state, to_float_images
from pipeline.config import ConfigError
from pipeline.constants import CLASSES


@dataclass(frozen=True)
class SegmentationConfig(ModalityConfig):
    """``featurize.segmentation``."""

    grid: int = 7
    """Cells per side of the semantic occupancy grid (sensor source)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 1 <= self.grid <= 64:
            raise ConfigError(f"featurize grid must be in 1..64, got {self.grid}")


SEGMENTATION = registry.register(registry.Modality("segmentation", settings=SegmentationConfig))


@SEGMENTATION.encoder("model", "deeplabv3_resnet50", default=True)
class DeepLabV3(Encoder):
    """DeepLab-v3 (ResNet-50) last conv layer, 2048 channels averaged over space (paper, III)."""

    HUB_FILES = ("deeplabv3_resnet50_coco-cd0a2569.pth",)

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        from torchvision.models.segmentation import deeplabv3_resnet50

        path = self.weights_path(spec)
        torch.manual_seed(RANDOM_SEED)
        net = deeplabv3_resnet50(
            weights=None, weights_backbone=None, num_classes=21, aux_loss=False
        )
        if path is not None:
            load_state(net, path, drop_prefixes=("aux_classifier.",))
        self.backbone = net.backbone.eval().to(self.device)  # the classifier head is not used
        self.outputs = {"features": ((2048,), "float")}

    def encode(self, batch):
        x = imagenet_normalise(to_float_images(batch["rgb"], self.spec.input_size))
        return {"features": self.backbone(x)["out"].mean(dim=(2, 3))}


@SEGMENTATION.encoder("sensor", "semantic_grid", default=True)
class SemanticGrid(Encoder):
    """The simulator's semantic mask as per-class occupancy (pixel fraction) on a grid."""

    needs = ("semantic",)
    fingerprint = classmethod(lambda cls, spec: "none")

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        self.outputs = {"features": ((len(CLASSES), spec.grid, spec.grid), "float")}

    @classmethod
    def input_size_of(cls, spec):
        return [spec.grid, spec.grid]

    def encode(self, batch):
        return {"features": class_occupancy(batch["semantic"], len(CLASSES), self.spec.grid)}


def class_occupancy(labels: torch.Tensor, classes: int, grid: int) -> torch.Tensor:
    """(B, classes, grid, grid) float32: the fraction of each cell's pixels of each class, over
    the cells of adaptive average pooling (cell i spans floor(i H / g) to ceil((i + 1) H / g), so
    cells overlap where g does not divide H): the one-hot masks' ``adaptive_avg_pool2d`` without
    building them (a pixel count per class and cell; about thirty times faster at 128x128 and 55
    classes). The count is divided by the cell's area once. PyTorch's kernel divides the channels
    it vectorises that way and the rest by height then width, 1 ulp apart in float32 at most;
    float16 storage gives the same values either way for cells up to 64 x 64 (checked for every
    count)."""
    b, h, w = labels.shape
    if labels.numel() and not 0 <= int(labels.min()) <= int(labels.max()) < classes:
        raise ValueError(
            f"semantic labels must be in 0..{classes - 1}: re-run `dvc repro rollouts`"
        )
    out = torch.empty(b, classes, grid, grid)
    offset = (torch.arange(b) * classes)[:, None]
    labels = labels.long()
    for i in range(grid):
        y0, y1 = i * h // grid, -(-(i + 1) * h // grid)
        for j in range(grid):
            x0, x1 = j * w // grid, -(-(j + 1) * w // grid)
            cell = labels[:, y0:y1, x0:x1].reshape(b, -1) + offset
            counts = torch.bincount(cell.reshape(-1), minlength=b * classes).view(b, classes)
            out[:, :, i, j] = counts.float() / float((y1 - y0) * (x1 - x0))
    return out


@SEGMENTATION.processor("segmentation")
def _segmentation(shapes, dropout=0.0):
    # model source: 2048-d vector (Table I: FC -> 64); sensor source: a C x 7 x 7 occupancy map.
    from train.processors import spatial  # training code: not a dep of featurize@segmentation

    return spatial(shapes, "segmentation", 0.0)
