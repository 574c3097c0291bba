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

import math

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
        self.relu_dropout = ReLUDropout(dropout)  # SAVN: dropout 0.25 after the RGB 1x1 conv

    def first(self):
        return self.conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[-2:]) != (GRID, GRID):
            x = batched(lambda y: F.adaptive_avg_pool2d(y, GRID), x)
        return self.relu_dropout(batched(self.first_layer, x))


class _ReLUDropout(torch.autograd.Function):
    """ReLU then inverted dropout with a given keep mask, one pass each way: the backward pass
    keeps the gradient where the input was positive and kept, times ``scale``."""

    # The mask is a 0/1 tensor of x's dtype, multiplied in: on CPU a product with a bool
    # tensor, or ``torch.where`` on one, ran about ten times slower than a product of two
    # tensors of one dtype (bfloat16, 256x64x7x7, torch 2.11). x * scale * 1 is x * scale
    # exactly, so the values are those of ``where(passed, x * scale, 0)`` (a dropped negative
    # input gives -0.0 for 0.0: equal to it, and the same in any sum with a nonzero term).

    @staticmethod
    def forward(ctx, x, keep, scale: float):
        passed = (keep & (x > 0)).to(x.dtype)
        ctx.save_for_backward(passed)
        ctx.scale = scale
        return (x * scale).mul_(passed)

    @staticmethod
    def backward(ctx, g):
        (passed,) = ctx.saved_tensors
        return (g * ctx.scale).mul_(passed.to(g.dtype)), None, None


class ReLUDropout(nn.Module):
    """``dropout(relu(x))`` (SAVN's order) with the keep mask drawn from 16 random bits per
    element: four elements per 64-bit draw of torch's default generator, several times cheaper
    on CPU than ``nn.Dropout``'s one Bernoulli draw per element. ``p`` is taken to the nearest
    1/65536 (0.25 exactly) and the kept values are scaled by the inverse of the keep
    probability actually used. Under ``vmap`` (savn's per-episode weights) it runs
    ``nn.functional.dropout`` with ``p`` itself, whose randomness vmap batches (detected with
    ``torch._C._functorch.is_batchedtensor``, checked on torch 2.11)."""

    BITS = 16

    def __init__(self, p: float = 0.0):
        super().__init__()
        if not 0 <= p < 1:
            raise ValueError(f"dropout probability {p} is not in [0, 1)")
        if 0 < p < 2 ** -(self.BITS + 1):
            raise ValueError(f"dropout probability {p} is below the mask's resolution 2**-17")
        self.p = p

    @property
    def dropped(self) -> int:
        """How many of the 2**16 values a draw can take drop the element."""
        return round(self.p * 2**self.BITS)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.dropped == 0:
            return F.relu(x)
        if torch._C._functorch.is_batchedtensor(x):
            return F.dropout(F.relu(x), self.p, True)
        return _ReLUDropout.apply(x, self.keep_mask(x.shape, x.device), self.scale)

    @property
    def scale(self) -> float:
        return 2**self.BITS / (2**self.BITS - self.dropped)

    def keep_mask(self, shape, device) -> torch.Tensor:
        """A bool mask of ``shape``, each element kept with probability 1 - dropped / 2**16."""
        n = math.prod(shape)
        words = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64,
                              device=device)  # fmt: skip
        bits = words.view(torch.int16)[:n].view(shape)
        return bits >= self.dropped - 2 ** (self.BITS - 1)

    def extra_repr(self) -> str:
        return f"p={self.p}"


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
