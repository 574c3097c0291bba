"""The model follows SAVN's own code where the paper builds on it: dropout after the pointwise
aggregation, the ReLU gain on the processors' convolutions only, and causal temporal
convolutions in the learned interaction loss that keep the sequence length."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from train.config import INPUT_CACHE
from train.model import MVVIN, TARGET_DIM, InteractionLoss
from train.processors import ReLUDropout

SHAPES = {"rgb": {"features": [512, 7, 7]}, "depth": {"features": [1, 48, 64]}}


def _inputs(n: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    obs = {
        "rgb": {"features": torch.rand(n, 512, 7, 7, generator=g)},
        "depth": {"features": torch.rand(n, 1, 48, 64, generator=g)},
    }
    return obs, torch.rand(n, TARGET_DIM, generator=g), torch.rand(n, 6, generator=g)


def _xavier_bound(conv: nn.Conv2d) -> float:
    k = conv.kernel_size[0] * conv.kernel_size[1]
    return math.sqrt(6.0 / (conv.in_channels * k + conv.out_channels * k))


def test_relu_gain_multiplies_the_processor_convolutions_only():
    torch.manual_seed(0)
    model = MVVIN(("rgb", "depth"), SHAPES, INPUT_CACHE, hidden_size=8)
    convs = [m for m in model.processors.modules() if isinstance(m, nn.Conv2d)]
    assert len(convs) == 1 + 5  # the RGB 1x1 conv and Table I's five depth convs
    for conv in convs:
        bound, top = _xavier_bound(conv), conv.weight.abs().max().item()
        # Uniform(-b, b) times sqrt(2): above b (with near certainty at these sizes), never
        # above sqrt(2) b.
        assert bound < top <= math.sqrt(2.0) * bound + 1e-7
    fuse = model.fuse
    assert fuse.weight.abs().max().item() <= _xavier_bound(fuse) + 1e-7
    assert fuse.weight.abs().max().item() > 0.9 * _xavier_bound(fuse)


def test_dropout_follows_the_pointwise_aggregation():
    torch.manual_seed(0)
    model = MVVIN(("rgb",), SHAPES, INPUT_CACHE, hidden_size=8, dropout=0.5)
    # Only the aggregation's dropout left: the processor's is switched off.
    for m in model.processors.modules():
        if isinstance(m, ReLUDropout):
            m.p = 0.0
    obs, target, action = _inputs(64)
    model.eval()
    plain = model.embed(obs, target, action)
    model.train()
    torch.manual_seed(1)
    dropped = model.embed(obs, target, action)
    assert plain.shape == dropped.shape == (64, 64 * 7 * 7)
    on = plain > 0
    kept = dropped[on] != 0
    # Inverted dropout after the ReLU: each entry is 0 or twice its value without dropout.
    torch.testing.assert_close(dropped[on][kept], 2 * plain[on][kept])
    assert (dropped[~on] == 0).all()
    assert 0.45 < kept.float().mean().item() < 0.55


def _savn_temporal(loss: InteractionLoss, history: torch.Tensor) -> torch.Tensor:
    """SAVN's formulation: each convolution padded by (k - 1) x dilation on both sides, then
    that many positions chomped off the right."""
    x = history.unsqueeze(0)
    for conv in (loss.conv1, loss.conv2):
        pad = (conv.kernel_size[0] - 1) * conv.dilation[0]
        x = F.conv1d(x, conv.weight, conv.bias, padding=pad, dilation=conv.dilation)
        x = F.leaky_relu(x[..., :-pad])
    return x.squeeze(0)


def test_interaction_loss_keeps_the_sequence_length_as_savn_does():
    torch.manual_seed(0)
    loss = InteractionLoss(6)
    history = torch.randn(6, 20)  # 6 steps of [hidden (14) ++ policy (6)]
    out = loss.temporal(history)
    assert out.shape == (1, 20)
    torch.testing.assert_close(out, _savn_temporal(loss, history))
    torch.testing.assert_close(loss(history), out.flatten().norm())
    batched = torch.stack([history, 2 * history])
    assert loss.temporal(batched).shape == (2, 1, 20)


def test_interaction_loss_by_hand():
    loss = InteractionLoss(1)
    with torch.no_grad():
        loss.conv1.weight.zero_()
        loss.conv1.bias.zero_()
        loss.conv1.weight[0, 0] = torch.tensor([2.0, 1.0])  # 2 x[t-1] + x[t]
        loss.conv2.weight.zero_()
        loss.conv2.bias.zero_()
        loss.conv2.weight[0, 0] = torch.tensor([1.0, 1.0])  # y[t-2] + y[t]
    x = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    # Layer 1 (left pad 1): [1, 2 + 2, 4 + 3, 6 + 4] = [1, 4, 7, 10] (all positive).
    # Layer 2 (left pad 2, dilation 2): [0 + 1, 0 + 4, 1 + 7, 4 + 10] = [1, 4, 8, 14].
    assert loss.temporal(x).tolist() == [[1.0, 4.0, 8.0, 14.0]]
    assert loss(x).item() == pytest.approx(math.sqrt(1 + 16 + 64 + 196))


def test_pointwise_is_a_1x1_convolution_batched_and_per_example():
    import torch.nn.functional as F

    from train.processors import pointwise

    g = torch.Generator().manual_seed(0)
    x = torch.randn(5, 12, 7, 7, generator=g)
    w, b = torch.randn(4, 12, 1, 1, generator=g), torch.randn(4, generator=g)
    want = F.conv2d(x, w, b)
    got = pointwise(x, w, b)  # one GEMM over the batch's positions
    assert got.shape == want.shape and torch.allclose(got, want, atol=1e-5)
    per = torch.func.vmap(lambda e: pointwise(e, w, b))(x)  # the per-example (savn) path
    assert torch.allclose(per, want, atol=1e-5)
    assert pointwise(x[:0], w, b).shape == (0, 4, 7, 7)  # an empty batch (every episode done)
    with torch.autocast("cpu", torch.bfloat16):
        fast = pointwise(x, w, b)
    assert fast.dtype == torch.bfloat16
    assert (fast.float() - want).abs().max() < 0.05 * want.abs().max()


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_relu_dropout_gives_the_values_of_relu_then_a_masked_scale(dtype):
    from train.processors import _ReLUDropout

    gen = torch.Generator().manual_seed(3)
    x = torch.randn(16, 64, 7, 7, generator=gen).to(dtype).requires_grad_()
    keep = torch.rand(16, 64, 7, 7, generator=gen) > 0.25
    g = torch.randn(16, 64, 7, 7, generator=gen).to(dtype)
    y = _ReLUDropout.apply(x, keep, 4 / 3)
    (dx,) = torch.autograd.grad(y, x, g)
    passed = keep & (x > 0)
    assert y.dtype == dtype and dx.dtype == dtype
    assert torch.equal(y, torch.where(passed, x.detach() * (4 / 3), 0))
    assert torch.equal(dx, torch.where(passed, g * (4 / 3), 0))


def test_relu_dropout_keeps_each_value_with_its_probability_and_scales_it_back():
    from torch.func import vmap

    torch.manual_seed(0)
    drop = ReLUDropout(0.25)
    assert drop.scale == 4 / 3
    x = torch.randn(64, 64, 7, 7, requires_grad=True)
    y = drop(x)
    positive = x > 0
    kept = y != 0
    assert not (kept & ~positive).any()
    assert 0.74 < kept[positive].float().mean().item() < 0.76
    torch.testing.assert_close(y[kept], x[kept] * 4 / 3)
    y.backward(torch.ones_like(y))
    assert torch.equal(x.grad, kept.float() * 4 / 3)  # the gradient flows where it was kept
    drop.eval()
    assert torch.equal(drop(x), F.relu(x))
    # Per-episode weights (savn) run it under vmap, each example with its own mask.
    drop.train()
    out = vmap(drop, randomness="different")(torch.ones(8, 1000))
    assert out.shape == (8, 1000) and not torch.equal(out[0], out[1])
    assert set(out.unique().tolist()) <= {0.0, torch.tensor(4 / 3).item()}


def test_product_of_cast_adds_the_steps_weight_gradients_in_the_weights_dtype():
    """savn's inner-step gradient through the fused gates multiplies by a bfloat16 copy of the
    float32 weights: each product's weight gradient reaches the weights cast to float32, so
    the steps' gradients add up in float32."""
    from train.model import _ProductOfCast

    gen = torch.Generator().manual_seed(0)
    w = torch.randn(64, 48, generator=gen).requires_grad_()
    w_cast = w.detach().to(torch.bfloat16)
    gs = [torch.randn(5, 64, generator=gen).to(torch.bfloat16).requires_grad_() for _ in range(3)]
    ups = [torch.randn(5, 48, generator=gen).to(torch.bfloat16) for _ in range(3)]
    ys = [_ProductOfCast.apply(g, w, w_cast) for g in gs]
    for g, y in zip(gs, ys, strict=True):
        assert y.dtype == torch.bfloat16 and torch.equal(y, g.detach() @ w_cast)
    sum((y.float() * up.float()).sum() for y, up in zip(ys, ups, strict=True)).backward()
    assert w.grad.dtype == torch.float32
    want = torch.zeros_like(w)
    for g, up in zip(gs, ups, strict=True):
        want += (g.detach().t() @ up).float()
    torch.testing.assert_close(w.grad, want, rtol=0, atol=1e-6)
    for g, up in zip(gs, ups, strict=True):
        assert torch.equal(g.grad, up @ w_cast.t())
