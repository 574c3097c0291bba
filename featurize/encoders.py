"""What every encoder shares: the ``Encoder`` base, weights loading, image normalisation.

The encoders themselves live with their modality (``featurize.modalities.<name>``, registered on
its ``Modality``). An encoder takes a collated batch of frames (``featurize.frames``: ``rgb``
(B, H, W, 3) uint8, ``depth`` (B, H, W) float32 metres, ``semantic`` (B, H, W) uint8,
``objects.*``) and returns one tensor per declared output, ``features`` first; ``outputs`` gives
each one's per-frame shape and storage dtype before anything runs, so the stage can size the
cache and the tests can check it.

Weights (``ModalityConfig.weights``): ``pretrained`` looks for the usual file in the torch hub
cache (``$TORCH_HOME/hub/checkpoints``) and fails with the path it looked at when it is absent;
``random`` seeds torch with 0 first, so random features are reproducible; anything else is a
file path. ``weights_fingerprint`` records which of these made a cache.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from featurize import registry
from featurize.config import ModalityConfig
from pipeline.provenance import file_fingerprint

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RANDOM_SEED = 0


class WeightsMissingError(FileNotFoundError):
    """Pretrained weights were asked for and are not on this machine."""


def encoder_class(modality: str, spec: ModalityConfig) -> type[Encoder]:
    """The Encoder class ``spec`` names for ``modality`` (its module imported)."""
    return registry.load(modality).encoder_class(spec)


def encoder_name(modality: str, spec: ModalityConfig) -> str:
    return registry.load(modality).encoder_name(spec)


def build_encoder(modality: str, spec: ModalityConfig, device: str = "cpu") -> Encoder:
    """The encoder ``spec`` names, with its weights loaded, in eval mode on ``device``; its
    outputs must be the modality's cache layout."""
    encoder = encoder_class(modality, spec)(spec, device)
    layout = registry.load(modality).layout
    if tuple(encoder.outputs) != tuple(layout):
        raise ValueError(
            f"featurize.{modality}: encoder {encoder.name} declares outputs "
            f"{list(encoder.outputs)}, the modality's cache holds {list(layout)}"
        )
    return encoder


def resolve_weights(weights: str, hub_files: tuple[str, ...], what: str) -> Path | None:
    """The weights file to load, or None for random weights."""
    if weights == "random":
        return None
    if weights == "pretrained":
        hub = Path(torch.hub.get_dir()) / "checkpoints"
        for name in hub_files:
            if (hub / name).exists():
                return hub / name
        looked = ", ".join(str(hub / n) for n in hub_files) or "(no hub file is known)"
        raise WeightsMissingError(
            f"{what}: pretrained weights are not on this machine (looked for {looked}); put the "
            f"file there (TORCH_HOME sets the folder), give a file with `weights: PATH`, or ask "
            f"for `weights: random` in params.yaml"
        )
    path = Path(weights)
    if not path.is_file():
        raise WeightsMissingError(f"{what}: weights file {path} not found")
    return path


def fingerprint_of(path: Path | None) -> str:
    return f"random-seed{RANDOM_SEED}" if path is None else f"file:{file_fingerprint(path)}"


def load_state(module: nn.Module, path: Path, drop_prefixes: tuple[str, ...] = ()) -> None:
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    state = {k: v for k, v in state.items() if not k.startswith(drop_prefixes)}
    module.load_state_dict(state)


def halvings(n: int, times: int) -> int:
    """Size after ``times`` stride-2 layers with 'same' padding (ceil division each time)."""
    for _ in range(times):
        n = math.ceil(n / 2)
    return n


def to_float_images(rgb: torch.Tensor, size: tuple[int, int] | None) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, h, w) float in [0, 1], resized to ``size``."""
    x = rgb.permute(0, 3, 1, 2).float().div_(255.0)
    if size is not None and tuple(x.shape[-2:]) != tuple(size):
        x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False, antialias=True)
    return x


def imagenet_normalise(x: torch.Tensor) -> torch.Tensor:
    mean = x.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = x.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (x - mean) / std


class Encoder:
    """Base: ``outputs`` {name: (shape, dtype)}, ``needs`` frame keys, ``encode(batch)``."""

    modality: str
    source: str
    name: str
    needs: tuple[str, ...] = ("rgb",)

    HUB_FILES: tuple[str, ...] = ()
    precisions: tuple[str, ...] = ("float32",)
    """Numeric paths this encoder runs (``ModalityConfig.precision``); only networks take
    ``bfloat16``."""

    def __init__(self, spec: ModalityConfig, device: str = "cpu"):
        self.compute_precision_of(spec)
        self.spec = spec
        self.device = torch.device(device)
        self.weights_fingerprint = self.fingerprint(spec)
        self.outputs: dict[str, tuple[tuple[int, ...], str]] = {}

    @classmethod
    def weights_path(cls, spec: ModalityConfig) -> Path | None:
        """The weights file this spec loads (None: random). Raises WeightsMissingError."""
        return resolve_weights(spec.weights, cls.HUB_FILES, f"{cls.modality} encoder {cls.name}")

    @classmethod
    def fingerprint(cls, spec: ModalityConfig) -> str:
        """What ``weights_fingerprint`` the cache of this spec records (no network is built)."""
        return fingerprint_of(cls.weights_path(spec))

    @classmethod
    def compute_precision_of(cls, spec: ModalityConfig) -> str:
        """The numeric path a cache of this spec records; refuses one this encoder lacks."""
        if spec.precision not in cls.precisions:
            raise ValueError(
                f"featurize.{cls.modality}: encoder {cls.name} computes in {list(cls.precisions)}, "
                f"not {spec.precision!r} (set `precision: float32`)"
            )
        return spec.precision

    @property
    def bfloat16(self) -> bool:
        """Whether this encoder runs the bfloat16 path (channels_last, autocast bfloat16)."""
        return self.spec.precision == "bfloat16"

    @classmethod
    def input_size_of(cls, spec: ModalityConfig) -> list[int]:
        """What the cache records as the input size of this spec."""
        return list(spec.input_size)

    @property
    def input_size(self) -> list[int]:
        return self.input_size_of(self.spec)

    def describe(self) -> dict:
        return {
            "modality": self.modality,
            "source": self.source,
            "encoder": self.name,
            "weights_fingerprint": self.weights_fingerprint,
            "input_size": self.input_size,
            "outputs": {k: {"shape": list(s), "dtype": d} for k, (s, d) in self.outputs.items()},
        }

    def encode(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def __call__(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        with torch.inference_mode():
            out = self.encode({k: v.to(self.device) for k, v in batch.items() if k in self.needs})
        return {k: v.cpu() for k, v in out.items()}


# --- RGB -----------------------------------------------------------------------------------------


def storage_dtype(declared: str, float_dtype: str) -> np.dtype:
    """``float`` outputs are stored at the configured precision; others as declared."""
    return np.dtype(float_dtype if declared == "float" else declared)


def to_storage(x: torch.Tensor, dtype: np.dtype) -> np.ndarray:
    """``x`` as a NumPy array of ``dtype``. Floats are cast by torch, which rounds to nearest
    even as NumPy does (the same bits, infinities and subnormals included) but in vector
    instructions: NumPy's float32 to float16 cast costs about 0.7 ms per 1280x7x7 map on these
    CPUs, as much as a tenth of the encoder's pass."""
    if x.dtype.is_floating_point and np.issubdtype(dtype, np.floating):
        return x.to(getattr(torch, np.dtype(dtype).name)).numpy()
    return x.numpy().astype(dtype)
