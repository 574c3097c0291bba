"""The region modality: up to ``regions`` boxes per frame, each with an appearance feature
(paper: Faster R-CNN's 7 most confident detections), or the simulator's ground-truth instances
with features RoIAligned from an RGB backbone's map (run here, or the rgb cache's with
``backbone: cache``); and three training inputs on its cache: ``region_feature``,
``region_attention`` (Sec. III.D) and ``region_proposal`` (boxes only).

The cache holds ``features`` (R, D), ``boxes`` (R, 4) float32 normalised (x, y, w, h) and
``mask`` (R,): padded slots are zero and masked out.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from featurize import registry
from featurize.config import ModalityConfig
from featurize.encoders import RANDOM_SEED, Encoder, load_state, to_float_images
from featurize.modalities.rgb import RGB_BACKBONES, RGBMapEncoder
from pipeline.config import ConfigError
from pipeline.constants import CLASS_INDEX, CLASSES
from train.processors import A_CHANNELS, Standardised, tile

BACKBONE_CACHE = "cache"
"""``region.backbone`` value: pool from the rgb modality's feature cache (see ``backbone``)."""
CACHE_PREFIX = "cache:"
"""Prefix of a resolved cache backbone, ``cache:<rgb encoder>`` (``resolve``)."""


@dataclass(frozen=True)
class RegionConfig(ModalityConfig):
    """``featurize.region``."""

    regions: int = 7
    """Region slots per frame (paper: 7); fewer detections are padded and masked."""
    order: str = "nearest"
    """Which ground-truth instances fill the region slots first: `nearest` or `largest`."""
    backbone: str = "efficientnet_lite0"
    """RGB encoder whose feature map the sensor region features are RoIAligned from, run on the
    frames by this stage (``resnet18``, ``efficientnet_lite0``); or ``cache``: pool from the rgb
    modality's own feature cache (``FEATURES/SPLIT/rgb``, made by ``featurize@rgb``), so no
    network runs and no video is decoded (the region stage reads parquet object columns only).
    With ``cache`` the backbone, its weights, input size and precision are ``featurize.rgb``'s
    (this mapping's ``backbone_weights``, ``input_size`` and ``precision`` are ignored), the
    stage refuses an rgb cache made from another dataset, subset or encoder than
    ``featurize.rgb`` asks for, and the region cache records the rgb cache's fingerprint
    (``rgb_cache`` in its meta.json)."""
    backbone_weights: str = "pretrained"
    """Weights of a backbone this stage runs (same meaning as ``weights``)."""
    exclude_classes: tuple[str, ...] = ("Floor", "Wall", "Ceiling")
    """Ground-truth classes never taken as regions."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 1 <= self.regions <= 100:
            raise ConfigError(f"featurize regions must be in 1..100, got {self.regions}")
        if self.order not in ("nearest", "largest"):
            raise ConfigError(f"featurize order must be nearest or largest, got {self.order!r}")
        bad = [c for c in self.exclude_classes if c not in CLASSES]
        if bad:
            raise ConfigError(f"featurize exclude_classes: unknown classes {bad}")


def pools_rgb_cache(spec: RegionConfig) -> bool:
    return spec.source == "sensor" and spec.backbone == BACKBONE_CACHE


def resolve(spec: RegionConfig, fcfg) -> RegionConfig:
    """A region sensor with ``backbone: cache`` comes back with ``backbone: cache:<rgb
    encoder>`` and the rgb modality's weights, input size and precision: what its features
    were pooled from."""
    if not pools_rgb_cache(spec):
        return spec
    rgb = fcfg.settings("rgb")
    return dataclasses.replace(
        spec,
        backbone=CACHE_PREFIX + registry.load("rgb").encoder_name(rgb),
        backbone_weights=rgb.weights,
        input_size=rgb.input_size,
        precision=rgb.precision,
    )


REGION = registry.register(
    registry.Modality(
        "region",
        settings=RegionConfig,
        layout=("features", "boxes", "mask"),
        reads=lambda spec: ("rgb",) if pools_rgb_cache(spec) else (),
        resolve=resolve,
    )
)


def normalised_xywh(boxes: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(..., 4) x0, y0, x1, y1 (exclusive) pixels -> (x, y, w, h) as fractions of the image."""
    scale = boxes.new_tensor([width, height, width, height])
    xywh = torch.cat([boxes[..., :2], boxes[..., 2:] - boxes[..., :2]], -1)
    return xywh / scale


class RegionEncoder(Encoder):
    """``features`` (R, D), ``boxes`` (R, 4) float32 normalised (x, y, w, h), ``mask`` (R,)."""

    def region_outputs(self, dim: int) -> dict:
        r = self.spec.regions
        return {
            "features": ((r, dim), "float"),
            "boxes": ((r, 4), "float32"),
            "mask": ((r,), "bool"),
        }


@REGION.encoder("model", "faster_rcnn_resnet50_fpn", default=True)
class FasterRCNN(RegionEncoder):
    """torchvision Faster R-CNN: the ``regions`` most confident detections, each with its
    box-head feature (TwoMLPHead fc7, 1024-d; the paper's VGG-based fc6 is 2048-d)."""

    HUB_FILES = ("fasterrcnn_resnet50_fpn_coco-258fb6c6.pth",)
    DIM = 1024

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        from torchvision.models.detection import fasterrcnn_resnet50_fpn

        path = self.weights_path(spec)
        torch.manual_seed(RANDOM_SEED)
        self.net = fasterrcnn_resnet50_fpn(
            weights=None,
            weights_backbone=None,
            num_classes=91,
            min_size=min(spec.input_size),
            max_size=max(spec.input_size),
            box_score_thresh=0.0,  # always keep the top ones; the mask marks empty slots
            box_detections_per_img=spec.regions,
        )
        if path is not None:
            load_state(self.net, path)
        self.net.eval().to(self.device)
        self.outputs = self.region_outputs(self.DIM)

    def encode(self, batch):
        return rcnn_regions(self.net, list(to_float_images(batch["rgb"], None)), self.spec.regions)


def rcnn_regions(
    net, images: list[torch.Tensor], regions: int, distinct_iou: float = 0.0
) -> dict[str, torch.Tensor]:
    """A torchvision R-CNN's ``regions`` most confident detections of each (3, H, W) image in
    [0, 1], each with its box-head feature: the region cache's arrays. ``distinct_iou`` > 0
    drops a detection overlapping a more confident one by more than that IoU whatever their
    classes (the R-CNN's own suppression is per class, so one object can fill several slots
    under several labels)."""
    from torchvision.ops import nms

    images, _ = net.transform(images)
    feats = net.backbone(images.tensors)
    proposals, _ = net.rpn(images, feats)
    dets, _ = net.roi_heads(feats, proposals, images.image_sizes)
    if distinct_iou > 0:
        dets = [{"boxes": d["boxes"][nms(d["boxes"], d["scores"], distinct_iou)]} for d in dets]
    boxes = [d["boxes"][:regions] for d in dets]  # sorted by score, most confident first
    heads = net.roi_heads
    head = heads.box_head(heads.box_roi_pool(feats, boxes, images.image_sizes))
    b, dim = len(dets), head.shape[-1]
    out_f = head.new_zeros(b, regions, dim)
    out_b = head.new_zeros(b, regions, 4)
    mask = torch.zeros(b, regions, dtype=torch.bool, device=head.device)
    start = 0
    for i, bx in enumerate(boxes):
        n = len(bx)
        h, w = images.image_sizes[i]
        out_f[i, :n] = head[start : start + n]
        out_b[i, :n] = normalised_xywh(bx, h, w)
        mask[i, :n] = True
        start += n
    return {"features": out_f, "boxes": out_b, "mask": mask}


@REGION.encoder("sensor", "gt_instances", default=True)
class GroundTruthRegions(RegionEncoder):
    """The ``regions`` nearest (or largest) ground-truth instances in view, each with appearance
    features RoIAligned from the RGB backbone's map and its box; empty slots are zero, masked.

    The map is the backbone run here on the frame, or (``backbone: cache:<rgb encoder>``, what
    ``backbone: cache`` resolves to) the rgb cache's map of the state, the ``rgb_map`` frame key:
    then no network runs and only the object columns (and the frame size) are read."""

    OBJECT_KEYS = ("objects.class", "objects.box", "objects.pixels", "objects.distance")
    needs = ("rgb", *OBJECT_KEYS)
    precisions = RGBMapEncoder.precisions  # the backbone's; RoIAlign itself runs in float32

    @classmethod
    def backbone_of(cls, spec: RegionConfig) -> tuple[str, bool]:
        """(RGB encoder name, whether its map comes from the rgb cache)."""
        cached = spec.backbone.startswith(CACHE_PREFIX)
        name = spec.backbone.removeprefix(CACHE_PREFIX)
        if name not in RGB_BACKBONES:
            what = "featurize.rgb.encoder (region backbone: cache)" if cached else (
                "featurize.region.backbone")  # fmt: skip
            raise ValueError(
                f"{what}: {name!r} gives no feature map to pool regions from; valid: "
                f"{sorted(RGB_BACKBONES)}{'' if cached else ' or cache'}"
            )
        return name, cached

    @classmethod
    def backbone_spec(cls, spec: RegionConfig) -> ModalityConfig:
        return ModalityConfig(
            weights=spec.backbone_weights, input_size=spec.input_size, precision=spec.precision
        )

    @classmethod
    def fingerprint(cls, spec):
        name, _ = cls.backbone_of(spec)
        return f"{spec.backbone}:{RGB_BACKBONES[name].fingerprint(cls.backbone_spec(spec))}"

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        name, self.cached = self.backbone_of(spec)
        if self.cached:
            self.backbone = None
            self.needs = ("rgb_map", "image_size", *self.OBJECT_KEYS)
            channels = RGB_BACKBONES[name].channels
        else:
            self.backbone = RGB_BACKBONES[name](self.backbone_spec(spec), device)
            channels = self.backbone.channels
        self.excluded = torch.tensor(
            [CLASS_INDEX[c] for c in spec.exclude_classes], dtype=torch.long
        )
        self.outputs = self.region_outputs(channels)

    def select(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, R) slot -> object column (-1: empty), and (B, R) mask."""
        cls = batch["objects.class"].long()
        ok = (cls >= 0) & ~torch.isin(cls, self.excluded.to(cls.device))
        if self.spec.order == "nearest":
            key = batch["objects.distance"].float()
        else:
            key = -batch["objects.pixels"].float()
        key = torch.where(ok, key, torch.full_like(key, float("inf")))
        order = torch.sort(key, dim=1, stable=True).indices[:, : self.spec.regions]
        mask = torch.gather(ok, 1, order)
        r = self.spec.regions
        if order.shape[1] < r:  # fewer object slots than regions
            pad = r - order.shape[1]
            order = F.pad(order, (0, pad), value=0)
            mask = F.pad(mask, (0, pad), value=False)
        return torch.where(mask, order, torch.full_like(order, -1)), mask

    def encode(self, batch):
        from torchvision.ops import roi_align

        if self.cached:  # the rgb cache's map (float16 there) and the frame size
            fmap = batch["rgb_map"].float()
            sizes = batch["image_size"]
            if not (sizes == sizes[:1]).all():
                raise ValueError("a batch of frames of different sizes")
            height, width = (int(v) for v in sizes[0])
        else:
            rgb = batch["rgb"]
            height, width = rgb.shape[1:3]
            fmap = self.backbone.feature_map(rgb)
        b = len(fmap)
        cols, mask = self.select(batch)
        px = torch.gather(
            batch["objects.box"].float(), 1, cols.clamp(min=0)[..., None].expand(-1, -1, 4)
        )
        px = px.clone()
        px[..., 2:] += 1  # the simulator's boxes are inclusive
        px = torch.where(mask[..., None], px, torch.zeros_like(px))
        sy, sx = fmap.shape[-2] / height, fmap.shape[-1] / width
        in_map = px * px.new_tensor([sx, sy, sx, sy])
        rois = torch.cat([torch.arange(b, device=px.device).repeat_interleave(px.shape[1])[:, None].float(),
                          in_map.reshape(-1, 4)], 1)  # fmt: skip
        pooled = roi_align(fmap, rois, output_size=2, sampling_ratio=2, aligned=True).mean((2, 3))
        feats = pooled.view(b, -1, fmap.shape[1]) * mask[..., None]
        boxes = normalised_xywh(px, height, width) * mask[..., None]
        return {"features": feats, "boxes": boxes, "mask": mask}


# --- Training inputs -----------------------------------------------------------------------------


def masked_softmax(scores: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Softmax over the last axis with masked-out entries at exactly 0; all masked -> all 0.

    A finite fill, not -inf: with every region masked (a state with nothing in view) a softmax
    over -inf is NaN, and although its value can be zeroed its gradient stays NaN and poisons
    the weights. exp(-1e9 - max) is exactly 0 in float32, so partly masked rows are unchanged."""
    scores = scores.masked_fill(~mask, -1e9)
    return torch.softmax(scores, dim=-1) * mask


class RegionProcessor(Standardised):
    """Table I's region-feature row: FC per region (D -> 64, ReLU), then pooled over the 7
    regions into one 64-d vector, tiled. With ``attention`` (Sec. III.D): a two-layer linear
    scorer (64 -> 64, ReLU, -> 1; the paper does not give its width: chosen 64), softmax over the
    regions with padded ones masked out, weighted sum. Without attention (Table II's plain
    "Region (Feature)" row; the paper is silent on the pooling): the mean of the valid regions."""

    reads_arrays = True

    def __init__(self, dim_in: int, attention: bool, dim_out: int = A_CHANNELS):
        super().__init__()
        self.fc, self.out_channels, self.attention = nn.Linear(dim_in, dim_out), dim_out, attention
        if attention:
            self.score = nn.Sequential(
                nn.Linear(dim_out, dim_out), nn.ReLU(), nn.Linear(dim_out, 1)
            )

    def first(self):
        return self.fc

    def weights(self, values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if self.attention:
            return masked_softmax(self.score(values).squeeze(-1), mask)
        m = mask.float()
        return m / m.sum(-1, keepdim=True).clamp(min=1)

    def values_and_weights(self, x: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., 7, 64) region values (standardisation included) and (..., 7) their weights:
        the self-attention the paper's Fig. 6 shows, computed as the policy computes it."""
        values = F.relu(self.first_layer(x["features"]))
        return values, self.weights(values, x["mask"])

    def forward(self, x: dict[str, torch.Tensor]) -> torch.Tensor:
        values, w = self.values_and_weights(x)
        return tile((w.unsqueeze(-1) * values).sum(-2))


class ProposalProcessor(nn.Module):
    """Table I's region-proposal row: FC 4 -> 10 (ReLU) per box. The paper does not say how the
    7 proposals are combined: the mean over the valid (unpadded) boxes, tiled to 7x7."""

    reads_arrays = True

    def __init__(self, dim_out: int = 10):
        super().__init__()
        self.fc, self.out_channels = nn.Linear(4, dim_out), dim_out

    def forward(self, x: dict[str, torch.Tensor]) -> torch.Tensor:
        m = x["mask"].float()
        v = F.relu(self.fc(x["boxes"])) * m.unsqueeze(-1)
        return tile(v.sum(-2) / m.sum(-1, keepdim=True).clamp(min=1))


@REGION.processor("region_feature")
def _region_feature(shapes, dropout=0.0):
    return RegionProcessor(shapes["features"][-1], attention=False)


@REGION.processor("region_attention")
def _region_attention(shapes, dropout=0.0):
    return RegionProcessor(shapes["features"][-1], attention=True)


@REGION.processor("region_proposal")
def _region_proposal(shapes, dropout=0.0):
    return ProposalProcessor()
