"""The perception networks: an EfficientNet-Lite0 trunk (ImageNet weights from PyPI) under a
DeepLab-v3+-style segmentation head, a Monodepth2-style depth decoder, and a Faster R-CNN.

Each takes (B, 3, H, W) frames as floats in [0, 1]; each is saved as one checkpoint
(:func:`save`: the task, its architecture arguments, the state and a record of what made it) and
rebuilt from it alone (:func:`load`), which is what the featurize encoders of the estimated
modalities do.
"""

from __future__ import annotations

import io
import math
from collections import OrderedDict
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import MultiScaleRoIAlign

from pipeline.constants import CLASS_INDEX, CLASSES

DETECTION_CLASSES: tuple[str, ...] = tuple(
    c for c in CLASSES if c not in ("None", "Floor", "Wall", "Ceiling")
)
"""What the detector finds: every instance class but the room's shell (the region sensor's
default exclusions), i.e. furniture, doors and windows, the SAVN targets and the distractors.
Detector label ``i + 1`` is ``DETECTION_CLASSES[i]`` (0 is the background)."""
DETECTION_LABEL = torch.full((len(CLASSES),), -1, dtype=torch.long)
for _i, _c in enumerate(DETECTION_CLASSES):
    DETECTION_LABEL[CLASS_INDEX[_c]] = _i + 1
MIN_DEPTH, MAX_DEPTH = 0.1, 20.0
"""Range of the depth decoder's output, metres (rooms here are a few metres across)."""
LITE_MEAN, LITE_SCALE = 127.0 / 255.0, 128.0 / 255.0
"""EfficientNet-Lite's input normalisation, (pixel - 127) / 128, on [0, 1] pixels."""


def conv_bn_relu(cin: int, cout: int, k: int = 3, dilation: int = 1) -> nn.Sequential:
    pad = dilation * (k - 1) // 2
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, padding=pad, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def conv_elu(cin: int, cout: int) -> nn.Sequential:
    """Monodepth2's decoder convolution: reflection-padded 3x3 and ELU."""
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(cin, cout, 3), nn.ELU(inplace=True))


class LiteTrunk(nn.Module):
    """EfficientNet-Lite0 without its head: the feature map at strides 2, 4, 8, 16 and 32 (the
    output of the last block at each stride)."""

    STRIDES = (2, 4, 8, 16, 32)

    def __init__(self, weights: str = "pretrained", deepest: int = 32):
        super().__init__()
        from efficientnet_lite_pytorch import EfficientNet

        from featurize.config import ModalityConfig
        from featurize.modalities.rgb import EfficientNetLite0

        path = EfficientNetLite0.weights_path(ModalityConfig(weights=weights))
        net = (
            EfficientNet.from_name("efficientnet-lite0")
            if path is None
            else EfficientNet.from_pretrained("efficientnet-lite0", weights_path=str(path))
        )
        self.stem = nn.Sequential(net._conv_stem, net._bn0, net._swish)
        self.drop_connect = net._global_params.drop_connect_rate or 0.0
        self.total_blocks = len(net._blocks)
        # Which block ends each stride, found by a dry run (stride-2 blocks open a stride).
        with torch.no_grad():
            x = self.stem.eval()(torch.zeros(1, 3, 64, 64))
            ends: dict[int, tuple[int, int]] = {2: (-1, x.shape[1])}
            for i, block in enumerate(net._blocks):
                x = block.eval()(x)
                ends[64 // x.shape[-1]] = (i, x.shape[1])
        keep = max(i for s, (i, _) in ends.items() if s <= deepest) + 1
        self.blocks = nn.ModuleList(net._blocks[:keep])
        self.ends = {s: i for s, (i, _) in ends.items() if s <= deepest}
        self.channels = {s: c for s, (_, c) in ends.items() if s <= deepest}

    def forward(self, x: torch.Tensor) -> dict[int, torch.Tensor]:
        """(B, 3, H, W) in [0, 1] -> {stride: map}."""
        x = self.stem((x - LITE_MEAN) / LITE_SCALE)
        out = {2: x} if self.ends[2] == -1 else {}
        at = {i: s for s, i in self.ends.items()}
        for i, block in enumerate(self.blocks):
            x = block(x, drop_connect_rate=self.drop_connect * i / self.total_blocks)
            if i in at:
                out[at[i]] = x
        return out


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling (DeepLab-v3): a 1x1 branch, dilated 3x3 branches and an
    image-level pooling branch, concatenated and projected."""

    def __init__(self, cin: int, cout: int, dilations: tuple[int, ...] = (2, 4)):
        super().__init__()
        self.branches = nn.ModuleList(
            [conv_bn_relu(cin, cout, 1), *(conv_bn_relu(cin, cout, 3, d) for d in dilations)]
        )
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(cin, cout, 1), nn.ReLU())
        self.project = conv_bn_relu(cout * (len(dilations) + 2), cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ys = [b(x) for b in self.branches]
        ys.append(self.pool(x).expand(-1, -1, *x.shape[-2:]))
        return self.project(torch.cat(ys, 1))


class SegmentationNet(nn.Module):
    """DeepLab-v3+: ASPP on the stride-16 map, upsampled to stride 4 and fused with the
    stride-4 map, per-class logits upsampled to the frame."""

    task = "segmentation"

    def __init__(self, num_classes: int = len(CLASSES), width: int = 96, weights="pretrained"):
        super().__init__()
        self.args = {"num_classes": num_classes, "width": width}
        self.trunk = LiteTrunk(weights, deepest=16)
        c = self.trunk.channels
        self.aspp = ASPP(c[16], width)
        self.low = conv_bn_relu(c[4], 32, 1)
        self.fuse = nn.Sequential(conv_bn_relu(width + 32, width), conv_bn_relu(width, width))
        self.classifier = nn.Conv2d(width, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """-> (B, num_classes, H, W) logits."""
        f = self.trunk(x)
        y = F.interpolate(self.aspp(f[16]), size=f[4].shape[-2:], mode="bilinear")
        y = self.classifier(self.fuse(torch.cat([y, self.low(f[4])], 1)))
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear")


class DepthNet(nn.Module):
    """Monodepth2's decoder on the trunk: from stride 32 up, each level a conv, nearest 2x
    upsampling, the trunk's map of that stride joined, another conv; a sigmoid disparity at the
    frame's size scaled to [MIN_DEPTH, MAX_DEPTH] metres."""

    task = "depth"
    WIDTHS = {1: 16, 2: 24, 4: 32, 8: 48, 16: 64, 32: 128}

    def __init__(self, weights="pretrained"):
        super().__init__()
        self.args: dict[str, Any] = {}
        self.trunk = LiteTrunk(weights, deepest=32)
        c, w = self.trunk.channels, self.WIDTHS
        self.top = conv_elu(c[32], w[32])
        self.up0, self.up1 = nn.ModuleList(), nn.ModuleList()
        for s in (32, 16, 8, 4, 2):
            self.up0.append(conv_elu(w[s], w[s // 2]))
            skip = c.get(s // 2, 0)
            self.up1.append(conv_elu(w[s // 2] + skip, w[s // 2]))
        self.disp = nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(w[1], 1, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """-> (B, 1, H, W) depth in metres."""
        f = self.trunk(x)
        y = self.top(f[32])
        for j, s in enumerate((32, 16, 8, 4, 2)):
            y = F.interpolate(self.up0[j](y), scale_factor=2, mode="nearest")
            if s // 2 in f:
                skip = f[s // 2]
                y = torch.cat([y[..., : skip.shape[-2], : skip.shape[-1]], skip], 1)
            y = self.up1[j](y)
        disp = torch.sigmoid(self.disp(y))
        disp = F.interpolate(disp, size=x.shape[-2:], mode="bilinear")
        lo, hi = 1 / MAX_DEPTH, 1 / MIN_DEPTH
        return 1.0 / (lo + (hi - lo) * disp)


class DetectorTrunk(nn.Module):
    """The trunk as Faster R-CNN's backbone: one stride-8 map, the stride-16 map upsampled and
    added to it (a one-level feature pyramid), ``out_channels`` wide."""

    def __init__(self, weights: str, out_channels: int):
        super().__init__()
        self.trunk = LiteTrunk(weights, deepest=16)
        c = self.trunk.channels
        self.lateral8 = nn.Conv2d(c[8], out_channels, 1)
        self.lateral16 = nn.Conv2d(c[16], out_channels, 1)
        self.smooth = conv_bn_relu(out_channels, out_channels)
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor) -> OrderedDict:
        # Faster R-CNN's transform normalises with mean 0 and std 1: the trunk's own follows.
        f = self.trunk(x)
        y = self.lateral8(f[8]) + F.interpolate(
            self.lateral16(f[16]), size=f[8].shape[-2:], mode="nearest"
        )
        return OrderedDict([("0", self.smooth(y))])


def _bin_weights(start, length, bins: int, samples: int, size: int) -> torch.Tensor:
    """(R, bins, size): along one axis, the bilinear weights by which each of ``bins`` bins of
    R boxes (``start``, ``length`` in feature pixels) averages its ``samples`` sample points,
    with torchvision's ``roi_align`` rules (aligned=False): boxes at least one pixel long,
    samples beyond one pixel outside the map weigh nothing, others clamp to the border."""
    step = length.clamp(min=1.0) / bins
    at = torch.arange(bins, dtype=start.dtype, device=start.device)[None, :, None]
    at = at + (torch.arange(samples, dtype=start.dtype, device=start.device) + 0.5) / samples
    pos = start[:, None, None] + at * step[:, None, None]
    valid = ((pos >= -1.0) & (pos <= size)).to(pos.dtype) / samples
    pos = pos.clamp(min=0.0)
    low = pos.floor().long()
    edge = low >= size - 1
    low = low.clamp(max=size - 1)
    frac = torch.where(edge, 0.0, pos - low)
    out = torch.zeros(len(start), bins, size, dtype=start.dtype, device=start.device)
    out.scatter_add_(2, low, (1 - frac) * valid)
    out.scatter_add_(2, torch.where(edge, low, low + 1), frac * valid)
    return out


class SeparableRoIAlign(MultiScaleRoIAlign):
    """``torchvision.ops.MultiScaleRoIAlign`` on one feature level, computed as matrix products.

    RoIAlign's bilinear sampling is separable: a box's pooled map is ``Wy @ F @ Wx.T`` with
    per-axis weight matrices (:func:`_bin_weights`), so the forward pass and its gradient are
    two small matrix products per image instead of torchvision's scalar CPU kernels (whose
    backward took over half of the detector's training step here). Same values (float32) as
    ``roi_align(..., sampling_ratio=samples, aligned=False)``; no parameters, so checkpoints of
    either are interchangeable."""

    def __init__(self, level: str = "0", output_size: int = 7, samples: int = 2):
        super().__init__([level], output_size, samples)

    def forward(self, features: dict, boxes: list, image_shapes: list) -> torch.Tensor:
        x = features[self.featmap_names[0]]
        size = max(max(s) for s in image_shapes)
        scale = 2.0 ** round(math.log2(max(x.shape[-2:]) / size))
        (n, _), h, w = self.output_size, x.shape[-2], x.shape[-1]
        out = []
        with torch.autocast(x.device.type, enabled=False):
            for fmap, b in zip(x.float(), boxes, strict=True):
                b = b.float() * scale
                wy = _bin_weights(b[:, 1], b[:, 3] - b[:, 1], n, self.sampling_ratio, h)
                wx = _bin_weights(b[:, 0], b[:, 2] - b[:, 0], n, self.sampling_ratio, w)
                rows = torch.einsum("riy,cyx->rcix", wy, fmap)
                out.append(torch.einsum("rcix,rjx->rcij", rows, wx))
        return torch.cat(out) if out else x.new_zeros((0, x.shape[1], n, n))


def detector(
    num_classes: int = len(DETECTION_CLASSES) + 1,
    size: int = 128,
    width: int = 128,
    representation: int = 256,
    detections: int = 50,
    weights: str = "pretrained",
) -> nn.Module:
    """torchvision's Faster R-CNN on :class:`DetectorTrunk`: anchors of 8-128 px on the
    stride-8 map, 7x7 RoIAlign, a two-layer box head of ``representation`` features."""
    from torchvision.models.detection import FasterRCNN
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead

    backbone = DetectorTrunk(weights, width)
    net = FasterRCNN(
        backbone,
        num_classes=None,
        min_size=size,
        max_size=size,
        image_mean=[0.0, 0.0, 0.0],
        image_std=[1.0, 1.0, 1.0],
        rpn_anchor_generator=AnchorGenerator(((8, 16, 32, 64, 128),), ((0.5, 1.0, 2.0),)),
        rpn_pre_nms_top_n_train=1000,
        rpn_post_nms_top_n_train=300,
        rpn_pre_nms_top_n_test=500,
        rpn_post_nms_top_n_test=150,
        box_roi_pool=SeparableRoIAlign("0", output_size=7, samples=2),
        box_head=TwoMLPHead(width * 49, representation),
        box_predictor=FastRCNNPredictor(representation, num_classes),
        box_score_thresh=0.01,
        box_detections_per_img=detections,
        box_batch_size_per_image=128,
    )
    net.task = "detection"
    net.args = {
        "num_classes": num_classes,
        "size": size,
        "width": width,
        "representation": representation,
        "detections": detections,
    }
    return net


def build(task: str, args: dict[str, Any], weights: str = "pretrained") -> nn.Module:
    """A fresh network of ``task`` with architecture ``args`` (a checkpoint's ``args``)."""
    if task == "segmentation":
        return SegmentationNet(weights=weights, **args)
    if task == "depth":
        return DepthNet(weights=weights, **args)
    if task == "detection":
        return detector(weights=weights, **args)
    raise ValueError(f"unknown perception task {task!r}")


def save(net: nn.Module, record: dict[str, Any]) -> bytes:
    """A checkpoint's bytes: task, architecture arguments, float32 state and ``record`` (the
    config and data fingerprint that made it; nothing that changes from run to run)."""
    buf = io.BytesIO()
    state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    torch.save({"task": net.task, "args": net.args, "state": state, "record": record}, buf)
    return buf.getvalue()


class CheckpointError(ValueError):
    """A perception checkpoint that is not what its reader expects."""


def load(path: Path | str, task: str, device: str = "cpu") -> nn.Module:
    """The network of checkpoint ``path`` (which must be a ``task`` network), in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"perception checkpoint {path} not found: run `dvc repro perception` (or point the "
            f"featurize `weights` at a checkpoint)"
        )
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path} is not a perception checkpoint ({e})") from None
    if not isinstance(ckpt, dict) or ckpt.get("task") != task:
        got = ckpt.get("task") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"{path} holds a {got!r} network, not a {task!r} one")
    net = build(task, ckpt["args"], weights="random")
    net.load_state_dict(ckpt["state"])
    return net.eval().to(device)


def record_of(path: Path | str) -> dict[str, Any]:
    """What made checkpoint ``path`` (its ``record``)."""
    return torch.load(path, map_location="cpu", weights_only=True)["record"]
