"""The MVV-IN network (paper Sec. III.B-III.D, Table I).

Each input has a *processor* that turns its cached feature into an aggregatable tensor
(A-tensor) of shape (C, 7, 7); the A-tensors are concatenated, a pointwise convolution makes
64x7x7, which is flattened (3136) into an LSTMCell(512) whose hidden state feeds an actor
(6 logits) and a critic (1). Processors are registered by the modalities
(``featurize.registry``; ``PROCESSORS`` looks one up by input name, importing only the module of
that input's modality) and are built from the cache's per-row array shapes.

Every op uses negative dimensions, so the network runs on a batch (N, ...) and, under
``torch.func.vmap`` with per-episode weights (``savn``), on one unbatched example.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from featurize import registry
from pipeline.constants import NUM_ACTIONS
from train.processors import A_CHANNELS, GRID, ReLUDropout, Standardised, pointwise, tile

RELU_GAIN = math.sqrt(2.0)  # paper Sec. III.C: conv weights scaled for ReLU
TARGET_DIM = 50  # GloVe 6B 50-d by default (the paper's 300-d: train.target_embedding)
KEEP = "input_keep"
"""The key of an observation that holds modality dropout's draws (``draw_keep``): input name
-> (N,) float, 1 where that input's A-tensor is kept and 0 where it is zeroed."""


class Processors(Mapping):
    """Input name -> processor factory ``(shapes, dropout) -> nn.Module``, from the registry.
    A lookup imports only the module of that input's modality; iterating imports them all."""

    def __getitem__(self, name: str) -> Callable[..., nn.Module]:
        try:
            return registry.processor(name)
        except registry.UnknownModalityError as e:
            raise KeyError(str(e)) from None

    def __iter__(self) -> Iterator[str]:
        return iter(registry.input_names())

    def __len__(self) -> int:
        return len(registry.input_names())


PROCESSORS = Processors()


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
        # The weights are inputs for autograd's sake only: their gradient comes from
        # ``TimeBatchedGates.flush`` (or the recorded product of savn's inner steps), and the
        # product reads ``owner.weight``, their concatenation in the products' dtype.
        ctx.owner, ctx.bias_dtype = owner, b_ih.dtype
        ctx.save_for_backward(xh)
        return torch.addmm((b_ih + b_hh).to(xh.dtype), xh, owner.weight.t())

    @staticmethod
    def backward(ctx, g):
        (xh,) = ctx.saved_tensors
        owner = ctx.owner
        g = g.to(xh.dtype)
        bias = g.sum(0).to(ctx.bias_dtype)
        if torch.is_grad_enabled():
            # A savn inner step differentiates this gradient again (create_graph): a recorded
            # product, so the outer pass sees its dependence on the weights.
            dx = _ProductOfCast.apply(g, owner.recorded(), owner.weight)
            return dx, None, None, bias, bias, None
        owner.stash(xh, g)
        return g @ owner.weight, None, None, bias, bias, None


class _ProductOfCast(torch.autograd.Function):
    """g @ w with ``w_cast`` (w in the products' dtype, not recorded) standing in for w: w's
    gradient is taken in that dtype and handed to w in w's own, so the steps' gradients add
    up in float32 where w is float32 (a cast recorded once per batch would add them in
    bfloat16; one recorded per step costs a 2048x3648 copy each time)."""

    @staticmethod
    def forward(ctx, g, w, w_cast):
        ctx.save_for_backward(g, w_cast)
        ctx.w_dtype = w.dtype
        return g @ w_cast

    @staticmethod
    def backward(ctx, up):
        g, w_cast = ctx.saved_tensors
        up = up.to(g.dtype)
        return up @ w_cast.t(), (g.t() @ up).to(ctx.w_dtype), None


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
        self._recorded: torch.Tensor | None = None

    def recorded(self) -> torch.Tensor:
        """[W_ih, W_hh] with its dependence on the weights recorded, made once per batch of
        episodes: savn's inner steps take it in every step's gradient (a 2048x3648
        concatenation per step at the paper's shapes was about a fifth of a savn update)."""
        if self._recorded is None:
            self._recorded = torch.cat([self.lstm.ih.weight, self.lstm.hh.weight], 1)
        return self._recorded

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
        input_dropout: Mapping[str, float] | None = None,
    ):
        super().__init__()
        self.inputs = tuple(inputs)
        self.input_dropout = {k: float(v) for k, v in (input_dropout or {}).items() if v > 0}
        self.withheld: frozenset[str] = frozenset()
        """Inputs zeroed in every episode, training or not (an evaluation's ``--without``)."""
        self.input_cache = {i: input_cache[i] for i in self.inputs}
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
        # SAVN drops out the image embedding (in its processor) and again after the pointwise
        # aggregation, before the LSTM.
        self.relu_dropout = ReLUDropout(dropout)
        self.lstm = LSTMCell(A_CHANNELS * GRID * GRID, hidden_size)
        self.actor, self.critic = nn.Linear(hidden_size, NUM_ACTIONS), nn.Linear(hidden_size, 1)
        self.hidden_size = hidden_size
        self._init_weights()

    def _init_weights(self) -> None:
        # SAVN's scheme: Xavier-uniform everywhere, zero biases, actor columns of norm 0.01 and
        # critic of norm 1. The ReLU gain sqrt(2) multiplies the processors' convolutions only
        # (paper Sec. III.C: the A-tensor convolutions; SAVN: its image 1x1 conv), not the
        # pointwise aggregation.
        gained = {id(m) for m in self.processors.modules() if isinstance(m, nn.Conv2d)}
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
                if id(m) in gained:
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

    def draw_keep(self, n: int, device, dtype) -> dict[str, torch.Tensor] | None:
        """Modality dropout's draws for ``n`` episodes or states from torch's global generator
        (``obs[KEEP]``), zeros for the ``withheld`` inputs; None when no input is dropped
        (modality dropout draws only in training)."""
        keep = {}
        if self.training:
            for name, p in sorted(self.input_dropout.items()):
                keep[name] = (torch.rand(n, device=device) >= p).to(dtype)
        for name in sorted(self.withheld):
            keep[name] = torch.zeros(n, device=device, dtype=dtype)
        return keep or None

    def embed(self, obs: dict, target_emb: torch.Tensor, prev_probs: torch.Tensor):
        """The embedding e_i of eq. (2): (..., 64 * 7 * 7). An input named in ``obs[KEEP]``
        has its A-tensor multiplied by its draw (modality dropout)."""
        parts, keep = [], obs.get(KEEP) or {}
        for name, proc in self.processors.items():
            x = obs[self.input_cache[name]]
            a = proc(x if getattr(proc, "reads_arrays", False) else x["features"])
            if name in keep:
                a = a * keep[name].to(a.dtype)[..., None, None, None]
            parts.append(a)
        parts.append(tile(F.relu(self.target(target_emb))))
        parts.append(tile(F.relu(self.action(prev_probs))))
        fused = pointwise(torch.cat(parts, dim=-3), self.fuse.weight, self.fuse.bias)
        return self.relu_dropout(fused).flatten(-3)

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
    (6, H + 6), time steps as Conv1d channels; two causal temporal convolutions, each padded
    on the left by (kernel - 1) x dilation so that the length H + 6 is kept (SAVN pads both
    sides and chomps the right: the same outputs): Conv1d(6->10, k2) + LeakyReLU,
    Conv1d(10->1, k2, dilation 2) + LeakyReLU, then the L2 norm. One value per episode."""

    KERNEL = 2

    def __init__(self, steps: int = 6):
        super().__init__()
        self.conv1 = nn.Conv1d(steps, 10, self.KERNEL)
        self.conv2 = nn.Conv1d(10, 1, self.KERNEL, dilation=2)

    def temporal(self, history: torch.Tensor) -> torch.Tensor:
        """(..., 1, H + 6): the convolutions' output before the norm."""
        x = history
        for conv in (self.conv1, self.conv2):
            x = F.pad(x, ((self.KERNEL - 1) * conv.dilation[0], 0))
            x = F.leaky_relu(conv(x))
        return x

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        return self.temporal(history).flatten(-2).norm(dim=-1)
