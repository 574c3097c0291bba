"""What the training processors of every modality share (paper Sec. III.B-III.C).

A processor turns one input's cached arrays into an aggregatable tensor (A-tensor) of shape
(C, 7, 7). Each modality registers its own (``featurize.modalities.<name>``); the building
blocks here are the paper's two generic ones (eq. 3 for vectors, eq. 4 for maps) and the
per-channel standardisation folded into a processor's first layer.

A processor reads ``x["features"]`` unless it sets ``reads_arrays``: then it takes the
cache's whole row dict (regions: ``features``, ``boxes``, ``mask``).

Every op uses negative dimensions, so a processor runs on a batch (N, ...) and, under
``torch.func.vmap`` with per-episode weights (``savn``), on one unbatched example.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

GRID = 7  # the A-tensors' spatial size (ResNet-18's conv5 map at 224x224)
A_CHANNELS = 64  # Table I: Dim (Out) of the visual, segmentation, depth and target processors


def tile(v: torch.Tensor) -> torch.Tensor:
    """(..., C) -> (..., C, 7, 7): a vector A-tensor is repeated over the grid (SAVN)."""
    return v[..., None, None].expand(*v.shape, GRID, GRID)


class Standardised(nn.Module):
    """A processor whose input may be standardised per channel, (x - mean) / std, folded into
    its first layer (``first``: a Linear or an unpadded Conv2d over the channels): W' = W / std,
    b' = b - W' mean, so a step costs no extra pass over the features. Exact for the layers
    here: what comes before them (average pooling, bilinear resizing) commutes with a
    per-channel affine map, and padded region slots are masked out after the first layer."""

    standardised = False
    reads_arrays = False

    def standardise(self, channels: int) -> None:
        self.standardised = True
        self.register_buffer("in_mean", torch.zeros(channels))
        self.register_buffer("in_std", torch.ones(channels))

    def first(self) -> nn.Module:
        raise NotImplementedError

    def first_layer(self, x: torch.Tensor) -> torch.Tensor:
        layer = self.first()
        w, b = layer.weight, layer.bias
        if self.standardised:
            shape = (1, -1) + (1,) * (w.dim() - 2)
            w = w / self.in_std.view(shape)
            b = b - (w * self.in_mean.view(shape)).flatten(1).sum(1)
        if isinstance(layer, nn.Conv2d):
            if layer.kernel_size == (1, 1) and layer.stride == (1, 1):
                return pointwise(x, w, b)
            return F.conv2d(x, w, b, layer.stride)
        return F.linear(x, w, b)


def pointwise(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """A 1x1 convolution of (..., C, H, W) as a matrix product over the channels: the same
    maths as ``F.conv2d``, but under vmap with per-episode weights (savn) it is a batched
    matrix product rather than a grouped convolution (much slower on CPUs, also in bfloat16).
    A batch (N, C, H, W) is one product of all N * H * W positions with the weights (one large
    GEMM, its weight gradient one product too) rather than N small ones; the result is laid
    out channels-last."""
    w = weight.flatten(1)
    if x.dim() == 4:
        n, c, h, wd = x.shape
        y = torch.addmm(bias, x.permute(0, 2, 3, 1).reshape(-1, c), w.t())
        return y.view(n, h, wd, w.shape[0]).permute(0, 3, 1, 2)
    y = torch.matmul(w, x.flatten(-2)) + bias[:, None]
    return y.unflatten(-1, x.shape[-2:])


class VectorProcessor(Standardised):
    """Paper eq. (3): T = ReLU(F W + b), then tiled to 7x7."""

    def __init__(self, dim_in: int, dim_out: int = A_CHANNELS):
        super().__init__()
        self.fc, self.out_channels = nn.Linear(dim_in, dim_out), dim_out

    def first(self):
        return self.fc

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return tile(F.relu(self.first_layer(x)))


class MapProcessor(Standardised):
    """Paper eq. (4): T = ReLU(conv(F)); Table I's RGB row: 1x1 conv, stride 1, to 64.
    A map that is not 7x7 is average-pooled to 7x7 first (the paper's maps are 7x7)."""

    def __init__(self, channels: int, dropout: float = 0.0, dim_out: int = A_CHANNELS):
        super().__init__()
        self.conv, self.out_channels = nn.Conv2d(channels, dim_out, 1), dim_out
        self.dropout = nn.Dropout(dropout)  # SAVN: dropout 0.25 after the RGB 1x1 conv

    def first(self):
        return self.conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[-2:]) != (GRID, GRID):
            x = batched(lambda y: F.adaptive_avg_pool2d(y, GRID), x)
        return self.dropout(F.relu(batched(self.first_layer, x)))


def batched(fn, x: torch.Tensor) -> torch.Tensor:
    """Apply a 4-D-only op to (C, H, W) or (N, C, H, W)."""
    return fn(x.unsqueeze(0)).squeeze(0) if x.dim() == 3 else fn(x)


def spatial(shapes: dict[str, list[int]], name: str, dropout: float) -> nn.Module:
    """A cache of vectors gets the vector processor, one of (C, H, W) maps the conv one."""
    shape = shapes["features"]
    if len(shape) == 1:
        return VectorProcessor(shape[0])
    if len(shape) == 3:
        return MapProcessor(shape[0], dropout)
    raise ValueError(f"{name}: cannot process features of shape {shape}")
