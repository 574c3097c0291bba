"""The MVV-IN network (paper Sec. III.B-III.D, Table I).

Each input has a *processor* that turns its cached feature into an aggregatable tensor
(A-tensor) of shape (C, 7, 7); the A-tensors are concatenated, a pointwise convolution makes
64x7x7, which is flattened (3136) into an LSTMCell(512) whose hidden state feeds an actor
(6 logits) and a critic (1). Processors are a registry keyed by input name and are built from
the cache's per-row array shapes, so adding a modality is adding one entry.

Every op uses negative dimensions, so the network runs on a batch (N, ...) and, under
``torch.func.vmap`` with per-episode weights (``savn``), on one unbatched example.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.constants import NUM_ACTIONS

GRID = 7  # the A-tensors' spatial size (ResNet-18's conv5 map at 224x224)
RELU_GAIN = math.sqrt(2.0)  # paper Sec. III.C: conv weights scaled for ReLU
A_CHANNELS = 64  # Table I: Dim (Out) of the visual, segmentation, depth and target processors
TARGET_DIM = 50  # GloVe 6B 50-d by default (the paper's 300-d: train.target_embedding)
DEPTH_STACK = ((3, 3), (2, 3), (2, 3), (2, 1), (2, 2))  # Table I strides of the 3x3 convs
DEPTH_INPUT = (384, 512)  # the paper's MonoDepth map: unpadded convs above make it 7x7
DEPTH_CHANNELS = (16, 32, 64, 64, 64)  # paper silent on the inner widths: chosen, last is 64

PROCESSORS: dict[str, Callable[[dict[str, list[int]]], nn.Module]] = {}


def processor(name: str):
    def wrap(factory):
        PROCESSORS[name] = factory
        return factory

    return wrap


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
    """A 1x1 convolution of (..., C, H, W) as one matrix product over the channels: the
    same maths as ``F.conv2d``, but under vmap with per-episode weights (savn) it is a batched
    matrix product rather than a grouped convolution (much slower on CPUs, also in bfloat16)."""
    y = torch.matmul(weight.flatten(1), x.flatten(-2)) + bias[:, None]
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
            x = _batched(lambda y: F.adaptive_avg_pool2d(y, GRID), x)
        return self.dropout(F.relu(_batched(self.first_layer, x)))


def _batched(fn, x: torch.Tensor) -> torch.Tensor:
    """Apply a 4-D-only op to (C, H, W) or (N, C, H, W)."""
    return fn(x.unsqueeze(0)).squeeze(0) if x.dim() == 3 else fn(x)


class DepthProcessor(Standardised):
    """Table I's depth row: five unpadded 3x3 convs with strides 3x3, 2x3, 2x3, 2x1, 2x2 take
    the paper's 384x512 map to 7x7. A map of another size is resized to 384x512 first
    (bilinear; our renders are smaller), so the stack is the paper's whatever the cache."""

    def __init__(self, channels: int = 1):
        super().__init__()
        widths = (channels, *DEPTH_CHANNELS)
        self.convs = nn.ModuleList(
            nn.Conv2d(widths[i], widths[i + 1], 3, stride=s) for i, s in enumerate(DEPTH_STACK)
        )
        self.out_channels = DEPTH_CHANNELS[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2 or (x.dim() == 3 and x.shape[-3] != self.convs[0].in_channels):
            x = x.unsqueeze(-3)  # (H, W) or (N, H, W) depth without a channel axis
        if tuple(x.shape[-2:]) != DEPTH_INPUT:
            x = _batched(lambda y: F.interpolate(y, DEPTH_INPUT, mode="bilinear"), x)
        x = F.relu(_batched(self.first_layer, x))
        for conv in self.convs[1:]:
            x = F.relu(conv(x))
        return x

    def first(self):
        return self.convs[0]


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

    def __init__(self, dim_out: int = 10):
        super().__init__()
        self.fc, self.out_channels = nn.Linear(4, dim_out), dim_out

    def forward(self, x: dict[str, torch.Tensor]) -> torch.Tensor:
        m = x["mask"].float()
        v = F.relu(self.fc(x["boxes"])) * m.unsqueeze(-1)
        return tile(v.sum(-2) / m.sum(-1, keepdim=True).clamp(min=1))


def _spatial(shapes: dict[str, list[int]], name: str, dropout: float) -> nn.Module:
    """A cache of vectors gets the vector processor, one of (C, H, W) maps the conv one."""
    shape = shapes["features"]
    if len(shape) == 1:
        return VectorProcessor(shape[0])
    if len(shape) == 3:
        return MapProcessor(shape[0], dropout)
    raise ValueError(f"{name}: cannot process features of shape {shape}")


@processor("rgb")
def _rgb(shapes, dropout=0.0):
    return _spatial(shapes, "rgb", dropout)


@processor("segmentation")
def _segmentation(shapes, dropout=0.0):
    # model source: 2048-d vector (Table I: FC -> 64); sensor source: a C x 7 x 7 occupancy map.
    return _spatial(shapes, "segmentation", 0.0)


@processor("depth")
def _depth(shapes, dropout=0.0):
    shape = shapes["features"]
    return DepthProcessor(shape[0] if len(shape) == 3 else 1)


@processor("region_feature")
def _region_feature(shapes, dropout=0.0):
    return RegionProcessor(shapes["features"][-1], attention=False)


@processor("region_attention")
def _region_attention(shapes, dropout=0.0):
    return RegionProcessor(shapes["features"][-1], attention=True)


@processor("region_proposal")
def _region_proposal(shapes, dropout=0.0):
    return ProposalProcessor()


class LSTMCell(nn.Module):
    """A plain LSTM cell (same maths as ``nn.LSTMCell``) written with Linear layers so that
    ``torch.func.vmap`` over per-episode weights needs no special batching rule.

    ``time_batched`` (a ``TimeBatchedGates``, set by the rollout for one batch of episodes)
    switches to one fused gate product per step whose weight gradient is taken once over the
    whole episode instead of once per step (same maths, see ``TimeBatchedGates``)."""

    time_batched: TimeBatchedGates | None = None

    def __init__(self, dim_in: int, hidden: int):
        super().__init__()
        self.ih, self.hh = nn.Linear(dim_in, 4 * hidden), nn.Linear(hidden, 4 * hidden)

    def gates(self, x, hx):
        if self.time_batched is not None:
            return self.time_batched(x, hx)
        return self.ih(x) + self.hh(hx)

    def forward(self, x, hx, cx):
        # Gates in the state's dtype (float32 under bfloat16 autocast): the cell runs 200 steps.
        i, f, g, o = self.gates(x, hx).to(hx.dtype).chunk(4, dim=-1)
        c = torch.sigmoid(f) * cx + torch.sigmoid(i) * torch.tanh(g)
        return torch.sigmoid(o) * torch.tanh(c), c


class _FusedGates(torch.autograd.Function):
    """y = [x, h] [W_ih, W_hh]^T + b_ih + b_hh with the weights' gradient left to
    ``TimeBatchedGates.flush``; the inputs' and biases' gradients are returned per step."""

    @staticmethod
    def forward(ctx, xh, w_ih, w_hh, b_ih, b_hh, owner):
        ctx.owner = owner
        ctx.save_for_backward(xh, w_ih, w_hh)
        return torch.addmm((b_ih + b_hh).to(xh.dtype), xh, owner.weight.t())

    @staticmethod
    def backward(ctx, g):
        xh, w_ih, w_hh = ctx.saved_tensors
        owner = ctx.owner
        g = g.to(xh.dtype)
        bias = g.sum(0).to(w_ih.dtype)
        if torch.is_grad_enabled():
            # A savn inner step differentiates this gradient again (create_graph): the plain,
            # recorded product, so the outer pass sees its dependence on the weights.
            w = torch.cat([w_ih, w_hh], 1).to(xh.dtype)
            return g @ w, None, None, bias, bias, None
        owner.stash(xh, g)
        return g @ owner.weight, None, None, bias, bias, None


class TimeBatchedGates:
    """The LSTM gate product of one batch of episodes, with its weight gradient taken at the
    end of the backward pass as one product over all steps: sum_t G_t^T [x_t, h_t] with
    K = T * N rows, instead of T products of K = N rows each added into a 6.4M-element
    gradient (at 512x7x7 and hidden 512 those per-step products and sums were a third of an
    update). ``dtype``: the products' dtype (bfloat16 under ``train.precision: bfloat16``,
    whose matrix units accumulate in float32); the weights are cast to it once per rollout.

    Only for shared LSTM weights (a3c, or savn with the LSTM not adapted per episode)."""

    def __init__(self, lstm: LSTMCell, dtype: torch.dtype):
        self.lstm, self.dtype = lstm, dtype
        with torch.no_grad():
            self.weight = torch.cat([lstm.ih.weight, lstm.hh.weight], 1).to(dtype)
        self.rows: list[tuple[torch.Tensor, torch.Tensor]] = []

    def __call__(self, x, hx):
        xh = torch.cat([x.to(self.dtype), hx.to(self.dtype)], -1)
        ih, hh = self.lstm.ih, self.lstm.hh
        return _FusedGates.apply(xh, ih.weight, hh.weight, ih.bias, hh.bias, self)

    def stash(self, xh: torch.Tensor, g: torch.Tensor) -> None:
        if not self.rows:
            # Runs once the engine has finished this backward pass (as DDP's reducer does).
            torch.autograd.Variable._execution_engine.queue_callback(self.flush)
        self.rows.append((xh, g))

    def flush(self) -> None:
        xh = torch.cat([r[0] for r in self.rows])
        g = torch.cat([r[1] for r in self.rows])
        self.rows = []
        dw = (g.t() @ xh).to(self.lstm.ih.weight.dtype)
        split = self.lstm.ih.in_features
        for layer, part in ((self.lstm.ih, dw[:, :split]), (self.lstm.hh, dw[:, split:])):
            w = layer.weight
            w.grad = part.contiguous() if w.grad is None else w.grad + part


class MVVIN(nn.Module):
    """Inputs -> A-tensors -> concat -> 1x1 conv (64x7x7) -> LSTMCell -> actor, critic."""

    def __init__(
        self,
        inputs: tuple[str, ...],
        shapes: dict[str, dict[str, list[int]]],
        input_cache: dict[str, str],
        hidden_size: int = 512,
        dropout: float = 0.0,
        normalize: bool = False,
        target_dim: int = TARGET_DIM,
    ):
        super().__init__()
        self.inputs, self.input_cache = tuple(inputs), dict(input_cache)
        self.processors = nn.ModuleDict(
            {i: PROCESSORS[i](shapes[input_cache[i]], dropout) for i in self.inputs}
        )
        # Per-channel standardisation of each cached feature (not in the paper; off at its
        # scale), folded into each processor's first linear layer (``Standardised``): buffers,
        # so a checkpoint carries the training caches' statistics with it.
        if normalize:
            for name, proc in self.processors.items():
                if isinstance(proc, Standardised):
                    shape = shapes[input_cache[name]]["features"]
                    proc.standardise(shape[0] if len(shape) == 3 else shape[-1])
        self.target = nn.Linear(target_dim, A_CHANNELS)  # Table I: target FC -> 64
        self.action = nn.Linear(NUM_ACTIONS, 10)  # Table I: action FC 6 -> 10
        channels = sum(p.out_channels for p in self.processors.values()) + A_CHANNELS + 10
        self.fuse = nn.Conv2d(channels, A_CHANNELS, 1)  # Sec. III.C: pointwise aggregation
        self.lstm = LSTMCell(A_CHANNELS * GRID * GRID, hidden_size)
        self.actor, self.critic = nn.Linear(hidden_size, NUM_ACTIONS), nn.Linear(hidden_size, 1)
        self.hidden_size = hidden_size
        self._init_weights()

    def _init_weights(self) -> None:
        # SAVN's scheme: Xavier-uniform everywhere, zero biases, conv weights times the ReLU
        # gain sqrt(2) (paper Sec. III.C), actor columns of norm 0.01 and critic of norm 1.
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
                if isinstance(m, nn.Conv2d):
                    m.weight.data.mul_(RELU_GAIN)
        for layer, std in ((self.actor, 0.01), (self.critic, 1.0)):
            w = torch.randn_like(layer.weight)
            layer.weight.data.copy_(w * std / w.pow(2).sum(1, keepdim=True).sqrt())

    def set_feature_stats(self, stats: dict[str, tuple[torch.Tensor, torch.Tensor]]) -> None:
        """``{cache: (mean, std)}`` of the training features (``feature_stats``)."""
        for name, proc in self.processors.items():
            if isinstance(proc, Standardised) and proc.standardised:
                mean, std = stats[self.input_cache[name]]
                proc.in_mean.copy_(mean.flatten())
                proc.in_std.copy_(std.flatten())

    def embed(self, obs: dict, target_emb: torch.Tensor, prev_probs: torch.Tensor):
        """The embedding e_i of eq. (2): (..., 64 * 7 * 7)."""
        parts = []
        for name, proc in self.processors.items():
            x = obs[self.input_cache[name]]
            parts.append(
                proc(x if isinstance(proc, RegionProcessor | ProposalProcessor) else x["features"])
            )
        parts.append(tile(F.relu(self.target(target_emb))))
        parts.append(tile(F.relu(self.action(prev_probs))))
        fused = pointwise(torch.cat(parts, dim=-3), self.fuse.weight, self.fuse.bias)
        return F.relu(fused).flatten(-3)

    def forward(self, obs, target_emb, prev_probs, hx=None, cx=None):
        """Logits, value and the new LSTM state; without a state (``hx`` None) the embedding
        alone (``train.learners.forward`` runs it per episode under vmap)."""
        if hx is None:
            return self.embed(obs, target_emb, prev_probs)
        hx, cx = self.lstm(self.embed(obs, target_emb, prev_probs), hx, cx)
        return self.actor(hx), self.critic(hx).squeeze(-1), hx, cx


def feature_stats(arrays: dict[str, dict], rows: int = 4096) -> dict[str, tuple]:
    """Per-channel mean and std of each cache's ``features`` over up to ``rows`` evenly spaced
    rows (regions: over the valid ones only); std floored at 1e-3 (constant channels)."""
    out = {}
    for cache, arrs in arrays.items():
        a = arrs["features"]
        step = max(1, len(a) // rows)
        x = torch.tensor(np.asarray(a[::step]), dtype=torch.float32)
        if x.dim() == 4:  # (N, C, H, W)
            x = x.transpose(0, 1).flatten(1)
            mean, std = x.mean(1), x.std(1)
            mean, std = mean[:, None, None], std[:, None, None]
        else:
            if x.dim() == 3:  # (N, R, D) regions: the valid ones
                valid = torch.tensor(np.asarray(arrs["mask"][::step]), dtype=torch.bool)
                x = x[valid] if valid.any() else x.flatten(0, 1)
            mean, std = x.mean(0), x.std(0)
        out[cache] = (mean, std.nan_to_num(1.0).clamp(min=1e-3))
    return out


class InteractionLoss(nn.Module):
    """SAVN's learned interaction loss L_int^phi: the last 6 steps of [hidden ++ policy],
    (6, H + 6), time steps as Conv1d channels; Conv1d(6->10, k2) + LeakyReLU,
    Conv1d(10->1, k2, dilation 2) + LeakyReLU, then the L2 norm. One value per episode."""

    def __init__(self, steps: int = 6):
        super().__init__()
        self.conv1 = nn.Conv1d(steps, 10, 2)
        self.conv2 = nn.Conv1d(10, 1, 2, dilation=2)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        x = F.leaky_relu(self.conv2(F.leaky_relu(self.conv1(history))))
        return x.flatten(-2).norm(dim=-1)
