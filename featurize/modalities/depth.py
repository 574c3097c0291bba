"""The depth modality: a depth map per frame (paper: MonoDepth's, 384x512), rendered or
predicted from RGB, and two training inputs reading it: ``depth`` (Table I's depth row: five
unpadded strided 3x3 convs to 7x7, the map resized to 384x512 first) and ``depth_native``
(not in the paper: stride-2 convs at the map's own size, for maps smaller than the paper's).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from featurize import registry
from featurize.config import ModalityConfig, check_size
from featurize.encoders import RANDOM_SEED, Encoder, imagenet_normalise, load_state, to_float_images
from train.processors import GRID, Standardised, batched

DEPTH_STACK = ((3, 3), (2, 3), (2, 3), (2, 1), (2, 2))  # Table I strides of the 3x3 convs
DEPTH_INPUT = (384, 512)  # the paper's MonoDepth map: unpadded convs above make it 7x7
DEPTH_CHANNELS = (16, 32, 64, 64, 64)  # paper silent on the inner widths: chosen, last is 64


@dataclass(frozen=True)
class DepthConfig(ModalityConfig):
    """``featurize.depth``."""

    map_size: tuple[int, ...] = (384, 512)
    """(height, width) of a depth map output (paper: 384x512). The ``depth`` input resizes any
    map to 384x512 itself (``depth_native`` reads it at this size), so a smaller map (e.g. the
    render size) stores the same depth in fewer bytes."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_size("map_size", self.map_size)


DEPTH = registry.register(registry.Modality("depth", settings=DepthConfig))


@DEPTH.encoder("sensor", "depth_map", default=True)
class DepthMap(Encoder):
    """The rendered z-depth in metres (an RGB-D camera), resized to ``map_size``."""

    needs = ("depth",)
    fingerprint = classmethod(lambda cls, spec: "none")

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        self.outputs = {"features": ((1, *spec.map_size), "float")}

    @classmethod
    def input_size_of(cls, spec):
        return list(spec.map_size)

    def encode(self, batch):
        d = batch["depth"].float().unsqueeze(1)
        return {"features": F.interpolate(d, size=tuple(self.spec.map_size), mode="nearest")}


def _conv3x3_elu(cin: int, cout: int) -> nn.Module:
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(cin, cout, 3), nn.ELU(inplace=True))


class MonoDepthNet(nn.Module):
    """Monodepth2's architecture (Godard et al. 2019): a ResNet-18 encoder and a U-Net decoder
    of nearest upsampling, skip connections and ELU convs ending in a sigmoid disparity."""

    ENC = (64, 64, 128, 256, 512)
    DEC = (16, 32, 64, 128, 256)

    def __init__(self, min_depth: float = 0.1, max_depth: float = 100.0):
        super().__init__()
        import torchvision

        self.encoder = torchvision.models.resnet18(weights=None)
        self.encoder.fc = nn.Identity()
        self.min_depth, self.max_depth = min_depth, max_depth
        self.up0, self.up1 = nn.ModuleList(), nn.ModuleList()
        for i in range(4, -1, -1):
            cin = self.ENC[-1] if i == 4 else self.DEC[i + 1]
            self.up0.append(_conv3x3_elu(cin, self.DEC[i]))
            skip = self.ENC[i - 1] if i > 0 else 0
            self.up1.append(_conv3x3_elu(self.DEC[i] + skip, self.DEC[i]))
        self.disp = nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(self.DEC[0], 1, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised RGB -> (B, 1, H, W) depth in metres."""
        e = self.encoder
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        feats = [f0, f1, f2, f3, e.layer4(f3)]
        y = feats[-1]
        for j, i in enumerate(range(4, -1, -1)):
            y = F.interpolate(self.up0[j](y), scale_factor=2, mode="nearest")
            if i > 0:
                skip = feats[i - 1]
                y = torch.cat([y[..., : skip.shape[-2], : skip.shape[-1]], skip], 1)
            y = self.up1[j](y)
        disp = torch.sigmoid(self.disp(y))[..., : x.shape[-2], : x.shape[-1]]
        lo, hi = 1 / self.max_depth, 1 / self.min_depth
        return 1.0 / (lo + (hi - lo) * disp)


@DEPTH.encoder("model", "monodepth2_resnet18", default=True)
class MonoDepth(Encoder):
    """Depth predicted from RGB by a MonoDepth-style network, as a ``map_size`` map (metres)."""

    def __init__(self, spec, device="cpu"):
        super().__init__(spec, device)
        path = self.weights_path(spec)
        torch.manual_seed(RANDOM_SEED)
        self.net = MonoDepthNet()
        if path is not None:
            load_state(self.net, path)
        self.net.eval().to(self.device)
        self.outputs = {"features": ((1, *spec.map_size), "float")}

    def encode(self, batch):
        d = self.net(imagenet_normalise(to_float_images(batch["rgb"], self.spec.input_size)))
        return {"features": F.interpolate(d, size=tuple(self.spec.map_size), mode="bilinear")}


class DepthProcessor(Standardised):
    """Unpadded 3x3 convs with ReLUs from a depth map to 7x7. By default Table I's depth row:
    five convs with strides 3x3, 2x3, 2x3, 2x1, 2x2 take the paper's 384x512 map to 7x7, and a
    map of another size is resized to ``input_size`` (384x512) first (bilinear; our renders
    are smaller), so the stack is the paper's whatever the cache. Output sides above 7 are
    average-pooled to 7."""

    def __init__(
        self,
        channels: int = 1,
        strides: tuple[tuple[int, int], ...] = DEPTH_STACK,
        widths: tuple[int, ...] = DEPTH_CHANNELS,
        input_size: tuple[int, int] = DEPTH_INPUT,
    ):
        super().__init__()
        w = (channels, *widths)
        self.convs = nn.ModuleList(
            nn.Conv2d(w[i], w[i + 1], 3, stride=s) for i, s in enumerate(strides)
        )
        self.out_channels, self.input_size = widths[-1], tuple(input_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2 or (x.dim() == 3 and x.shape[-3] != self.convs[0].in_channels):
            x = x.unsqueeze(-3)  # (H, W) or (N, H, W) depth without a channel axis
        if tuple(x.shape[-2:]) != self.input_size:
            x = batched(lambda y: F.interpolate(y, self.input_size, mode="bilinear"), x)
        x = F.relu(batched(self.first_layer, x))
        for conv in self.convs[1:]:
            x = F.relu(conv(x))
        if tuple(x.shape[-2:]) != (GRID, GRID):
            x = batched(lambda y: F.adaptive_avg_pool2d(y, GRID), x)
        return x

    def first(self):
        return self.convs[0]


def native_stack(size: tuple[int, int]) -> int:
    """How many stride-2 unpadded 3x3 convs a ``size`` map takes while both sides stay >= 7
    (128x128: 63, 31, 15, 7, four convs; 64x64: three)."""
    h, w = size
    n = 0
    while min((h - 3) // 2 + 1, (w - 3) // 2 + 1) >= GRID:
        h, w, n = (h - 3) // 2 + 1, (w - 3) // 2 + 1, n + 1
    if n == 0:
        raise ValueError(
            f"depth_native: a {h}x{w} depth map is too small for one stride-2 3x3 conv to "
            f"keep {GRID}x{GRID}; store depth at >= 15x15 (featurize.depth.map_size)"
        )
    return n


def native_depth_processor(size: tuple[int, int], channels: int = 1) -> DepthProcessor:
    """Not in the paper: the depth map at its own size (no upsampling of a 128x128 render to
    384x512, 12x the pixels), through :func:`native_stack`'s stride-2 convs of widths 16, 32,
    64, 64, ... (the last 64), then average pooling to 7x7 where a side is still larger. At
    128x128 that is 63, 31, 15, 7: 21.9 MFLOP a state forward against Table I's 80.7."""
    n = native_stack(size)
    widths = (*(min(16 * 2**i, DEPTH_CHANNELS[-1]) for i in range(n - 1)), DEPTH_CHANNELS[-1])
    return DepthProcessor(channels, ((2, 2),) * n, widths, size)


def _map_shape(shapes) -> tuple[int, tuple[int, int]]:
    shape = shapes["features"]
    return (shape[0] if len(shape) == 3 else 1), tuple(shape[-2:])


@DEPTH.processor("depth")
def _depth(shapes, dropout=0.0):
    return DepthProcessor(_map_shape(shapes)[0])


@DEPTH.processor("depth_native")
def _depth_native(shapes, dropout=0.0):
    channels, size = _map_shape(shapes)
    return native_depth_processor(size, channels)
